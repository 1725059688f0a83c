"""Masked L3D / L2D: what counts, what does not, and no NaN anywhere."""

import numpy as np
import tensorflow as tf

from hum3dil_tf import losses

RNG = np.random.default_rng(0)


def _random(shape, scale=1.0):
    return tf.constant(RNG.normal(scale=scale, size=shape), tf.float32)


def _per_sample_mean(distances, labelled):
    """The paper's reduction, written out: mean over each sample's labelled joints, then over
    the samples that have any."""
    per_sample = [d[m].mean() for d, m in zip(distances, labelled) if m.any()]
    return np.mean(per_sample)


def test_loss_3d_is_the_mean_over_samples_of_the_mean_over_their_labelled_joints():
    pred, true = _random([4, 14, 3]), _random([4, 14, 3])
    visibility = RNG.integers(0, 3, size=[4, 14])
    visibility[2] = 0  # a sample without 3D labels does not count
    labelled = visibility > 0
    distances = np.linalg.norm(pred.numpy() - true.numpy(), axis=-1)
    expected = _per_sample_mean(distances, labelled)
    got = losses.loss_3d(pred, true, tf.constant(visibility, tf.int32))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5)


def test_unlabelled_joints_do_not_count_even_when_nan():
    pred, true = _random([2, 14, 3]), _random([2, 14, 3]).numpy()
    visibility = np.zeros([2, 14], np.int32)
    visibility[0, :5] = 2
    reference = losses.loss_3d(pred, tf.constant(true), visibility)
    true[0, 5:] = np.nan
    true[1] = 1e6
    with tf.GradientTape() as tape:
        tape.watch(pred)
        loss = losses.loss_3d(pred, tf.constant(true), visibility)
    gradient = tape.gradient(loss, pred).numpy()
    np.testing.assert_allclose(loss.numpy(), reference.numpy(), rtol=1e-6)
    assert np.all(np.isfinite(gradient))
    assert np.all(gradient[0, 5:] == 0) and np.all(gradient[1] == 0)
    assert np.any(gradient[0, :5] != 0)


def test_no_labels_gives_zero_and_zero_gradient():
    pred = _random([2, 14, 3])
    with tf.GradientTape() as tape:
        tape.watch(pred)
        loss = losses.loss_3d(pred, tf.zeros([2, 14, 3]), tf.zeros([2, 14], tf.int32))
    assert loss.numpy() == 0.0
    np.testing.assert_array_equal(tape.gradient(loss, pred).numpy(), 0.0)


def test_gradient_is_finite_at_zero_distance():
    pred = _random([1, 14, 3])
    with tf.GradientTape() as tape:
        tape.watch(pred)
        loss = losses.loss_3d(pred, pred, tf.fill([1, 14], 2))
    assert np.all(np.isfinite(tape.gradient(loss, pred).numpy()))
    assert loss.numpy() < 1e-3


def test_loss_2d_excludes_joint_13_and_invalid_projections():
    pred, true = _random([2, 14, 2], 50.0), _random([2, 14, 2], 50.0)
    valid = np.ones([2, 14], bool)
    valid[1, 3] = False
    visibility = np.full([2, 14], 2, np.int32)
    counted = valid.copy()
    counted[:, 13] = False
    expected = _per_sample_mean(np.linalg.norm(pred.numpy() - true.numpy(), axis=-1), counted)
    got = losses.loss_2d(pred, tf.constant(valid), true, visibility)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5)


def test_an_example_with_only_2d_labels_counts_only_in_loss_2d():
    pred_3d, true_3d = _random([2, 14, 3]), _random([2, 14, 3])
    pred_2d, true_2d = _random([2, 14, 2], 50.0), _random([2, 14, 2], 50.0)
    valid = tf.ones([2, 14], tf.bool)
    # Example 0 has 3D labels only, example 1 2D labels only.
    visibility_3d = tf.constant([[2] * 14, [0] * 14], tf.int32)
    visibility_2d = tf.constant([[0] * 14, [1] * 14], tf.int32)
    l3d = losses.loss_3d(pred_3d, true_3d, visibility_3d)
    l2d = losses.loss_2d(pred_2d, valid, true_2d, visibility_2d)
    np.testing.assert_allclose(
        l3d.numpy(), losses.loss_3d(pred_3d[:1], true_3d[:1], visibility_3d[:1]).numpy(), rtol=1e-6)
    np.testing.assert_allclose(
        l2d.numpy(),
        losses.loss_2d(pred_2d[1:], valid[1:], true_2d[1:], visibility_2d[1:]).numpy(), rtol=1e-6)
    assert losses.loss_2d(pred_2d[:1], valid[:1], true_2d[:1], visibility_2d[:1]).numpy() == 0


def test_a_sample_weighs_the_same_whatever_its_number_of_labelled_joints():
    # Sample 0: one labelled joint 1 m off; sample 1: 14 labelled joints exactly right.
    # Per sample, then over samples: (1 + 0) / 2. Pooled over joints it would be 1 / 15.
    pred = np.zeros([2, 14, 3], np.float32)
    true = np.zeros([2, 14, 3], np.float32)
    true[0, 4] = [1.0, 0.0, 0.0]
    visibility = np.zeros([2, 14], np.int32)
    visibility[0, 4] = 2
    visibility[1] = 1
    got = losses.loss_3d(tf.constant(pred), tf.constant(true), tf.constant(visibility))
    np.testing.assert_allclose(got.numpy(), 0.5, atol=2e-4)  # EPSILON: 1e-4 m a joint
