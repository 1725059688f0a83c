"""One record -> the model's inputs: decoding, and the one place that makes the model's input
dict from an example and its chosen points (the serving graph's preprocessing calls it too).

Decoding parses a record (`schema.parse_example`), decodes the JPEG crop and resizes it
(`crop.resize_crop`, the serving graph's resize too); a JPEG truncated after a valid header
decodes as far as it goes, the rest filled in (tf.io.decode_jpeg's try_recover_truncated).
Evaluation with box noise (`box_noise`) re-takes the points and the crop before the resize.
`to_model_inputs` then chooses the points (`points.sample_points`: shuffled, trimmed or
zero-padded to max_points). Points and labels stay in the vehicle frame: the model moves the
points into the box frame itself, and L3D is the same in either frame.

Depth: nothing here builds the depth channel. The model renders it (its DepthMap layer) from
the same points and camera, so training, evaluation and the exported serving graph
share one code path.
"""

import functools

import tensorflow as tf

from hum3dil_tf import crop
from hum3dil_tf.data import box_noise as box_noise_lib
from hum3dil_tf.data import schema
from hum3dil_tf.data.points import sample_points
from hum3dil_tf.keypoints import NUM_JOINTS

# Model inputs that an example carries unchanged; model_inputs adds the chosen points.
UNCHANGED_INPUT_KEYS = ("image", "crop_box", "box_3d", "camera")


def decode_example(serialized, crop_height_px, crop_width_px):
    """One serialized record -> an example: a dict in the vehicle frame.

    Keys: `camera`, the camera group of docs/CONTRACTS.md (schema.camera_inputs, unbatched:
    extrinsic, pose, frame_pose [4, 4], times scalars, width and height float32,
    rolling_shutter_direction int32), `image` [H, W, 3] in [0, 1], `crop_box` [4], `box_3d`
    [7], `box_2d` [4] (px), `points` [N, 3] (vehicle frame, m), `keypoints_3d` [14, 3]
    (vehicle frame, m), `keypoints_2d` [14, 2] (px), both visibilities int32 [14], `id`, and
    the exact labels beside these annotated ones (schema.CLEAN_FEATURES; the annotated ones
    where the record has none): `box_3d_clean`, `keypoints_3d_clean`, `keypoints_2d_clean`,
    `keypoints_2d_visibility_clean`; `class` (string, one of schema.CLASSES). Raises
    InvalidArgumentError for a record that does not parse (see schema.parse_example).
    """
    return resized(decode_stored_example(serialized), crop_height_px, crop_width_px)


def decode_stored_example(serialized):
    """decode_example's example with `image` the stored crop, uint8 [h, w, 3]."""
    features = schema.parse_example(serialized)
    return {
        "id": features["id"],
        "class": features["object/class"],
        "image": tf.io.decode_jpeg(features["image/encoded"], channels=3,
                                   try_recover_truncated=True, acceptable_fraction=0.0),
        "crop_box": features["image/crop_box"],
        "points": features["lidar/points"],
        "box_3d": features["box/3d"],
        "box_2d": features["box/2d"],
        "camera": schema.camera_inputs(features),
        "keypoints_3d": tf.reshape(features["keypoints/3d"], [NUM_JOINTS, 3]),
        "keypoints_3d_visibility": tf.cast(features["keypoints/3d_visibility"], tf.int32),
        "keypoints_2d": tf.reshape(features["keypoints/2d"], [NUM_JOINTS, 2]),
        "keypoints_2d_visibility": tf.cast(features["keypoints/2d_visibility"], tf.int32),
        "box_3d_clean": features["box/3d_clean"],
        "keypoints_3d_clean": tf.reshape(features["keypoints/3d_clean"], [NUM_JOINTS, 3]),
        "keypoints_2d_clean": tf.reshape(features["keypoints/2d_clean"], [NUM_JOINTS, 2]),
        "keypoints_2d_visibility_clean": tf.cast(features["keypoints/2d_visibility_clean"],
                                                 tf.int32),
    }


def resized(example, crop_height_px, crop_width_px):
    """example with its `image` resized to [H, W, 3] in [0, 1] (crop.resize_crop)."""
    return dict(example, image=crop.resize_crop(example["image"], crop_height_px,
                                                crop_width_px))


