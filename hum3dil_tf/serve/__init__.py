"""The serving signature of an exported HUM3DIL model, and its inputs made from examples.

`serving_default` takes one observation per batch row, with the dataset schema's names
(B = batch >= 1, N = points per row, any N >= 0, H x W = any crop size, the same for every row
of a batch):

| input | dtype, shape | meaning |
|---|---|---|
| `image` | uint8 [B,H,W,3] | RGB camera crop, native resolution |
| `crop_box` | float32 [B,4] | the crop in full-image px: x_min, y_min, x_max, y_max |
| `points_vehicle` | float32 [B,N,3] | LiDAR points in the frame's vehicle frame (m) |
| `num_points` | int32 [B] | valid rows of points_vehicle (the rest is padding), 0..N |
| `intrinsic` | float32 [B,9] | f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 |
| `extrinsic` | float32 [B,4,4] | camera -> vehicle |
| `width`, `height` | int32 [B] | full image size, px |
| `rolling_shutter_direction` | int32 [B] | 1..5 as WOD |
| `pose` | float64 [B,4,4] | camera-image pose, vehicle -> global at pose_timestamp |
| `velocity` | float32 [B,6] | v_x, v_y, v_z (m/s, global), w_x, w_y, w_z (rad/s) |
| `pose_timestamp`, `shutter`, `camera_trigger_time`, `camera_readout_done_time` | float64 [B] | s |
| `frame_pose` | float64 [B,4,4] | vehicle -> global at the frame time |
| `box_3d` | float32 [B,7] | centre x, y, z, length, width, height, heading (vehicle frame) |

Poses and times are float64 so that raw WOD values (global translations ~1e4 m, UNIX times
~1.5e9 s) pass unharmed; the graph re-centres them as hum3dil_tf.data.schema does, so values
already re-centred (as parsed from a dataset example) give the same answer.

Outputs: `keypoints_3d` float32 [B,14,3] (laser order, vehicle frame, m), `keypoints_2d`
float32 [B,14,2] (the projected 3D joints, full-image px; index 13 is the head centre) and
`keypoints_2d_valid` bool [B,14] (the projection is valid; an invalid one still gets finite,
Waymo-defined pixels, e.g. (-1, -1) behind the camera: hum3dil_tf.camera).

The signature checks dtypes by position only (`input #7(zero-based) was expected to be a
uint8 tensor`, inputs in alphabetical order); `check_dtypes` names the input.
"""

import os

import numpy as np
import tensorflow as tf

from hum3dil_tf import geometry_np, rig
from hum3dil_tf.data import schema
from hum3dil_tf.keypoints import NUM_JOINTS

INPUT_SPECS = {
    "image": tf.TensorSpec([None, None, None, 3], tf.uint8, name="image"),
    "crop_box": tf.TensorSpec([None, 4], tf.float32, name="crop_box"),
    "points_vehicle": tf.TensorSpec([None, None, 3], tf.float32, name="points_vehicle"),
    "num_points": tf.TensorSpec([None], tf.int32, name="num_points"),
    "intrinsic": tf.TensorSpec([None, 9], tf.float32, name="intrinsic"),
    "extrinsic": tf.TensorSpec([None, 4, 4], tf.float32, name="extrinsic"),
    "width": tf.TensorSpec([None], tf.int32, name="width"),
    "height": tf.TensorSpec([None], tf.int32, name="height"),
    "rolling_shutter_direction": tf.TensorSpec([None], tf.int32, name="rolling_shutter_direction"),
    "pose": tf.TensorSpec([None, 4, 4], tf.float64, name="pose"),
    "velocity": tf.TensorSpec([None, 6], tf.float32, name="velocity"),
    "pose_timestamp": tf.TensorSpec([None], tf.float64, name="pose_timestamp"),
    "shutter": tf.TensorSpec([None], tf.float64, name="shutter"),
    "camera_trigger_time": tf.TensorSpec([None], tf.float64, name="camera_trigger_time"),
    "camera_readout_done_time": tf.TensorSpec([None], tf.float64, name="camera_readout_done_time"),
    "frame_pose": tf.TensorSpec([None, 4, 4], tf.float64, name="frame_pose"),
    "box_3d": tf.TensorSpec([None, 7], tf.float32, name="box_3d"),
}
OUTPUT_SPECS = {
    "keypoints_3d": tf.TensorSpec([None, NUM_JOINTS, 3], tf.float32, name="keypoints_3d"),
    "keypoints_2d": tf.TensorSpec([None, NUM_JOINTS, 2], tf.float32, name="keypoints_2d"),
    "keypoints_2d_valid": tf.TensorSpec([None, NUM_JOINTS], tf.bool, name="keypoints_2d_valid"),
}
OUTPUT_NAMES = tuple(OUTPUT_SPECS)
SIGNATURE_NAME = "serving_default"


def check_dtypes(inputs):
    """Raises ValueError naming the input when the dict inputs (arrays or tensors) misses an
    input of INPUT_SPECS, has one more, or has one of another dtype."""
    missing = [name for name in INPUT_SPECS if name not in inputs]
    unknown = [name for name in inputs if name not in INPUT_SPECS]
    if missing or unknown:
        raise ValueError(f"inputs: missing {missing}, unknown {unknown}; expected "
                         f"{list(INPUT_SPECS)}")
    for name, spec in INPUT_SPECS.items():
        dtype = tf.as_dtype(inputs[name].dtype)
        if dtype != spec.dtype:
            raise ValueError(f"{name}: expected {spec.dtype.name}, got {dtype.name}")


