"""Statistics of a dataset split (NumPy results): what training starts from."""

import numpy as np
import tensorflow as tf

from hum3dil_tf import geometry
from hum3dil_tf.data import schema
from hum3dil_tf.keypoints import NUM_JOINTS

_FEATURES = {"box/3d": tf.io.FixedLenFeature([7], tf.float32),
             "keypoints/3d": tf.io.FixedLenFeature([NUM_JOINTS * 3], tf.float32),
             "keypoints/3d_visibility": tf.io.FixedLenFeature([NUM_JOINTS], tf.int64)}


def mean_pose_box_m(data_dir, split="train"):
    """The mean labelled 3D pose of a split in the box frame: [14, 3] float32 (m), per joint
    over the records where that joint is labelled (visibility > 0).

    Only the box and the 3D keypoints are parsed. Records that do not parse are left out here
    (the training pipeline counts and reports them). Raises ValueError naming the split when
    a joint is never labelled."""
    files = schema.split_files(data_dir, split)
    if not files:
        raise FileNotFoundError(f"{data_dir}/{split}: no *.tfrecord shards")

    def box_frame(serialized):
        features = tf.io.parse_single_example(serialized, _FEATURES)
        keypoints = tf.reshape(features["keypoints/3d"], [NUM_JOINTS, 3])
        labelled = features["keypoints/3d_visibility"] > 0
        return geometry.vehicle_to_box(keypoints, features["box/3d"]), labelled

    records = (tf.data.TFRecordDataset(files).map(box_frame, num_parallel_calls=tf.data.AUTOTUNE)
               .ignore_errors().batch(1024))
    total_m, count = np.zeros((NUM_JOINTS, 3)), np.zeros((NUM_JOINTS, 1))
    for keypoints, labelled in records.as_numpy_iterator():
        total_m += (keypoints * labelled[..., None]).sum(axis=0)
        count += labelled.sum(axis=0)[:, None]
    if not count.all():
        raise ValueError(f"{data_dir}/{split}: joints {np.flatnonzero(count[:, 0] == 0).tolist()} "
                         "are never labelled in 3D; the mean pose needs every joint")
    return (total_m / count).astype(np.float32)
