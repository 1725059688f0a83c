"""Benchmark of the own-frames converter (python -m hum3dil_tf.data.own): frames/s.

python -m benchmarks.own_frames [--frames N] [--people P] [--points M] [--json PATH]

Each frame is what a driving rig gives: the packaged rig's FRONT camera (1920 x 1280, a JPEG of
quality 90 of a smooth scene with sensor noise), a LiDAR sweep of M points around the vehicle
as KITTI .bin, P pedestrians 8 to 25 m ahead with 400 points each, and a 2D pose detector's
COCO annotations (keypoints_2d.json in the "coco" form, matched to the boxes by IoU). The
frames are written to a temporary folder first (not timed); the figure is the wall-clock time
of convert.convert_frames over them (reading every file, matching, cutting and encoding the
crops, writing the shards and the rename), and its CPU time, in this process.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from benchmarks.common import machine, write_json  # noqa: E402
from hum3dil_tf import rig as rig_lib  # noqa: E402
from hum3dil_tf.data.own import coco, convert, folder  # noqa: E402
from hum3dil_tf.frames.boxes import Box3D, write_boxes  # noqa: E402
from hum3dil_tf.frames.calibration import calibration_from_dict, write_calibration  # noqa: E402
from hum3dil_tf.frames.points import write_points  # noqa: E402

POINTS_PER_PERSON = 400
JPEG_QUALITY = 90


def _image(rng, width, height):
    """A smooth scene (gradients) with sensor noise: uint8 [height, width, 3]."""
    u, v = np.meshgrid(np.linspace(0, 1, width), np.linspace(0, 1, height))
    scene = np.stack([120 + 80 * u, 90 + 100 * v, 160 - 60 * u * v], axis=-1)
    return np.clip(scene + rng.normal(0, 6, scene.shape), 0, 255).astype(np.uint8)


def write_frames(root, num_frames, people, num_points, seed):
    """Writes num_frames frame folders under root; returns the number of boxes."""
    rng = np.random.default_rng(seed)
    camera = rig_lib.load_rig()["cameras"]["FRONT"]
    cal = calibration_from_dict(camera, source="FRONT")
    width, height = cal.image_size
    image = _image(rng, width, height)
    for index in range(num_frames):
        path = os.path.join(root, f"frame-{index:05d}")
        os.makedirs(path)
        Image.fromarray(image).save(os.path.join(path, "image.jpg"), quality=JPEG_QUALITY)
        distance_m = rng.uniform(8, 25, people)
        centres = np.stack([distance_m, distance_m * rng.uniform(-0.5, 0.5, people),
                            np.full(people, 0.9)], axis=1)
        boxes = [Box3D(c, np.array([0.7, 0.7, 1.8]), rng.uniform(-np.pi, np.pi), f"ped-{i}")
                 for i, c in enumerate(centres)]
        azimuth = rng.uniform(-np.pi, np.pi, num_points)
        range_m = rng.uniform(3, 60, num_points)
        sweep = np.stack([range_m * np.cos(azimuth), range_m * np.sin(azimuth),
                          rng.uniform(-0.5, 3, num_points), rng.uniform(0, 1, num_points)], 1)
        bodies = [np.concatenate([c + rng.uniform(-0.3, 0.3, (POINTS_PER_PERSON, 3)) * [1, 1, 3],
                                  np.zeros((POINTS_PER_PERSON, 1))], 1) for c in centres]
        write_points(os.path.join(path, "points.bin"), np.concatenate([sweep, *bodies]))
        write_calibration(os.path.join(path, "calibration.json"), cal)
        write_boxes(os.path.join(path, "boxes.json"), boxes)
        annotations = []
        for rectangle in folder.box_rectangles(boxes, cal):
            if np.isnan(rectangle).any():
                continue
            x0, y0, x1, y1 = rectangle - 0.5
            uv = np.stack([rng.uniform(x0, x1, 14), rng.uniform(y0, y1, 14)], 1) + 0.5
            annotations.append({"keypoints": coco.coco_keypoints_from_camera(uv, np.full(14, 2)),
                                "bbox": [x0, y0, x1 - x0, y1 - y0], "score": 0.9})
        coco.write_keypoints_2d(os.path.join(path, "keypoints_2d.json"), annotations, "coco")
    return num_frames * people


def measure(num_frames, people, num_points, seed):
    with tempfile.TemporaryDirectory() as root:
        frames_dir = os.path.join(root, "frames")
        write_frames(frames_dir, num_frames, people, num_points, seed)
        start_s, start_cpu_s = time.perf_counter(), time.process_time()
        summary = convert.convert_frames(frames_dir, os.path.join(root, "data"), progress=False)
        wall_s, cpu_s = time.perf_counter() - start_s, time.process_time() - start_cpu_s
    return {"frames": num_frames, "people_per_frame": people, "points_per_frame":
            num_points + people * POINTS_PER_PERSON, "image": "1920 x 1280 JPEG",
            "examples": summary.total("examples"), "boxes_skipped":
            dict(summary.boxes_skipped), "wall_s": wall_s, "cpu_s": cpu_s,
            "frames_per_s": num_frames / wall_s, "frames_per_cpu_s": num_frames / cpu_s}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.own_frames")
    parser.add_argument("--frames", type=int, default=100, help="frames to convert")
    parser.add_argument("--people", type=int, default=6, help="pedestrians a frame")
    parser.add_argument("--points", type=int, default=150000,
                        help="LiDAR points a frame besides the pedestrians' (WOD TOP: ~150k)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    figures = measure(args.frames, args.people, args.points, args.seed)
    figures["machine"] = machine()
    print(f"{figures['frames']} frames (1920 x 1280 JPEG, {figures['points_per_frame']} points "
          f"as .bin, {args.people} people), {figures['examples']} examples")
    print(f"{figures['frames_per_s']:.1f} frames/s ({figures['wall_s']:.1f} s), "
          f"{figures['frames_per_cpu_s']:.1f} frames per CPU second; "
          f"{figures['machine']['cpu_model']}, {figures['machine']['cpu_cores']} cores")
    if args.json:
        write_json(args.json, figures)


if __name__ == "__main__":
    main()
