"""Dataset statistics: the mean training pose, and the untrained model that predicts it."""

import numpy as np
import tensorflow as tf

from conftest import tiny_model_config
from hum3dil_tf import geometry
from hum3dil_tf.data import schema, statistics
from hum3dil_tf.model import build_model, dummy_inputs


def test_mean_pose_is_the_per_joint_mean_of_labelled_joints_in_the_box_frame(synthetic_data):
    poses, labelled = [], []
    for record in tf.data.TFRecordDataset(schema.split_files(synthetic_data, "train")):
        example = schema.parse_example(record)
        keypoints = tf.reshape(example["keypoints/3d"], [14, 3])
        poses.append(geometry.vehicle_to_box(keypoints, example["box/3d"]).numpy())
        labelled.append(example["keypoints/3d_visibility"].numpy() > 0)
    poses, labelled = np.stack(poses), np.stack(labelled)
    assert labelled.any(axis=1).sum() >= 2 and not labelled.all()  # a real mix of labels
    expected = np.stack([poses[labelled[:, j], j].mean(axis=0) for j in range(14)])
    got = statistics.mean_pose_box_m(synthetic_data, "train")
    assert got.shape == (14, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, atol=1e-5)
    assert got[13, 2] > got[11, 2] + 1.0  # head centre over 1 m above the left ankle


def test_an_untrained_model_predicts_its_pose_prior(synthetic_data):
    model = build_model(tiny_model_config())
    prior = statistics.mean_pose_box_m(synthetic_data, "train")
    model.set_pose_prior(prior)
    outputs = model(dummy_inputs(model.config, batch_size=2))
    np.testing.assert_allclose(outputs["keypoints_3d_box"].numpy(),
                               np.broadcast_to(prior, (2, 14, 3)), atol=0.02)  # m
