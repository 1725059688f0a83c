"""CLI: python -m hum3dil_tf.data.show DIR [--split val] [--n 16] [--out samples.png]

Draws a grid of examples of a dataset folder (any source: synthetic or converted WOD), four
panels an example: the crop, titled with its camera and class; the crop with the LiDAR points
projected by the camera model (`hum3dil_tf.camera.project_points`), coloured by depth; the
labelled 2D keypoints with the skeleton (filled: visible, hollow: occluded; red: the person's
left, blue: right); and a 3D view of the points and the 3D keypoints in the box frame, seen
from the camera's side.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from hum3dil_tf import camera, geometry_np, keypoints  # noqa: E402
from hum3dil_tf.atomic_file import atomic_write  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402

PANEL_IN = 1.9
DPI = 90
_LEFT, _RIGHT, _CENTRE = "tab:red", "tab:blue", "tab:green"


def _joint_colours(names):
    return [_LEFT if n.startswith("left") else _RIGHT if n.startswith("right") else _CENTRE
            for n in names]


def load_examples(root, split, count):
    """The first `count` parsed examples of root/split, as dicts of NumPy values."""
    files = schema.split_files(root, split)
    if not files:
        raise FileNotFoundError(f"{root}/{split}: no *.tfrecord shards")
    records = tf.data.TFRecordDataset(files).take(count)
    return [{k: v.numpy() for k, v in schema.parse_example(r).items()} for r in records]


def camera_of(example):
    """The camera group (camera.CAMERA_KEYS, NumPy) of a parsed example."""
    return {key: value.numpy() for key, value in schema.camera_inputs(example).items()}


def _to_crop(uv_px, crop_box, image_size):
    """Full-image pixels [n, 2] -> pixels of the stored crop image (width, height)."""
    scale = np.array(image_size) / (crop_box[2:] - crop_box[:2])
    return (uv_px - crop_box[:2]) * scale


def _draw_skeleton_2d(axes, uv, visibility):
    for a, b in keypoints.SKELETON_EDGES:
        if visibility[a] and visibility[b]:
            axes.plot(uv[[a, b], 0], uv[[a, b], 1], color="yellow", linewidth=1.0)
    for uv_j, vis, colour in zip(uv, visibility, _joint_colours(keypoints.CAMERA_NAMES)):
        if vis:
            face = colour if vis == keypoints.VISIBLE else "none"
            axes.scatter(*uv_j, s=14, facecolors=face, edgecolors=colour, linewidths=1.0)


def _draw_3d(axes, example, camera_inputs):
    box = example["box/3d"]
    points = geometry_np.vehicle_to_box(example["lidar/points"], box)
    axes.scatter(points[:, 0], points[:, 1], points[:, 2], s=1, c=points[:, 2], cmap="viridis")
    visibility = example["keypoints/3d_visibility"]
    if visibility.any():
        joints = geometry_np.vehicle_to_box(
            example["keypoints/3d"].reshape(keypoints.NUM_JOINTS, 3), box)
        for a, b in keypoints.SKELETON_EDGES:
            if visibility[a] and visibility[b]:
                axes.plot(*joints[[a, b]].T, color="black", linewidth=1.2)
        colours = _joint_colours(keypoints.LASER_NAMES)
        labelled = visibility > 0
        axes.scatter(*joints[labelled].T, s=8, c=np.array(colours)[labelled])
    camera_box = geometry_np.vehicle_to_box(camera_inputs["extrinsic"][None, :3, 3], box)[0]
    axes.view_init(elev=10, azim=np.degrees(np.arctan2(camera_box[1], camera_box[0])))
    half = max(box[3:6]) / 2
    axes.set(xlim=(-half, half), ylim=(-half, half), zlim=(-half, half))
    axes.set_box_aspect((1, 1, 1), zoom=1.4)
    axes.set_axis_off()


def draw(examples, path):
    """Writes the grid figure of examples (parsed, NumPy) to path."""
    blocks_per_row = 2 if len(examples) > 4 else 1
    rows = math.ceil(len(examples) / blocks_per_row)
    figure = Figure(figsize=(PANEL_IN * 4 * blocks_per_row, PANEL_IN * 1.6 * rows))
    grid = figure.add_gridspec(rows, 4 * blocks_per_row, wspace=0.05, hspace=0.1)
    for i, example in enumerate(examples):
        row, col = divmod(i, blocks_per_row)
        image = tf.io.decode_jpeg(example["image/encoded"]).numpy()
        size = (image.shape[1], image.shape[0])
        crop = example["image/crop_box"]
        camera_inputs = camera_of(example)
        panels = [figure.add_subplot(grid[row, 4 * col + k]) for k in range(3)]
        for axes in panels:
            axes.imshow(image)
            axes.set_axis_off()
        panels[0].set_title(f"{example['id'].decode().split('/')[-1]}, "
                            f"{example['object/class'].decode()}", fontsize=6)
        points = example["lidar/points"]
        if len(points):
            uv, depth, valid = (t.numpy() for t in camera.project_into_image(
                points.astype(np.float64), camera_inputs))
            uv = _to_crop(uv[valid], crop, size)
            panels[1].scatter(uv[:, 0], uv[:, 1], s=1.5, c=depth[valid], cmap="turbo")
        panels[1].set_title(f"{len(points)} points", fontsize=6)
        uv_2d = _to_crop(example["keypoints/2d"].reshape(keypoints.NUM_JOINTS, 2), crop, size)
        _draw_skeleton_2d(panels[2], uv_2d, example["keypoints/2d_visibility"])
        for axes in panels[1:]:
            axes.set_xlim(0, size[0])
            axes.set_ylim(size[1], 0)
        distance = np.linalg.norm(example["box/3d"][:2])
        panels[2].set_title(f"{distance:.1f} m", fontsize=6)
        _draw_3d(figure.add_subplot(grid[row, 4 * col + 3], projection="3d"), example,
                 camera_inputs)
    atomic_write(path, lambda temporary: figure.savefig(temporary, dpi=DPI, format="png",
                                                        bbox_inches="tight"))
    return path


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m hum3dil_tf.data.show",
                                     description="Draws a grid of dataset examples.")
    parser.add_argument("root", help="dataset folder (with train/, val/, test/)")
    parser.add_argument("--split", default="val", choices=schema.SPLITS)
    parser.add_argument("--n", type=int, default=16, help="number of examples")
    parser.add_argument("--out", default="samples.png", help="PNG to write")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n: expected >= 1, got {args.n}")
    print(draw(load_examples(args.root, args.split, args.n), args.out))


if __name__ == "__main__":
    main()
