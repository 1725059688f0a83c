"""The example schema (docs/CONTRACTS.md): the one place that writes and parses it.

One `tf.train.Example` is one person (a pedestrian or a cyclist, `object/class`) seen by one
camera. Writers (the synthetic generator, the WOD converters) call `encode_example` with plain
NumPy values; readers call `parse_example`.

Versions: 2 added `object/class`; version 1 datasets, which have none, read as pedestrians
(DEFAULTS), the only class their converters kept.

Precision: tf.train.Example holds float32 only. Waymo's global poses (translations of ~1e4 m)
and UNIX times (~1.5e9 s) do not survive that, so `encode_example` re-centres them, which
changes nothing physical because only relative poses and time differences matter:
  * the global frame is shifted so that the frame's vehicle sits at the origin
    (the translation of `frame/pose` is subtracted from both `frame/pose` and `camera/pose`);
  * `camera/timing` = [pose_timestamp, shutter, camera_trigger_time, camera_readout_done_time]
    with pose_timestamp subtracted from the three times (so timing[0] is 0; shutter is a length).
"""

import json
import os

import numpy as np
import tensorflow as tf

from hum3dil_tf.json_file import write_json
from hum3dil_tf.keypoints import NUM_JOINTS

# name -> (dtype, fixed length; None: variable length, N*3 values for lidar/points)
FLOAT, INT, BYTES = "float", "int64", "bytes"
FEATURES = {
    "id": (BYTES, 1),
    "subject_id": (BYTES, 1),
    "image/encoded": (BYTES, 1),
    "image/crop_box": (FLOAT, 4),
    "camera/name": (INT, 1),
    "camera/intrinsic": (FLOAT, 9),
    "camera/extrinsic": (FLOAT, 16),
    "camera/width": (INT, 1),
    "camera/height": (INT, 1),
    "camera/rolling_shutter_direction": (INT, 1),
    "camera/pose": (FLOAT, 16),
    "camera/velocity": (FLOAT, 6),
    "camera/timing": (FLOAT, 4),
    "frame/pose": (FLOAT, 16),
    "lidar/points": (FLOAT, None),  # N*3, vehicle frame, metres; N may be 0
    "box/3d": (FLOAT, 7),
    "box/2d": (FLOAT, 4),
    "keypoints/3d": (FLOAT, NUM_JOINTS * 3),
    "keypoints/3d_visibility": (INT, NUM_JOINTS),
    "keypoints/2d": (FLOAT, NUM_JOINTS * 2),
    "keypoints/2d_visibility": (INT, NUM_JOINTS),
    "object/class": (BYTES, 1),  # one of CLASSES
}
# What the person is, as WOD labels it: its Label.Type 2 (pedestrian) or 4 (cyclist, the rider
# and the bicycle in one box).
CLASSES = ("pedestrian", "cyclist")
# Features an example may leave out: encode_example writes, and parse_example reads, these
# values in their place (schema version 1 had no object/class).
DEFAULTS = {"object/class": "pedestrian"}

# camera/timing's values, by their image metadata names (hum3dil_tf.camera.IMAGE_METADATA_KEYS)
TIMING = ("pose_timestamp", "shutter", "camera_trigger_time", "camera_readout_done_time")
SHARD_PATTERN = "{prefix}-{index:05d}-of-{count:05d}.tfrecord"
SPLITS = ("train", "val", "test")
SCHEMA_VERSION = 2
READABLE_SCHEMA_VERSIONS = (1, 2)
FLOAT32_MAX = float(np.finfo(np.float32).max)

# Optional: the exact labels beside the annotated ones (synthetic data with annotation error),
# by the annotated feature they stand for. Absent (older or WOD data): clean = annotated.
CLEAN_FEATURES = {name: f"{name}_clean" for name in (
    "box/3d", "keypoints/3d", "keypoints/2d", "keypoints/2d_visibility")}
OPTIONAL_FEATURES = {clean: FEATURES[name] for name, clean in CLEAN_FEATURES.items()}
_ALL_FEATURES = {**FEATURES, **OPTIONAL_FEATURES}

