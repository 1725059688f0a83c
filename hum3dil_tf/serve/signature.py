"""The serving signature of an exported HUM3DIL model: its specs, request checks and
preprocessing.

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

The graph does all the preprocessing (`preprocess`): the crop is resized to the config's
crop size (hum3dil_tf.crop.resize_crop, as the input pipeline does); the points are trimmed
to max_points or padded to the request's largest count (`points.select_points`, so that the
cost follows the points) and stay in the vehicle frame (`decoding.model_inputs`, the input
pipeline's too; the model moves them into the box frame); poses and times are re-centred in
float64 (hum3dil_tf.data.schema.recentre), then cast to float32 into the camera group; the
model renders the depth image itself. Bad requests get an
InvalidArgumentError naming the input (TF Serving answers it with HTTP 400):
  * a wrong rank or inner size (`EnsureShape`), a batch of 0 rows, a batch size that differs
    from image's;
  * a NaN or infinite value in any float input (padding rows of points_vehicle included), a
    float32 value beyond MAX_FLOAT32_INPUT, a float64 value beyond MAX_FLOAT64_INPUT (its
    float32 difference would overflow);
  * an extrinsic, pose or frame_pose whose [:3, :3] is not a proper rotation (a singular one,
    or a reflection: det -1);
  * times that do not make an exposure: shutter < 0, camera_readout_done_time before
    camera_trigger_time + shutter, or either more than MAX_CAPTURE_TIME_S from pose_timestamp;
  * f_u or f_v <= 0; rolling_shutter_direction outside 1..5; num_points outside 0..N; a crop
    box that is empty or does not overlap the image.
Values are checked before relations, so a NaN is reported as a NaN.
Zero points is a defined request: the model predicts from the image alone (all tokens are
padding, the depth image is empty). A crop box that overlaps the image only in part is taken
as given (the crop's pixels are those of the box, e.g. zero-padded beyond the image edge):
clipping it would no longer match the pixels of the crop.
"""

import tensorflow as tf

from hum3dil_tf import camera, crop
from hum3dil_tf.data import decoding, schema
from hum3dil_tf.data.points import select_points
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
TRANSFORM_KEYS = ("extrinsic", "pose", "frame_pose")
# Largest |R^T R - I| of the rotation part of a TRANSFORM_KEYS input: refuses singular or
# scaled matrices (the camera model inverts a rotation by transposing it), not rounded ones.
MAX_ROTATION_ERROR = 1e-2
# Largest |det R - 1|: refuses a reflection (det -1). Within MAX_ROTATION_ERROR, det R is
# already within 0.05 of +1 or -1, so this only tells the two apart.
MAX_DETERMINANT_ERROR = 0.1
MAX_FLOAT64_INPUT = 1e10  # m or s; raw WOD global translations are ~1e4 m, UNIX times ~1.5e9 s
# m, px, m/s or rad/s: far beyond real values (WOD's LiDAR reaches 75 m, its images are 1920 px
# wide), small enough that the float32 geometry of the graph stays finite.
MAX_FLOAT32_INPUT = 1e6
# s: camera_trigger_time and camera_readout_done_time are within this of pose_timestamp (the
# camera model solves capture times within it: hum3dil_tf.camera).
MAX_CAPTURE_TIME_S = camera.MAX_CAPTURE_TIME_S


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


def _rotation_error(transform):
    """max |R^T R - I| [B] of the rotation parts R of transforms [B, 4, 4]."""
    rotation = transform[:, :3, :3]
    gram = tf.linalg.matmul(rotation, rotation, transpose_a=True)
    return tf.reduce_max(tf.abs(gram - tf.eye(3, dtype=gram.dtype)), axis=[1, 2])


def _check_values(checked):
    """Checks of each input alone: its batch size, finite values within MAX_FLOAT32_INPUT or
    MAX_FLOAT64_INPUT."""
    batch = tf.shape(checked["image"])[0]
    checks = [tf.debugging.assert_positive(
        batch, message="image: expected a batch of at least 1 row (B >= 1)")]
    for name, value in checked.items():
        checks.append(tf.debugging.assert_equal(
            tf.shape(value)[0], batch, message=f"{name}: batch size differs from image's"))
        if value.dtype.is_floating:
            bound, unit = ((MAX_FLOAT64_INPUT, "m or s") if value.dtype == tf.float64
                           else (MAX_FLOAT32_INPUT, "m, px, m/s or rad/s"))
            finite = tf.math.is_finite(value)
            checks.append(tf.debugging.assert_equal(
                finite, True, message=f"{name}: expected finite values, got NaN or infinity"))
            checks.append(tf.debugging.assert_less_equal(
                tf.where(finite, tf.abs(value), tf.zeros_like(value)),
                tf.constant(bound, value.dtype),
                message=f"{name}: expected values within +-{bound:g} ({unit}), got one beyond"))
    return checks


