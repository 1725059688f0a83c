"""Evaluation of a trained HUM3DIL model on a split: predictions and Waymo's metrics.

`predict_split` runs the model (hum3dil_tf.run.load_model) over one ordered pass of a split
and returns per-example arrays (PREDICTION_KEYS, the keys of the --predictions .npz);
`summarize` turns them into numbers (metrics.summarize), over all examples and per class;
`concatenate` joins those of several data folders.
They are scored against one of LABELS: the `annotated` labels (as WOD evaluates) or the
`clean` ones, the exact labels that synthetic data with annotation error keeps beside them
(`check_clean_labels`). The report with its figures is hum3dil_tf.report's;
`records.count_splits` says how many records of those dataset.json declares were read.
"""

import numpy as np
import tensorflow as tf

from hum3dil_tf import camera, geometry, metrics
from hum3dil_tf.atomic_file import atomic_write
from hum3dil_tf.data import pipeline, schema, statistics
from hum3dil_tf.keypoints import NUM_JOINTS

LABELS = ("annotated", "clean")


class EvaluationError(Exception):
    """A user-facing problem (empty split, a joint never labelled for the baseline)."""


def check_clean_labels(data_dir):
    """EvaluationError unless data_dir's dataset.json says its records carry clean labels
    (`label_noise`, written by the synthetic generator from version 2 on)."""
    if "label_noise" not in schema.read_dataset_info(data_dir):
        raise EvaluationError(
            f"--labels clean: {data_dir} holds no clean labels (its dataset.json has no "
            "label_noise: WOD or older synthetic data, whose labels are the annotations); "
            "use --labels annotated")


def predict_split(model, data_dir, split, batch_size=32, box_noise=None, labels="annotated"):
    """Per-example arrays (PREDICTION_KEYS) over one ordered pass of `split` (N examples),
    with the labels and box_3d of `labels` (LABELS; box_3d sets the 3D object scale):

    id [N] str; class [N] str ("pedestrian" or "cyclist"); keypoints_3d_pred, keypoints_3d
    [N,14,3] (vehicle frame, m); keypoints_3d_visibility, keypoints_2d_visibility [N,14];
    keypoints_2d_pred, keypoints_2d [N,14,2] (full-image px); box_3d [N,7]; box_2d [N,4];
    num_points [N].
    Example i is the i-th of the pass (report.split_reader reads it back by that index).
    box_noise: None, or a data.box_noise.BoxNoise: the model sees perturbed boxes (and their
    points and crops); box_3d and the labels stay the record's.
    Raises EvaluationError when the split is missing or empty.
    """
    parts = []
    for x, y, metadata in _ordered_batches(data_dir, split, model.config, batch_size,
                                           box_noise):
        # Keras keeps its compiled predict function across calls and splits.
        out = model.predict_on_batch(x)
        parts.append(dict(_labels(x, y, metadata, labels),
                          keypoints_3d_pred=out["keypoints_3d"],
                          keypoints_2d_pred=out["keypoints_2d"]))
    return _concatenate(parts, data_dir, split)


def _ordered_batches(data_dir, split, config, batch_size, box_noise):
    """One ordered pass of split; EvaluationError when it has no shards."""
    try:
        return pipeline.eval_dataset(data_dir, split, config, batch_size, box_noise=box_noise)
    except FileNotFoundError as error:
        raise EvaluationError(str(error)) from error


