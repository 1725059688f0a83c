"""The evaluation report: report.md with the paper's analysis figures (hum3dil_tf.plots).

`write_report` takes the arrays of evaluation.predict_split (or mean_pose_baseline) and the
summary of evaluation.summarize. The galleries show a few examples' crops and LiDAR points,
which the predictions do not hold: `split_reader` reads those examples back, by index, from
the split they were predicted on.
"""

import os

import numpy as np

from hum3dil_tf import box_noise_curve, camera, metrics, plots
from hum3dil_tf.atomic_file import atomic_write_text
from hum3dil_tf.data import pipeline
from hum3dil_tf.rig import load_rig

GALLERY_ROWS = 6
MAX_LISTED_IDS = 10


def _number(value, unit=""):
    return "n/a" if value is None else f"{value:.2f}{unit}"


# (row name, the cell of one summary)
_TABLE_ROWS = (
    ("examples", lambda s: str(s["num_examples"])),
    ("labelled 3D joints", lambda s: str(s["num_joints_3d"])),
    ("labelled 2D joints", lambda s: str(s["num_joints_2d"])),
    ("MPJPE 3D", lambda s: _number(s["mpjpe_3d_cm"], " cm")),
    ("MPJPE 2D", lambda s: _number(s["mpjpe_2d_px"], " px")),
    ("PEM 3D", lambda s: _number(s["pem_3d_cm"], " cm")),
    ("OKS AP 3D", lambda s: _number(s["oks_ap_3d"])),
)


def format_table(summary):
    """The metrics as a plain-text table: a column for all examples, and with the summary's
    per_class (evaluation.summarize) one per class after it under a header line; then the
    examples left out of PCK and OKS (a box without volume or area), by id (at most
    MAX_LISTED_IDS of them)."""
    columns = [summary, *summary.get("per_class", {}).values()]
    rows = [(name, [cell(s) for s in columns]) for name, cell in _TABLE_ROWS]
    for threshold in summary["pck_3d"] or {}:
        rows.append((f"PCK 3D @ {threshold}",
                     [_number((s["pck_3d"] or {}).get(threshold)) for s in columns]))
    if "per_class" in summary:
        rows.insert(0, ("", ["all", *summary["per_class"]]))
    width = max(len(name) for name, _ in rows)
    cell_widths = [max(len(cells[i]) for _, cells in rows) for i in range(len(columns))]
    lines = [f"{name:<{width}}  " + "  ".join(f"{c:<{w}}" for c, w in zip(cells, cell_widths))
             for name, cells in rows]
    lines = [line.rstrip() for line in lines]
    for key, what in (("unscaled_3d", "PCK 3D and OKS AP 3D: a 3D box without volume"),
                      ("unscaled_2d", "PCK 2D: a 2D box without area")):
        ids = [str(i) for i in summary.get(key, ())]
        if ids:
            listed = ", ".join(ids[:MAX_LISTED_IDS])
            if len(ids) > MAX_LISTED_IDS:
                listed += f" and {len(ids) - MAX_LISTED_IDS} more"
            lines.append(f"left out of {what} ({len(ids)}): {listed}")
    return "\n".join(lines)


def split_reader(data_dir, split, config, batch_size=32, box_noise=None):
    """A function of example indices (positions in one ordered pass of the split, as in
    predict_split) returning {index: (crop [H, W, 3] uint8, points_crop_px [P, 2],
    points_depth_m [P])}: the resized model input and its sampled LiDAR points projected
    into it (with box_noise, a data.box_noise.BoxNoise, those of the perturbed box, as the
    model saw them). It reads the split up to the last index asked for and keeps only those
    examples."""
    def read(indices):
        wanted = sorted({int(i) for i in indices})
        found = {}
        start = 0
        batches = pipeline.eval_dataset(data_dir, split, config, batch_size,
                                        box_noise=box_noise)
        for x, _, _ in batches if wanted else ():
            size = int(x["box_3d"].shape[0])
            rows = [i - start for i in wanted if start <= i < start + size]
            if rows:
                crops, points, depths = _crops_and_points(x, config)
                for row in rows:
                    found[start + row] = (crops[row], points[row], depths[row])
            start += size
            if start > wanted[-1]:
                break
        missing = [i for i in wanted if i not in found]
        if missing:
            raise IndexError(f"{data_dir}/{split}: no example at {missing} "
                             f"(the split holds {start})")
        return found
    return read