def _check_relations(checked):
    """Checks of the values' meaning: rotations, times, counts, sizes and the crop box."""
    checks = []
    for name in TRANSFORM_KEYS:
        rotation_error = _rotation_error(checked[name])
        checks.append(tf.debugging.assert_less_equal(
            rotation_error, tf.constant(MAX_ROTATION_ERROR, rotation_error.dtype),
            message=f"{name}: expected a rigid transform, its [:3, :3] a rotation "
                    f"(|R^T R - I| <= {MAX_ROTATION_ERROR:g}; a singular one is refused)"))
        determinant = tf.linalg.det(checked[name][:, :3, :3])
        checks.append(tf.debugging.assert_less_equal(
            tf.abs(determinant - 1), tf.constant(MAX_DETERMINANT_ERROR, determinant.dtype),
            message=f"{name}: expected a proper rotation in [:3, :3], det +1 (within "
                    f"{MAX_DETERMINANT_ERROR:g}), not a reflection (det -1)"))
    checks.append(tf.debugging.assert_non_negative(
        checked["shutter"], message="shutter: expected an exposure time >= 0 s"))
    checks.append(tf.debugging.assert_non_negative(
        checked["camera_readout_done_time"] - checked["camera_trigger_time"]
        - checked["shutter"],
        message="camera_readout_done_time: expected >= camera_trigger_time + shutter (the "
                "readout ends after the exposure of the first line)"))
    for name in ("camera_trigger_time", "camera_readout_done_time"):
        checks.append(tf.debugging.assert_less_equal(
            tf.abs(checked[name] - checked["pose_timestamp"]),
            tf.constant(MAX_CAPTURE_TIME_S, tf.float64),
            message=f"{name}: expected within {MAX_CAPTURE_TIME_S:g} s of pose_timestamp"))
    checks.append(tf.debugging.assert_positive(
        checked["intrinsic"][:, :2], message="intrinsic: expected focal lengths f_u, f_v > 0"))
    direction = checked["rolling_shutter_direction"]
    checks.append(tf.debugging.assert_equal(
        (direction >= camera.TOP_TO_BOTTOM) & (direction <= camera.GLOBAL_SHUTTER), True,
        message="rolling_shutter_direction: expected 1..5 as WOD (5: global shutter)"))
    image_shape = tf.shape(checked["image"])
    checks.append(tf.debugging.assert_positive(
        image_shape[1] * image_shape[2], message="image: expected a crop of at least 1 x 1 px"))
    count = checked["num_points"]
    checks.append(tf.debugging.assert_non_negative(
        count, message="num_points: expected 0 <= num_points"))
    checks.append(tf.debugging.assert_less_equal(
        count, tf.shape(checked["points_vehicle"])[1],
        message="num_points: expected num_points <= N, the rows of points_vehicle [B, N, 3]"))
    for name in ("width", "height"):
        checks.append(tf.debugging.assert_positive(
            checked[name], message=f"{name}: expected the full image size in px, > 0"))
    crop_box = checked["crop_box"]
    image_size_px = tf.cast(tf.stack([checked["width"], checked["height"]], -1), tf.float32)
    checks.append(tf.debugging.assert_less(
        crop_box[:, :2], crop_box[:, 2:],
        message="crop_box: expected x_min < x_max and y_min < y_max"))
    checks.append(tf.debugging.assert_positive(
        tf.minimum(crop_box[:, 2:], image_size_px) - tf.maximum(crop_box[:, :2], 0.0),
        message="crop_box: expected a box that overlaps the image [0, width] x [0, height]"))
    return checks


def _check_inputs(inputs):
    """inputs with shapes, batch sizes, values and their meaning checked (else
    InvalidArgumentError naming the input). The values are checked first, so that a NaN is
    reported as such, not as a relation it breaks."""
    checked = {name: tf.ensure_shape(inputs[name], spec.shape, name=name)
               for name, spec in INPUT_SPECS.items()}
    with tf.control_dependencies(_check_values(checked)):
        relations = _check_relations(checked)
    with tf.control_dependencies(relations):
        return {name: tf.identity(value) for name, value in checked.items()}


def preprocess(inputs, config):
    """Serving inputs (INPUT_SPECS) -> the model's input dict (CONTRACTS.md), made by
    decoding.model_inputs as the input pipeline makes it, from the points of
    points.select_points."""
    inputs = _check_inputs(inputs)
    example = {
        "image": crop.resize_crop(inputs["image"], config.crop_height_px, config.crop_width_px),
        "crop_box": inputs["crop_box"],
        "box_3d": inputs["box_3d"],
        "camera": {
            "intrinsic": inputs["intrinsic"],
            "extrinsic": inputs["extrinsic"],
            "width": tf.cast(inputs["width"], tf.float32),
            "height": tf.cast(inputs["height"], tf.float32),
            "rolling_shutter_direction": inputs["rolling_shutter_direction"],
            "velocity": inputs["velocity"],
            **{name: tf.cast(value, tf.float32)
               for name, value in schema.recentre(inputs).items()},
        },
    }
    points_vehicle, points_mask = select_points(
        inputs["points_vehicle"], inputs["num_points"], config.max_points)
    return decoding.model_inputs(example, points_vehicle, points_mask)


def serving_outputs(model, inputs):
    """The `serving_default` function: INPUT_SPECS inputs ->
    {keypoints_3d [B, 14, 3] (vehicle frame, m), keypoints_2d [B, 14, 2] (full-image px),
    keypoints_2d_valid [B, 14] bool (the projection is valid)}."""
    outputs = model(preprocess(inputs, model.config), training=False)
    return {name: outputs[name] for name in OUTPUT_NAMES}