def model_inputs(example, points_vehicle, points_mask):
    """The model's input dict x (docs/CONTRACTS.md) of an example and its chosen points,
    batched or not: the UNCHANGED_INPUT_KEYS of example, and `points_vehicle` [..., T, 3]
    (vehicle frame, m) with the rows that points_mask [..., T] (1 real, 0 padding) marks as
    padding set to +0, and `points_mask`."""
    x = {key: example[key] for key in UNCHANGED_INPUT_KEYS}
    x.update(points_vehicle=tf.where(points_mask[..., None] > 0, points_vehicle, 0.0),
             points_mask=points_mask)
    return x


def to_model_inputs(example, max_points, seed=None):
    """An example of decode_example -> (x, y, metadata), unbatched: the model's inputs and
    labels of docs/CONTRACTS.md, and the metadata (`id`, `class`, `num_points`, `box_2d`;
    `box_3d`: the labelled box, `labelled_box_3d` where box noise set one, else `box_3d`; and
    the exact labels: `box_3d_clean` [7], `keypoints_3d_clean` [14, 3] (vehicle frame, m),
    `keypoints_2d_clean` [14, 2] (px), `keypoints_2d_visibility_clean` [14]).

    The points are shuffled and trimmed or zero-padded to max_points (sample_points with
    `seed`); points and joints stay in the vehicle frame; unlabelled joints (visibility 0)
    are zeros.
    """
    box_3d = example["box_3d"]
    points_vehicle, points_mask = sample_points(example["points"], max_points, seed)
    x = model_inputs(example, points_vehicle, points_mask)
    labelled_3d = tf.cast(example["keypoints_3d_visibility"] > 0, tf.float32)[:, None]
    labelled_2d = tf.cast(example["keypoints_2d_visibility"] > 0, tf.float32)[:, None]
    clean_2d = tf.cast(example["keypoints_2d_visibility_clean"] > 0, tf.float32)[:, None]
    metadata = {"id": example["id"], "class": example["class"],
                "num_points": tf.shape(example["points"])[0],
                "box_2d": example["box_2d"], "box_3d": example.get("labelled_box_3d", box_3d),
                "box_3d_clean": example["box_3d_clean"],
                "keypoints_3d_clean": example["keypoints_3d_clean"] * labelled_3d,
                "keypoints_2d_clean": example["keypoints_2d_clean"] * clean_2d,
                "keypoints_2d_visibility_clean": example["keypoints_2d_visibility_clean"]}
    y = {
        "keypoints_3d": example["keypoints_3d"] * labelled_3d,
        "keypoints_3d_visibility": example["keypoints_3d_visibility"],
        "keypoints_2d": example["keypoints_2d"] * labelled_2d,
        "keypoints_2d_visibility": example["keypoints_2d_visibility"],
    }
    return x, y, metadata


# tf.data traces a map function anew for every dataset it builds (1-2 s each for the decoding
# below, on every training run and evaluation pass); a tf.function is traced once per process
# and setting, and the datasets built later call its graph.
@functools.lru_cache(maxsize=None)
def decoder(crop_height_px, crop_width_px):
    """A tf.function serialized -> the example of decode_example."""
    return tf.function(lambda serialized: decode_example(serialized, crop_height_px,
                                                         crop_width_px))


@functools.lru_cache(maxsize=None)
def evaluation_decoder(crop_height_px, crop_width_px, max_points, seed, box_noise=None):
    """A tf.function serialized -> (x, y, metadata) of an evaluation example, whose point
    sample depends only on seed and the example's id; with box_noise (a box_noise.BoxNoise)
    its box is perturbed and its points and crop re-taken (box_noise.perturb_example)."""
    @tf.function
    def decode(serialized):
        example = decode_stored_example(serialized)
        if box_noise is not None:
            example = box_noise_lib.perturb_example(example, box_noise)
        example = resized(example, crop_height_px, crop_width_px)
        id_seed = tf.strings.to_hash_bucket_fast(example["id"], 2**62)
        sample_seed = tf.stack([tf.constant(seed, tf.int64), id_seed])
        return to_model_inputs(example, max_points, sample_seed)
    return decode
