"""PointNet / PointNet++ encoders (Table 3 backbones) and their masked point-set ops."""

import dataclasses

import numpy as np
import pytest
import tensorflow as tf

from layer_testing import run_layer_test

from hum3dil_tf.config import get_preset
from hum3dil_tf.layers import point_ops
from hum3dil_tf.layers.point_tokens import CAMERA_DIM
from hum3dil_tf.layers.pointnet import PointNetEncoder
from hum3dil_tf.layers.pointnet2 import PointNet2Encoder
from hum3dil_tf.model import make_backbone

EMBED_DIM = 8
TOKEN_DIM = 5


POINTNET_KWARGS = dict(embed_dim=EMBED_DIM, mlp_widths=(16, 32))
POINTNET2_KWARGS = dict(embed_dim=EMBED_DIM, num_centroids=(32, 8), radii_m=(0.3, 0.8),
                        num_samples=(8, 16), mlp_widths=((16,), (16, 32)),
                        global_mlp_widths=(32,))


def tiny_pointnet():
    return PointNetEncoder(**POINTNET_KWARGS)


def tiny_pointnet2():
    return PointNet2Encoder(**POINTNET2_KWARGS)


ENCODERS = [tiny_pointnet, tiny_pointnet2]


def pedestrian(rng, num_points):
    """Tokens [n, C] and points [n, 3] in a 0.6 x 0.6 x 1.8 m box."""
    xyz = rng.uniform([-0.3, -0.3, -0.9], [0.3, 0.3, 0.9], (num_points, 3))
    return rng.normal(size=(num_points, TOKEN_DIM)).astype("float32"), xyz.astype("float32")


def pad(rng, tokens, xyz, size, real_positions=None):
    """Pads one set to `size` with garbage at the non-real positions (real order kept)."""
    if real_positions is None:
        real_positions = np.arange(len(xyz))
    padded_tokens = rng.normal(100.0, 50.0, (size, TOKEN_DIM)).astype("float32")
    padded_xyz = rng.uniform(-5.0, 5.0, (size, 3)).astype("float32")
    mask = np.zeros(size, "float32")
    padded_tokens[real_positions], padded_xyz[real_positions] = tokens, xyz
    mask[real_positions] = 1.0
    return padded_tokens, padded_xyz, mask


def batch(*sets):
    return tuple(tf.constant(np.stack(parts)) for parts in zip(*sets))


def fps_reference(xyz, num_centroids):
    """Greedy farthest point sampling from index 0, in NumPy."""
    picks, nearest = [0], np.full(len(xyz), np.inf)
    for _ in range(num_centroids - 1):
        nearest = np.minimum(nearest, np.sum((xyz - xyz[picks[-1]]) ** 2, -1))
        picks.append(int(np.argmax(nearest)))
    return picks


@pytest.mark.parametrize("make", ENCODERS)
def test_output_shape(make):
    rng = np.random.default_rng(0)
    sets = [pad(rng, *pedestrian(rng, n), 40) for n in (40, 25, 3)]
    layer = make()
    out = layer(*batch(*sets))
    assert out.shape == (3, 14, EMBED_DIM) and out.dtype == tf.float32
    assert layer.compute_output_shape((3, 40, TOKEN_DIM), (3, 40, 3)) == (3, 14, EMBED_DIM)


@pytest.mark.parametrize("make", ENCODERS)
def test_output_does_not_depend_on_padding(make):
    rng = np.random.default_rng(1)
    # 100 real points (more than the 32 first-level centroids) and 10 (fewer).
    people = [pedestrian(rng, 100), pedestrian(rng, 10)]
    layer = make()
    out_128 = layer(*batch(*[pad(rng, t, x, 128) for t, x in people]))
    out_256 = layer(*batch(*[pad(rng, t, x, 256) for t, x in people]))
    # Padding scattered among the real points, their order kept.
    scattered = [pad(rng, t, x, 256, np.sort(rng.choice(256, len(x), replace=False)))
                 for t, x in people]
    out_scattered = layer(*batch(*scattered))
    np.testing.assert_allclose(out_256, out_128, atol=1e-5)
    np.testing.assert_allclose(out_scattered, out_128, atol=1e-5)


def test_fps_picks_the_farthest_points_of_a_hand_made_set():
    real = [[0, 0, 0], [3, 0, 0], [0, 0, 1], [1, 0, 0], [-2, 0, 0]]
    far_padding = [50.0, 50.0, 50.0]
    xyz = np.array([far_padding, real[0], real[1], far_padding, real[2], real[3], real[4]],
                   "float32")
    mask = np.array([0, 1, 1, 0, 1, 1, 1], "float32")
    picks = point_ops.farthest_point_sample(xyz[None], mask[None], 3)
    # From the first real point (0,0,0): (3,0,0) at 3 m, then (-2,0,0) at 2 m from both.
    np.testing.assert_array_equal(picks, [[1, 2, 6]])