def concatenated_reader(readers, sizes):
    """A reader as split_reader's over several splits predicted one after the other
    (evaluation.concatenate): readers, the split_reader of each, and sizes, their examples;
    index i of the whole is index i - (the examples before) of its own split."""
    def read(indices):
        found, start = {}, 0
        for reader, size in zip(readers, sizes):
            own = [int(i) - start for i in indices if start <= int(i) < start + size]
            if own:
                found.update({start + i: shown for i, shown in reader(own).items()})
            start += size
        return found
    return read


def _crops_and_points(x, config):
    """The batch's crops (uint8) and its real points that land in the image, in crop pixels
    and depth (m)."""
    uv_px, depth_m, valid = camera.project_into_image(x["points_vehicle"], x["camera"])
    crop_px = camera.image_to_crop_px(uv_px, x["crop_box"], config.crop_width_px,
                                      config.crop_height_px).numpy()
    shown = (x["points_mask"] > 0) & valid
    points_crop_px = np.where(shown[..., None], crop_px, np.nan)
    points_depth_m = np.where(shown, depth_m, np.nan)
    crops = np.round(x["image"].numpy() * 255).astype(np.uint8)
    return (crops, [pts[np.isfinite(pts[:, 0])] for pts in points_crop_px],
            [d[np.isfinite(d)] for d in points_depth_m])


def write_report(out_dir, predictions, summary, title, examples=None, noise_curve=None):
    """Figures (PNG) and report.md in out_dir; returns the report's path.

    predictions: the arrays of evaluation.predict_split; summary: evaluation.summarize's.
    examples: a split_reader of the split predicted, for the qualitative and failure
    galleries (None: no gallery, e.g. for the mean-pose baseline).
    noise_curve: None, or the rows of box_noise_curve.measure (a section with its figure).
    """
    os.makedirs(out_dir, exist_ok=True)
    p = predictions
    error_cm = metrics.CM_PER_M * metrics.per_example_mpjpe(
        p["keypoints_3d_pred"], p["keypoints_3d"], p["keypoints_3d_visibility"])
    labelled = ~np.ma.getmaskarray(error_cm)
    lidar_origin_m = load_rig()["lasers"]["TOP"]["extrinsic"][:3, 3]
    distance_m = np.linalg.norm(p["box_3d"][:, :3] - lidar_origin_m, axis=-1)
    num_visible = (p["keypoints_3d_visibility"] == 2).sum(-1)
    figures = {}
    if labelled.any():
        figures["error vs distance"] = plots.error_vs_distance(
            os.path.join(out_dir, "error_vs_distance.png"), error_cm[labelled],
            distance_m[labelled])
        figures["error vs visible joints"] = plots.error_vs_visible_joints(
            os.path.join(out_dir, "error_vs_visible_joints.png"), error_cm[labelled],
            num_visible[labelled])
    if examples is not None:
        figures.update(_galleries(out_dir, p, error_cm, labelled, examples))
    lines = [f"# {title}", "", "```", format_table(summary), "```", "",
             "Per-joint MPJPE 3D (cm):", ""]
    lines += [f"- {name}: {'n/a' if cm is None else f'{cm:.2f}'}"
              for name, cm in summary["per_joint_mpjpe_3d_cm"].items()]
    for caption, path in figures.items():
        lines += ["", f"## {caption}", "", f"![{caption}]({os.path.basename(path)})"]
    if noise_curve:
        lines += box_noise_curve.report_section(out_dir, noise_curve)
    path = os.path.join(out_dir, "report.md")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _galleries(out_dir, p, error_cm, labelled, examples):
    """The qualitative and the failure-case galleries: {caption: PNG path}. Reads back only
    the examples they show."""
    rows = np.flatnonzero(labelled)[:GALLERY_ROWS]
    failures, _ = plots.failure_rows(error_cm)
    shown = examples(sorted(set(rows.tolist()) | set(failures.tolist())))
    crops = {i: crop for i, (crop, _, _) in shown.items()}
    points = {i: uv for i, (_, uv, _) in shown.items()}
    depths = {i: depth for i, (_, _, depth) in shown.items()}
    figures = {"qualitative": plots.gallery(
        os.path.join(out_dir, "gallery.png"), [crops[i] for i in rows], [points[i] for i in rows],
        p["keypoints_3d_pred"][rows], p["keypoints_3d"][rows],
        p["keypoints_3d_visibility"][rows], points_depth_m=[depths[i] for i in rows],
        titles=[str(p["id"][i]) for i in rows])}
    figures["failures (> 15 cm)"] = plots.failure_gallery(
        os.path.join(out_dir, "failures.png"), error_cm, crops, points,
        p["keypoints_3d_pred"], p["keypoints_3d"], p["keypoints_3d_visibility"],
        points_depth_m=depths, titles=[str(i) for i in p["id"]])
    return figures