# Plausible labels (implausible_labels): a box of 3D sizes in (0, MAX_BOX_SIZE_M] whose
# centre lies within MAX_BOX_RANGE_M of the vehicle, a 2D box of positive width and height,
# labelled 2D keypoints no farther than MAX_OUTSIDE_IMAGE_PX outside the image, and LiDAR
# points and labelled 3D keypoints within the box's diagonal + MAX_BEYOND_DIAGONAL_M of its
# centre.
MAX_BOX_SIZE_M = 10.0
MAX_BOX_RANGE_M = 1000.0
MAX_OUTSIDE_IMAGE_PX = 1000.0
MAX_BEYOND_DIAGONAL_M = 1.0
PLAUSIBILITY_CHECKS = (
    f"box/3d: a size (length, width, height) outside (0, {MAX_BOX_SIZE_M:g}] m",
    f"box/3d: the centre more than {MAX_BOX_RANGE_M:g} m from the vehicle",
    "box/2d: a width or height <= 0",
    f"keypoints/2d: a labelled keypoint more than {MAX_OUTSIDE_IMAGE_PX:g} px outside the "
    "image",
    "keypoints/3d: a labelled keypoint farther from the box centre than the box's diagonal "
    f"+ {MAX_BEYOND_DIAGONAL_M:g} m",
    "lidar/points: a point farther from the box centre than the box's diagonal + "
    f"{MAX_BEYOND_DIAGONAL_M:g} m",
)


def recentre(metadata):
    """The poses and times of image metadata re-centred as the module docstring says: the
    frame's vehicle at the global origin, times relative to pose_timestamp (shutter, a length,
    unchanged). The schema stores them so; the serving graph re-centres raw values alike.

    metadata: hum3dil_tf.camera's names, frame_pose, pose [..., 4, 4], pose_timestamp,
    shutter, camera_trigger_time, camera_readout_done_time [...] (NumPy, tensors, or Python
    floats, taken as float64). Returns those six as tensors of their dtype.
    """
    values = {name: tf.convert_to_tensor(metadata[name], dtype_hint=tf.float64)
              for name in ("frame_pose", "pose", *TIMING)}
    frame_pose, pose_timestamp = values["frame_pose"], values["pose_timestamp"]
    origin = tf.concat([frame_pose[..., :3, 3:], tf.zeros_like(frame_pose[..., 3:, 3:])], -2)
    shift = tf.concat([tf.zeros_like(frame_pose[..., :, :3]), origin], -1)  # the last column
    return dict(values, frame_pose=frame_pose - shift, pose=values["pose"] - shift,
                **{name: values[name] - pose_timestamp
                   for name in ("pose_timestamp", "camera_trigger_time",
                                "camera_readout_done_time")})


def camera_inputs(parsed):
    """The camera group (hum3dil_tf.camera.CAMERA_KEYS: the calibration and image metadata)
    of a parsed example (parse_example's dict, tensors or NumPy), as the model takes it:
    tensors, extrinsic and poses [4, 4], width and height float32, rolling_shutter_direction
    int32, times float32 scalars."""
    pose_timestamp, shutter, trigger, readout_done = tf.unstack(parsed["camera/timing"])
    return {
        "intrinsic": tf.convert_to_tensor(parsed["camera/intrinsic"]),
        "extrinsic": tf.reshape(parsed["camera/extrinsic"], [4, 4]),
        "width": tf.cast(parsed["camera/width"], tf.float32),
        "height": tf.cast(parsed["camera/height"], tf.float32),
        "rolling_shutter_direction": tf.cast(parsed["camera/rolling_shutter_direction"],
                                             tf.int32),
        "pose": tf.reshape(parsed["camera/pose"], [4, 4]),
        "velocity": tf.convert_to_tensor(parsed["camera/velocity"]),
        "pose_timestamp": pose_timestamp,
        "shutter": shutter,
        "camera_trigger_time": trigger,
        "camera_readout_done_time": readout_done,
        "frame_pose": tf.reshape(parsed["frame/pose"], [4, 4]),
    }


def _recentred_values(values):
    """A copy of encode_example's values with poses and times re-centred (recentre)."""
    timing = np.asarray(values["camera/timing"], np.float64)
    metadata = {"frame_pose": np.asarray(values["frame/pose"], np.float64).reshape(4, 4),
                "pose": np.asarray(values["camera/pose"], np.float64).reshape(4, 4),
                **dict(zip(TIMING, timing))}
    recentred = {name: value.numpy() for name, value in recentre(metadata).items()}
    return dict(values, **{"frame/pose": recentred["frame_pose"],
                           "camera/pose": recentred["pose"],
                           "camera/timing": np.stack([recentred[name] for name in TIMING])})


