"""Evaluation of a trained HUM3DIL model on a split: predictions, Waymo's metrics, report.

`predict_split` runs the model (hum3dil_tf.run.load_model) over one ordered pass of a split
and returns per-example arrays (the keys of the --predictions .npz); `metrics.summarize` turns
them into numbers; `write_report` draws the paper's analysis figures and a Markdown page.
`pipeline.count_splits` says how many records of those dataset.json declares were read.
"""

import json
import os

import numpy as np
import tensorflow as tf

from hum3dil_tf import camera, geometry, metrics, plots
from hum3dil_tf.data import pipeline, statistics
from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.model import INPUT_KEYS
from hum3dil_tf.rig import load_rig

CM_PER_M = 100.0
GALLERY_ROWS = 6


class EvaluationError(Exception):
    """A user-facing problem (empty split, a joint never labelled for the baseline)."""


def predict_split(model, data_dir, split, batch_size=32):
    """Per-example arrays over one ordered pass of `split` (N examples):

    id [N] str; keypoints_3d_pred, keypoints_3d [N,14,3] (vehicle frame, m);
    keypoints_3d_visibility, keypoints_2d_visibility [N,14]; keypoints_2d_pred,
    keypoints_2d [N,14,2] (full-image px); box_3d [N,7]; box_2d [N,4]; num_points [N];
    crops [N,H,W,3] uint8 (the resized model input); points_crop_px [N,P,2] and
    points_depth_m [N,P] (the sampled points projected into the resized crop, NaN where padded).
    Raises EvaluationError when the split is missing or empty.
    """
    parts = []
    for x, y in _ordered_batches(data_dir, split, model.config, batch_size):
        # Keras keeps its compiled predict function across calls and splits.
        out = model.predict_on_batch({key: x[key] for key in INPUT_KEYS})
        uv_px, depth_m, valid = camera.project_points(
            geometry.box_to_vehicle(x["points_box"], x["box_3d"]),
            {key: x[key] for key in camera.CALIBRATION_KEYS},
            {key: x[key] for key in camera.IMAGE_METADATA_KEYS})
        crop_px = camera.image_to_crop_px(uv_px, x["crop_box"], model.config.crop_width_px,
                                          model.config.crop_height_px).numpy()
        shown = (x["points_mask"] > 0) & valid
        parts.append(dict(
            _labels(x, y), keypoints_3d_pred=out["keypoints_3d"],
            keypoints_2d_pred=out["keypoints_2d"],
            crops=np.round(x["image"].numpy() * 255).astype(np.uint8),
            points_crop_px=np.where(shown[..., None], crop_px, np.nan),
            points_depth_m=np.where(shown, depth_m, np.nan)))
    return _concatenate(parts, data_dir, split)


def _ordered_batches(data_dir, split, config, batch_size):
    """One ordered pass of split; EvaluationError when it has no shards."""
    try:
        return pipeline.build_dataset(data_dir, split, config, batch_size, training=False)
    except FileNotFoundError as error:
        raise EvaluationError(str(error)) from error


def _labels(x, y):
    """The per-example arrays of a batch that do not depend on the predictor."""
    return {
        "id": x["id"].numpy().astype(str),
        "keypoints_3d": geometry.box_to_vehicle(y["keypoints_3d_box"], x["box_3d"]).numpy(),
        "keypoints_3d_visibility": y["keypoints_3d_visibility"].numpy(),
        "keypoints_2d": y["keypoints_2d"].numpy(),
        "keypoints_2d_visibility": y["keypoints_2d_visibility"].numpy(),
        "box_3d": x["box_3d"].numpy(), "box_2d": x["box_2d"].numpy(),
        "num_points": x["num_points"].numpy()}


def _concatenate(parts, data_dir, split):
    if not parts:
        raise EvaluationError(f"{data_dir}/{split}: the split holds no readable example")
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def summarize(predictions):
    """metrics.summarize over the arrays of predict_split."""
    p = predictions
    return metrics.summarize(p["keypoints_3d_pred"], p["keypoints_3d"],
                             p["keypoints_3d_visibility"], p["box_3d"], p["keypoints_2d_pred"],
                             p["keypoints_2d"], p["keypoints_2d_visibility"], p["box_2d"])


PREDICTION_KEYS = ("id", "keypoints_3d_pred", "keypoints_3d", "keypoints_3d_visibility",
                   "keypoints_2d_pred", "keypoints_2d", "keypoints_2d_visibility", "box_3d",
                   "box_2d", "num_points")