def inputs_from_example(parsed):
    """One serving row (dict of NumPy arrays, no batch axis) from a parsed dataset example
    (the dict of hum3dil_tf.data.schema.parse_example)."""
    timing = np.asarray(parsed["camera/timing"], np.float64)
    points = np.asarray(parsed["lidar/points"], np.float32).reshape(-1, 3)
    return {
        "image": tf.io.decode_jpeg(parsed["image/encoded"], channels=3).numpy(),
        "crop_box": np.asarray(parsed["image/crop_box"], np.float32),
        "points_vehicle": points,
        "num_points": np.int32(len(points)),
        "intrinsic": np.asarray(parsed["camera/intrinsic"], np.float32),
        "extrinsic": np.asarray(parsed["camera/extrinsic"], np.float32).reshape(4, 4),
        "width": np.int32(parsed["camera/width"]),
        "height": np.int32(parsed["camera/height"]),
        "rolling_shutter_direction": np.int32(parsed["camera/rolling_shutter_direction"]),
        "pose": np.asarray(parsed["camera/pose"], np.float64).reshape(4, 4),
        "velocity": np.asarray(parsed["camera/velocity"], np.float32),
        "pose_timestamp": timing[0],
        "shutter": timing[1],
        "camera_trigger_time": timing[2],
        "camera_readout_done_time": timing[3],
        "frame_pose": np.asarray(parsed["frame/pose"], np.float64).reshape(4, 4),
        "box_3d": np.asarray(parsed["box/3d"], np.float32),
    }


def stack_rows(rows):
    """Batches serving rows into one input dict of arrays [B, ...] with the signature's dtypes.

    points_vehicle is zero-padded to the largest count (at least one row, so that no request
    holds an empty list) and num_points keeps each row's count. Every image must have the
    same size: a batch is one dense tensor.
    """
    if not rows:
        raise ValueError("rows: expected at least one serving row")
    sizes = {np.shape(row["image"]) for row in rows}
    if len(sizes) > 1:
        raise ValueError(
            f"image: every row of a batch needs the same crop size, got {sorted(sizes)}")
    max_count = max(1, max(int(row["num_points"]) for row in rows))
    batch = {}
    for name, spec in INPUT_SPECS.items():
        values = [np.asarray(row[name]) for row in rows]
        if name == "points_vehicle":
            values = [np.pad(v, [(0, max_count - len(v)), (0, 0)]) for v in values]
        batch[name] = np.stack(values).astype(spec.dtype.as_numpy_dtype)
    return batch


BOX_SIZE_M = (0.6, 0.7, 1.8)  # length, width, height of the pedestrian box in rig_rows


def rig_rows(count, num_points, image_size_px=(96, 48), camera="FRONT", seed=0):
    """Serving rows for checks without a dataset: the packaged rig's calibration and raw (global,
    UNIX-time) image metadata, a BOX_SIZE_M box 8-20 m ahead of the camera, num_points points
    uniform in it, the box's pinhole bounding rectangle as crop box, and a random crop image of
    image_size_px (height, width)."""
    wod_rig = rig.load_rig()
    sensor = wod_rig["cameras"][camera]
    metadata = sensor["example_image_metadata"]
    camera_to_vehicle = sensor["extrinsic"]
    f_u, f_v, c_u, c_v = sensor["intrinsic"][:4]
    size_m = np.asarray(BOX_SIZE_M)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(count):
        centre = np.array([camera_to_vehicle[0, 3] + rng.uniform(8, 20), rng.uniform(-2, 2), 0.9])
        box_3d = np.array([*centre, *size_m, rng.uniform(-np.pi, np.pi)])
        points = geometry_np.box_to_vehicle(
            rng.uniform(-0.5, 0.5, (num_points, 3)) * size_m, box_3d)
        corners = geometry_np.box_corners(box_3d)
        corners_camera = (corners - camera_to_vehicle[:3, 3]) @ camera_to_vehicle[:3, :3]
        u_px = c_u - f_u * corners_camera[:, 1] / corners_camera[:, 0]
        v_px = c_v - f_v * corners_camera[:, 2] / corners_camera[:, 0]
        rows.append({
            "image": rng.integers(0, 256, (*image_size_px, 3), np.uint8),
            "crop_box": np.array([u_px.min(), v_px.min(), u_px.max(), v_px.max()], np.float32),
            "points_vehicle": points.astype(np.float32),
            "num_points": np.int32(num_points),
            "intrinsic": sensor["intrinsic"].astype(np.float32),
            "extrinsic": camera_to_vehicle.astype(np.float32),
            "width": np.int32(sensor["width"]),
            "height": np.int32(sensor["height"]),
            "rolling_shutter_direction": np.int32(sensor["rolling_shutter_direction"]),
            "pose": metadata["pose"],
            "velocity": metadata["velocity"].astype(np.float32),
            "pose_timestamp": metadata["pose_timestamp"],
            "shutter": metadata["shutter"],
            "camera_trigger_time": metadata["camera_trigger_time"],
            "camera_readout_done_time": metadata["camera_readout_done_time"],
            "frame_pose": wod_rig["frame_pose"],
            "box_3d": box_3d.astype(np.float32),
        })
    return rows


def read_examples(root, split="test", count=None):
    """The first count parsed examples (all when None) of the dataset folder's split."""
    schema.read_dataset_info(root)
    files = schema.split_files(root, split)
    if not files:
        raise FileNotFoundError(f"{os.path.join(root, split)}: no TFRecord shards")
    records = tf.data.TFRecordDataset(files)
    if count is not None:
        records = records.take(count)
    return [schema.parse_example(record) for record in records]