def test_fps_matches_greedy_reference_and_skips_padding():
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-1.0, 1.0, (3, 60, 3)).astype("float32")
    mask = (rng.uniform(size=(3, 60)) < 0.6).astype("float32")
    mask[:, 0] = 1.0  # the reference starts from index 0
    picks = point_ops.farthest_point_sample(tf.constant(xyz), tf.constant(mask), 12).numpy()
    for b in range(3):
        real = np.flatnonzero(mask[b])
        np.testing.assert_array_equal(picks[b], real[fps_reference(xyz[b, real], 12)])


def test_fps_with_fewer_real_points_than_centroids_repeats_real_points():
    rng = np.random.default_rng(3)
    _, xyz, mask = pad(rng, *pedestrian(rng, 5), 20, real_positions=[2, 4, 9, 11, 17])
    picks = point_ops.farthest_point_sample(xyz[None], mask[None], 8).numpy()[0]
    assert sorted(picks[:5]) == [2, 4, 9, 11, 17]
    assert set(picks[5:]) <= {2, 4, 9, 11, 17}
    empty = point_ops.farthest_point_sample(xyz[None], np.zeros((1, 20), "float32"), 4)
    np.testing.assert_array_equal(empty, [[0, 0, 0, 0]])  # documented: masked out by callers


def test_fps_with_fewer_rows_than_centroids_repeats_real_points():
    # A bucketed training batch can hold fewer rows than a level has centroids.
    rng = np.random.default_rng(5)
    _, xyz, mask = pad(rng, *pedestrian(rng, 3), 4, real_positions=[0, 2, 3])
    picks = point_ops.farthest_point_sample(xyz[None], mask[None], 6).numpy()[0]
    assert sorted(picks[:3]) == [0, 2, 3] and set(picks[3:]) <= {0, 2, 3}
    padded = np.concatenate([xyz, np.zeros((60, 3), "float32")])
    more_rows = point_ops.farthest_point_sample(padded[None], np.pad(mask, (0, 60))[None], 6)
    np.testing.assert_array_equal(more_rows.numpy()[0], picks)


@pytest.mark.parametrize("num_points, num_samples", [(80, 6), (5, 8)])
def test_ball_query_returns_first_real_points_within_radius(num_points, num_samples):
    rng = np.random.default_rng(4)
    xyz = rng.uniform(-1.0, 1.0, (2, num_points, 3)).astype("float32")
    mask = (rng.uniform(size=(2, num_points)) < 0.7).astype("float32")
    mask[:, :2] = 1.0
    centroids = np.stack([rng.choice(np.flatnonzero(m), 4) for m in mask]).astype("int32")
    radius_m = 0.6
    groups = point_ops.ball_query(xyz, mask, centroids, radius_m, num_samples).numpy()
    assert groups.shape == (2, 4, num_samples)
    for b in range(2):
        for s, centre in enumerate(centroids[b]):
            d = np.linalg.norm(xyz[b] - xyz[b, centre], axis=-1)
            inside = np.flatnonzero((d <= radius_m) & (mask[b] > 0))[:num_samples]
            group = groups[b, s]
            np.testing.assert_array_equal(group[:len(inside)], inside)
            assert np.all(group[len(inside):] == inside[0])
            assert centre in group