def validate(values):
    """Checks NumPy values against FEATURES (those of DEFAULTS may be absent); raises
    ValueError naming the bad feature."""
    values = {**DEFAULTS, **values}
    missing = sorted(set(FEATURES) - set(values))
    if missing:
        raise ValueError(f"example is missing features: {missing}")
    extra = sorted(set(values) - set(_ALL_FEATURES))
    if extra:
        raise ValueError(f"example has unknown features: {extra}")
    for name, (kind, length) in _ALL_FEATURES.items():
        if name not in values:
            continue
        value = values[name]
        if kind == BYTES:
            if not isinstance(value, (bytes, str)):
                raise ValueError(f"{name}: expected bytes or str, got {type(value).__name__}")
            continue
        array = np.asarray(value).reshape(-1)
        if length is None:
            if array.size % 3:
                raise ValueError(f"{name}: expected N*3 values, got {array.size}")
        elif array.size != length:
            raise ValueError(f"{name}: expected {length} values, got {array.size}")
        if kind == FLOAT and not np.all(np.abs(array) <= FLOAT32_MAX):
            wrong = array[~(np.abs(array) <= FLOAT32_MAX)][0]
            raise ValueError(f"{name}: expected finite float32 values (magnitude <= "
                             f"{FLOAT32_MAX:.2g}), got {wrong:g}")
    for name in ("keypoints/3d_visibility", "keypoints/2d_visibility",
                 "keypoints/2d_visibility_clean"):
        vis = np.asarray(values.get(name, 0)).reshape(-1)
        if np.any((vis < 0) | (vis > 2)):
            raise ValueError(f"{name}: expected values in {{0, 1, 2}}, got {sorted(set(vis))}")
    object_class = values["object/class"]
    if isinstance(object_class, bytes):
        object_class = object_class.decode(errors="replace")
    if object_class not in CLASSES:
        raise ValueError(f"object/class: expected one of {CLASSES}, got {object_class!r}")


def encode_example(values):
    """Serializes a dict of NumPy values (FEATURES names; poses and times in float64 as WOD
    gives them) into a tf.train.Example string."""
    validate(values)
    values = _recentred_values({**DEFAULTS, **values})
    feature = {}
    for name, (kind, _) in _ALL_FEATURES.items():
        if name not in values:
            continue
        value = values[name]
        if kind == BYTES:
            value = value.encode() if isinstance(value, str) else value
            feature[name] = tf.train.Feature(bytes_list=tf.train.BytesList(value=[value]))
        elif kind == INT:
            ints = np.asarray(value, np.int64).reshape(-1)
            feature[name] = tf.train.Feature(int64_list=tf.train.Int64List(value=ints))
        else:
            floats = np.asarray(value, np.float32).reshape(-1)
            feature[name] = tf.train.Feature(float_list=tf.train.FloatList(value=floats))
    example = tf.train.Example(features=tf.train.Features(feature=feature))
    # Protobuf writes map entries (the features) in an order that can change from one process
    # to the next; deterministic serialization sorts them, so equal values give equal bytes.
    return example.SerializeToString(deterministic=True)


def _parse_spec():
    spec = {}
    for name, (kind, _) in _ALL_FEATURES.items():
        dtype = {FLOAT: tf.float32, INT: tf.int64, BYTES: tf.string}[kind]
        # Fixed-length features are parsed as variable length so that a wrong size gets
        # an error naming the feature instead of TensorFlow's generic one.
        spec[name] = tf.io.VarLenFeature(dtype)
    return spec


PARSE_SPEC = _parse_spec()


def parse_example(serialized):
    """Parses one serialized example into a dict of tensors with their schema shapes:
    scalars for bytes and single ints, [L] for fixed-length floats, [N, 3] for lidar/points;
    a feature of DEFAULTS that the record lacks reads as its default, and an absent
    OPTIONAL_FEATURES entry as its annotated feature's value. Raises
    tf.errors.InvalidArgumentError naming the feature when a size is wrong, a float is not
    finite or object/class is not one of CLASSES."""
    parsed = tf.io.parse_single_example(serialized, PARSE_SPEC)
    out = {}
    annotated = {clean: name for name, clean in CLEAN_FEATURES.items()}
    for name, (kind, length) in _ALL_FEATURES.items():
        value = tf.sparse.to_dense(parsed[name])
        if name in annotated:
            value = tf.cond(tf.size(value) > 0, lambda v=value: v,
                            lambda n=annotated[name]: tf.reshape(out[n], [-1]))
        if name in DEFAULTS:
            value = tf.cond(tf.size(value) > 0, lambda value=value: value,
                            lambda name=name: tf.constant([DEFAULTS[name]]))
        if length is None:
            tf.debugging.assert_equal(
                tf.size(value) % 3, 0, message=f"{name}: expected N*3 values")
            value = tf.reshape(value, [-1, 3])
        else:
            tf.debugging.assert_equal(
                tf.size(value), length, message=f"{name}: expected {length} values")
            value = tf.reshape(value, [length])
            if length == 1:
                value = value[0]
        if kind == FLOAT:
            tf.debugging.assert_all_finite(value, message=f"{name}: expected finite values")
        out[name] = value
    tf.debugging.assert_equal(
        tf.reduce_any(tf.equal(out["object/class"], CLASSES)), True,
        message=f"object/class: expected one of {CLASSES}")
    return out