def save_predictions(path, predictions):
    """Writes the PREDICTION_KEYS arrays to a .npz file."""
    np.savez_compressed(path, **{key: predictions[key] for key in PREDICTION_KEYS})


def format_table(summary):
    """The metrics as a plain-text table."""
    def number(value, unit=""):
        return "n/a" if value is None else f"{value:.2f}{unit}"

    rows = [("examples", str(summary["num_examples"])),
            ("labelled 3D joints", str(summary["num_joints_3d"])),
            ("labelled 2D joints", str(summary["num_joints_2d"])),
            ("MPJPE 3D", number(summary["mpjpe_3d_cm"], " cm")),
            ("MPJPE 2D", number(summary["mpjpe_2d_px"], " px")),
            ("PEM 3D", number(summary["pem_3d_cm"], " cm")),
            ("OKS AP 3D", number(summary["oks_ap_3d"]))]
    for threshold, value in (summary["pck_3d"] or {}).items():
        rows.append((f"PCK 3D @ {threshold}", number(value)))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def write_report(out_dir, predictions, summary, title, galleries=True):
    """Figures (PNG) and report.md in out_dir; returns the report's path. The galleries need
    the crops and points of predict_split."""
    os.makedirs(out_dir, exist_ok=True)
    p = predictions
    error_cm = CM_PER_M * metrics.per_example_mpjpe(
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
    if galleries:
        figures.update(_galleries(out_dir, p, error_cm, labelled))
    lines = [f"# {title}", "", "```", format_table(summary), "```", "",
             "Per-joint MPJPE 3D (cm):", ""]
    lines += [f"- {name}: {'n/a' if cm is None else f'{cm:.2f}'}"
              for name, cm in summary["per_joint_mpjpe_3d_cm"].items()]
    for caption, path in figures.items():
        lines += ["", f"## {caption}", "", f"![{caption}]({os.path.basename(path)})"]
    path = os.path.join(out_dir, "report.md")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def _galleries(out_dir, p, error_cm, labelled):
    """The qualitative and the failure-case galleries: {caption: PNG path}."""
    rows = np.flatnonzero(labelled)[:GALLERY_ROWS]
    points = [pts[np.isfinite(pts[:, 0])] for pts in p["points_crop_px"]]
    depths = [d[np.isfinite(d)] for d in p["points_depth_m"]]
    figures = {"qualitative": plots.gallery(
        os.path.join(out_dir, "gallery.png"), p["crops"][rows], [points[i] for i in rows],
        p["keypoints_3d_pred"][rows], p["keypoints_3d"][rows],
        p["keypoints_3d_visibility"][rows], points_depth_m=[depths[i] for i in rows],
        titles=[str(p["id"][i]) for i in rows])}
    figures["failures (> 15 cm)"] = plots.failure_gallery(
        os.path.join(out_dir, "failures.png"), error_cm, p["crops"], points,
        p["keypoints_3d_pred"], p["keypoints_3d"], p["keypoints_3d_visibility"],
        points_depth_m=depths, titles=[str(i) for i in p["id"]])
    return figures


def write_json(path, summary):
    with open(path, "w") as f:
        json.dump(summary, f, indent=1)


def mean_pose_baseline(data_dir, split, config, batch_size=64):
    """The simple baseline: the mean training pose in the box frame, placed in each box.

    The mean is taken per joint over the labelled 3D joints of the train split. Returns the
    arrays of predict_split for `split` with keypoints_3d_pred set to the placed mean pose
    (keypoints_2d_pred is its projection through the camera model, as for the network).
    """
    try:
        mean_pose_box_m = statistics.mean_pose_box_m(data_dir, "train")
    except ValueError as error:
        raise EvaluationError(str(error)) from error
    parts = []
    for x, y in _ordered_batches(data_dir, split, config, batch_size):
        batch_pose_box_m = tf.broadcast_to(mean_pose_box_m,
                                           [tf.shape(x["box_3d"])[0], NUM_JOINTS, 3])
        placed = geometry.box_to_vehicle(batch_pose_box_m, x["box_3d"])
        uv_px, _, _ = camera.project_points(
            placed, {key: x[key] for key in camera.CALIBRATION_KEYS},
            {key: x[key] for key in camera.IMAGE_METADATA_KEYS})
        parts.append(dict(_labels(x, y), keypoints_3d_pred=placed.numpy(),
                          keypoints_2d_pred=uv_px.numpy()))
    return _concatenate(parts, data_dir, split)