def _labels(x, y, metadata, labels):
    """The per-example arrays of a batch that do not depend on the predictor, with the
    labels of `labels` (LABELS)."""
    if labels not in LABELS:
        raise ValueError(f"labels: expected one of {LABELS}, got {labels!r}")
    if labels == "clean":
        return dict(_labels(x, y, metadata, "annotated"), **{
            name: metadata[f"{name}_clean"].numpy()
            for name in ("keypoints_3d", "keypoints_2d", "keypoints_2d_visibility", "box_3d")})
    return {
        "id": metadata["id"].numpy().astype(str),
        "class": metadata["class"].numpy().astype(str),
        "keypoints_3d": y["keypoints_3d"].numpy(),
        "keypoints_3d_visibility": y["keypoints_3d_visibility"].numpy(),
        "keypoints_2d": y["keypoints_2d"].numpy(),
        "keypoints_2d_visibility": y["keypoints_2d_visibility"].numpy(),
        "box_3d": metadata["box_3d"].numpy(), "box_2d": metadata["box_2d"].numpy(),
        "num_points": metadata["num_points"].numpy()}


def _concatenate(parts, data_dir, split):
    if not parts:
        raise EvaluationError(f"{data_dir}/{split}: the split holds no readable example")
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def concatenate(predictions):
    """The arrays of several predict_split (or mean_pose_baseline) results, a list, one
    after the other: those of the splits of several data folders, as one."""
    return {key: np.concatenate([part[key] for part in predictions])
            for key in predictions[0]}


def summarize(predictions):
    """metrics.summarize over the arrays of predict_split, plus `per_class`: {class: the same
    keys over its examples} for each of schema.CLASSES that has examples (a class without any
    is left out; no per_class when the arrays hold no `class`). unscaled_3d and unscaled_2d
    list the ids of the examples left out of PCK and OKS (a box without volume or area)."""
    summary = _summarize(predictions)
    classes = predictions.get("class")
    if classes is not None:
        summary["per_class"] = {
            name: _summarize({key: value[classes == name] for key, value in predictions.items()})
            for name in schema.CLASSES if np.any(classes == name)}
    return summary


def _summarize(predictions):
    p = predictions
    return metrics.summarize(p["keypoints_3d_pred"], p["keypoints_3d"],
                             p["keypoints_3d_visibility"], p["box_3d"], p["keypoints_2d_pred"],
                             p["keypoints_2d"], p["keypoints_2d_visibility"], p["box_2d"],
                             ids=p["id"])


PREDICTION_KEYS = ("id", "class", "keypoints_3d_pred", "keypoints_3d", "keypoints_3d_visibility",
                   "keypoints_2d_pred", "keypoints_2d", "keypoints_2d_visibility", "box_3d",
                   "box_2d", "num_points")


def save_predictions(path, predictions):
    """Writes the PREDICTION_KEYS arrays to a .npz file, whole or not at all (FileWriteError
    naming path, which is then unchanged)."""
    arrays = {key: predictions[key] for key in PREDICTION_KEYS}
    atomic_write(path, lambda temporary: np.savez_compressed(temporary, **arrays))


def mean_pose_baseline(data_dir, split, config, batch_size=64, box_noise=None,
                       labels="annotated"):
    """The simple baseline: the mean training pose in the box frame, placed in each box.

    The mean is taken per joint over the labelled 3D joints of the train split. Returns the
    arrays of predict_split for `split` and `labels` with keypoints_3d_pred set to the placed
    mean pose (keypoints_2d_pred is its projection through the camera model, as for the
    network); box_noise as predict_split's (the pose is placed in the perturbed box).
    """
    try:
        mean_pose_box_m = statistics.mean_pose_box_m(data_dir, "train")
    except ValueError as error:
        raise EvaluationError(str(error)) from error
    parts = []
    for x, y, metadata in _ordered_batches(data_dir, split, config, batch_size, box_noise):
        batch_pose_box_m = tf.broadcast_to(mean_pose_box_m,
                                           [tf.shape(x["box_3d"])[0], NUM_JOINTS, 3])
        placed = geometry.box_to_vehicle(batch_pose_box_m, x["box_3d"])
        uv_px, _, _ = camera.project_into_image(placed, x["camera"])
        parts.append(dict(_labels(x, y, metadata, labels), keypoints_3d_pred=placed.numpy(),
                          keypoints_2d_pred=uv_px.numpy()))
    return _concatenate(parts, data_dir, split)