def implausible_labels(features):
    """Which of PLAUSIBILITY_CHECKS a parsed example (parse_example's dict) fails: bool
    [len(PLAUSIBILITY_CHECKS)]. Only labelled keypoints (visibility > 0) count."""
    box = features["box/3d"]
    centre, size = box[:3], box[3:6]
    reach_m2 = tf.square(tf.norm(size) + MAX_BEYOND_DIAGONAL_M)  # squared: no sqrt per point

    def beyond_reach(points, labelled):
        return tf.reduce_any(labelled & (tf.reduce_sum(tf.square(points - centre), -1) > reach_m2))

    box_2d = features["box/2d"]
    image_size = tf.cast(tf.stack([features["camera/width"], features["camera/height"]]),
                         tf.float32)
    uv = tf.reshape(features["keypoints/2d"], [-1, 2])
    outside = tf.reduce_any((uv < -MAX_OUTSIDE_IMAGE_PX)
                            | (uv > image_size + MAX_OUTSIDE_IMAGE_PX), axis=-1)
    return tf.stack([
        tf.reduce_any((size <= 0) | (size > MAX_BOX_SIZE_M)),
        tf.reduce_sum(tf.square(centre)) > MAX_BOX_RANGE_M**2,
        (box_2d[2] <= box_2d[0]) | (box_2d[3] <= box_2d[1]),
        tf.reduce_any((features["keypoints/2d_visibility"] > 0) & outside),
        beyond_reach(tf.reshape(features["keypoints/3d"], [-1, 3]),
                     features["keypoints/3d_visibility"] > 0),
        beyond_reach(features["lidar/points"], True),
    ])


def shard_path(directory, prefix, index, count):
    """Path of shard `index` of `count` in directory, e.g. train-00000-of-00004.tfrecord."""
    return os.path.join(directory, SHARD_PATTERN.format(prefix=prefix, index=index, count=count))


def split_files(root, split):
    """Sorted TFRecord shard paths of `split` under the dataset folder root."""
    pattern = os.path.join(root, split, "*.tfrecord")
    return sorted(tf.io.gfile.glob(pattern))


def write_dataset_info(root, info):
    """Writes root/dataset.json (source, counts per split, seed, ...) with the schema version."""
    write_json(os.path.join(root, "dataset.json"), dict(info, schema_version=SCHEMA_VERSION),
               sort_keys=True)


class DatasetError(ValueError):
    """A dataset folder that cannot be used as asked: an unreadable dataset.json, damaged
    records under `strict`, a split without the examples a run needs. The CLIs print the
    message as one line."""


def read_dataset_info(root):
    """root/dataset.json as a dict. FileNotFoundError when absent; DatasetError naming the file
    when it is not a JSON object, has a schema_version not in READABLE_SCHEMA_VERSIONS or a
    count that is not one."""
    path = os.path.join(root, "dataset.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no dataset.json; is {root!r} a hum3dil dataset folder?")
    try:
        with open(path, encoding="utf-8") as f:
            info = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from error
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(info).__name__}")
    version = info.get("schema_version", SCHEMA_VERSION)
    if version not in READABLE_SCHEMA_VERSIONS:
        raise DatasetError(f"{path}: schema_version {version!r}; this code reads versions "
                           f"{', '.join(map(str, READABLE_SCHEMA_VERSIONS))}")
    counts = info.get("counts", {})
    if not isinstance(counts, dict):
        raise DatasetError(f"{path}: counts: expected an object of split -> count")
    for split in counts:
        _declared(counts[split], f"{path}: counts.{split}")
    return info


def declared_examples(info, split):
    """The number of examples that dataset.json (read_dataset_info) declares for split, or
    None when it declares none. counts[split] is {"examples": N, ...} (synthetic) or N (WOD)."""
    counts = info.get("counts", {})
    return _declared(counts[split], split) if split in counts else None


def _declared(value, where):
    examples = value.get("examples") if isinstance(value, dict) else value
    if isinstance(examples, bool) or not isinstance(examples, int) or examples < 0:
        raise DatasetError(f"{where}: expected a count of examples >= 0 (N or "
                           f"{{\"examples\": N}}), got {value!r}")
    return examples
