"""Statistics of a dataset split (NumPy results): what training starts from."""

import numpy as np
import tensorflow as tf

from hum3dil_tf import geometry
from hum3dil_tf.data import records, schema
from hum3dil_tf.keypoints import NUM_JOINTS

_FEATURES = {"box/3d": tf.io.FixedLenFeature([7], tf.float32),
             "keypoints/3d": tf.io.FixedLenFeature([NUM_JOINTS * 3], tf.float32),
             "keypoints/3d_visibility": tf.io.FixedLenFeature([NUM_JOINTS], tf.int64)}


def mean_pose_box_m(data_dir, split="train"):
    """The mean labelled 3D pose of a split in the box frame: [14, 3] float32 (m), per joint
    over the records where that joint is labelled (visibility > 0).

    Records that do not parse or have implausible labels are left out, as in training
    (records.usable_records; records.count_records counts and reports them). Raises
    ValueError naming the split when a joint is never labelled."""
    total_m, count = _labelled_sums(data_dir, split)
    if not count.all():
        raise ValueError(f"{data_dir}/{split}: joints {np.flatnonzero(count == 0).tolist()} "
                         "are never labelled in 3D; the mean pose needs every joint")
    return (total_m / count[:, None]).astype(np.float32)


def pose_prior_box_m(data_dir, split="train"):
    """The pose an untrained model predicts (HUM3DIL.set_pose_prior): mean_pose_box_m's mean
    of each joint that the split labels in 3D, the box centre (0, 0, 0) for each joint that
    it never labels (every joint of a split without 3D labels). data_dir: a dataset folder,
    or a list of them (the mean over all their splits' labels). Returns ([14, 3] float32 m,
    the indices of the joints never labelled)."""
    folders = data_dir if isinstance(data_dir, (list, tuple)) else [data_dir]
    sums = [_labelled_sums(folder, split) for folder in folders]
    total_m, count = sum(total for total, _ in sums), sum(count for _, count in sums)
    prior_m = np.divide(total_m, count[:, None], out=np.zeros_like(total_m),
                        where=count[:, None] > 0)
    return prior_m.astype(np.float32), np.flatnonzero(count == 0).tolist()


def _labelled_sums(data_dir, split):
    """Sum of each joint's labelled 3D positions in the box frame [14, 3] (m) over a split's
    usable records, and the number of records labelling it [14]."""
    files = schema.split_files(data_dir, split)
    if not files:
        raise FileNotFoundError(f"{data_dir}/{split}: no *.tfrecord shards")

    def box_frame(serialized):
        features = tf.io.parse_single_example(serialized, _FEATURES)
        keypoints = tf.reshape(features["keypoints/3d"], [NUM_JOINTS, 3])
        labelled = features["keypoints/3d_visibility"] > 0
        return geometry.vehicle_to_box(keypoints, features["box/3d"]), labelled

    labels = (records.usable_records(files)
              .map(box_frame, num_parallel_calls=tf.data.AUTOTUNE).batch(1024))
    total_m, count = np.zeros((NUM_JOINTS, 3)), np.zeros(NUM_JOINTS)
    for keypoints, labelled in labels.as_numpy_iterator():
        total_m += (keypoints * labelled[..., None]).sum(axis=0)
        count += labelled.sum(axis=0)
    return total_m, count