def test_masked_max_pool_ignores_padding_and_pools_empty_sets_to_zero():
    features = tf.constant([[[1.0, -3.0], [1e6, 1e6], [2.0, -4.0]], [[5.0, 5.0]] * 3])
    mask = tf.constant([[1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(point_ops.masked_max_pool(features, mask),
                                  [[2.0, -3.0], [0.0, 0.0]])


@pytest.mark.parametrize("make", ENCODERS)
def test_zero_point_pedestrian_gives_the_head_bias(make):
    rng = np.random.default_rng(5)
    tokens, xyz, _ = pad(rng, *pedestrian(rng, 1), 24)
    people = [pad(rng, *pedestrian(rng, 20), 24), (tokens, xyz, np.zeros(24, "float32"))]
    layer = make()
    out = layer(*batch(*people)).numpy()
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[1], np.reshape(layer.joint_head.bias, (14, EMBED_DIM)))


@pytest.mark.parametrize("make", ENCODERS)
def test_gradient_reaches_every_weight(make):
    rng = np.random.default_rng(6)
    inputs = batch(*[pad(rng, *pedestrian(rng, n), 48) for n in (48, 30, 12, 40)])
    layer = make()
    layer(*inputs)
    target = tf.constant(rng.normal(size=(4, 14, EMBED_DIM)).astype("float32"))
    with tf.GradientTape() as tape:
        loss = tf.reduce_sum(layer(*inputs) * target)
    grads = tape.gradient(loss, layer.trainable_variables)
    assert len(grads) == len(layer.trainable_variables) > 0
    for variable, grad in zip(layer.trainable_variables, grads):
        assert grad is not None and np.any(grad.numpy() != 0), variable.path


@pytest.mark.parametrize("make", ENCODERS)
def test_tf_function_with_dynamic_batch_matches_eager(make):
    rng = np.random.default_rng(7)
    layer = make()
    spec = [tf.TensorSpec([None, 32, TOKEN_DIM]), tf.TensorSpec([None, 32, 3]),
            tf.TensorSpec([None, 32])]
    traced = tf.function(layer.__call__, input_signature=spec)
    for size in (1, 3):
        inputs = batch(*[pad(rng, *pedestrian(rng, 20), 32) for _ in range(size)])
        np.testing.assert_allclose(traced(*inputs), layer(*inputs), atol=1e-5)


def _dense(inputs, units):
    return inputs * units + units  # a Dense layer's kernel and bias


@pytest.mark.parametrize("layer_cls, kwargs, num_weights, num_params", [
    # The shared MLP on [xyz; token], then the joint head to 14 x 8.
    (PointNetEncoder, POINTNET_KWARGS, 6,
     _dense(3 + TOKEN_DIM, 16) + _dense(16, 32) + _dense(32, 14 * EMBED_DIM)),
    # Level 1 on [xyz; token], level 2 on [relative xyz; level-1 feature], the global MLP on
    # [xyz; level-2 feature], the joint head.
    (PointNet2Encoder, POINTNET2_KWARGS, 10,
     _dense(3 + TOKEN_DIM, 16) + _dense(3 + 16, 16) + _dense(16, 32) + _dense(3 + 32, 32)
     + _dense(32, 14 * EMBED_DIM))], ids=["pointnet", "pointnet2"])
def test_shapes_weights_config_and_keras_round_trip(layer_cls, kwargs, num_weights, num_params):
    rng = np.random.default_rng(8)
    inputs = batch(*[pad(rng, *pedestrian(rng, n), 32) for n in (32, 7)])
    run_layer_test(layer_cls, kwargs, (2, 14, EMBED_DIM),
                   input_data=tuple(x.numpy() for x in inputs),
                   expected_num_trainable_weights=num_weights, expected_num_params=num_params,
                   atol=1e-5)


def test_pointnet2_rejects_sizes_of_different_lengths():
    with pytest.raises(ValueError, match="radii_m"):
        PointNet2Encoder(8, num_centroids=(16, 4), radii_m=(0.3,), num_samples=(8, 8),
                         mlp_widths=((8,), (8,)))


@pytest.mark.parametrize("make", ENCODERS)
def test_rejects_points_without_three_coordinates(make):
    with pytest.raises(ValueError, match="points_xyz"):
        make()(tf.zeros((1, 8, TOKEN_DIM)), tf.zeros((1, 8, 2)), tf.ones((1, 8)))


@pytest.mark.parametrize("preset", ["paper", "small"])
def test_presets_size_the_pointnets_like_their_transformer(preset):
    """Table 3 compares backbones: each preset's PointNets hold between half and twice the
    parameters of its Transformer."""
    config = get_preset(preset)
    tokens_shape = (1, config.max_points, CAMERA_DIM + config.feature_dim + config.fourier_dim)
    counts = {}
    for backbone in ("transformer", "pointnet", "pointnet++"):
        layer = make_backbone(dataclasses.replace(config, backbone=backbone))
        layer.build(tokens_shape, (1, config.max_points, 3))
        counts[backbone] = layer.count_params()
    for backbone in ("pointnet", "pointnet++"):
        assert 0.5 <= counts[backbone] / counts["transformer"] <= 2.0, (backbone, counts)


def test_squared_distances_equal_the_summed_squared_differences():
    rng = np.random.default_rng(11)
    a, b = (tf.constant(rng.normal(size=shape).astype("float32")) for shape in
            ((2, 5, 3), (2, 7, 3)))
    expected = tf.reduce_sum(tf.square(a[:, :, None, :] - b[:, None, :, :]), -1)
    np.testing.assert_array_equal(point_ops.squared_distances(a, b), expected)
