"""The HUM3DIL layers on tiny inputs: behaviour, and (tests/layer_testing.run_layer_test) shapes,
weight counts, config and .keras round trips."""

import numpy as np
import pytest
import tensorflow as tf

from layer_testing import run_layer_test

from hum3dil_tf.layers import (DepthMap, JointHead, PixelSampling, PointTokens,
                               RandomFourierFeatures, TransformerEncoder,
                               TransformerEncoderLayer, UNet)
from hum3dil_tf.layers.point_tokens import CAMERA_DIM
from hum3dil_tf.layers.transformer_encoder_layer import key_padding_bias

RNG = np.random.default_rng(0)


def _floats(*shape):
    return tf.constant(RNG.normal(size=shape), tf.float32)


def test_depth_map_keeps_the_nearest_point_and_ignores_the_rest():
    uv_px = tf.constant([[[1.5, 0.2], [1.9, 0.9], [3.0, 2.5], [-0.1, 1.0], [4.0, 1.0],
                          [0.5, 0.5], [0.5, 2.5]]], tf.float32)
    depth_m = tf.constant([[12.0, 11.0, 9.0, 5.0, 5.0, 7.0, -3.0]])
    mask = tf.constant([[1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0]])
    image = DepthMap(height_px=3, width_px=4)(uv_px, depth_m, mask).numpy()
    expected = np.zeros([1, 3, 4, 1], np.float32)
    expected[0, 0, 1, 0] = 11.0  # two points in pixel (0, 1): the nearer one wins
    expected[0, 2, 3, 0] = 9.0
    # Outside the crop (u < 0, u >= W), masked out and negative depth: not drawn.
    np.testing.assert_array_equal(image, expected)


def test_depth_map_keeps_examples_apart():
    uv_px = tf.constant([[[0.5, 0.5]], [[1.5, 1.5]]], tf.float32)
    image = DepthMap(2, 2)(uv_px, tf.constant([[3.0], [4.0]]), tf.ones([2, 1])).numpy()
    assert image[0, 0, 0, 0] == 3.0 and image[1, 1, 1, 0] == 4.0
    assert np.count_nonzero(image) == 2


def test_pixel_sampling_is_bilinear_between_pixel_centres():
    features = _floats(2, 4, 5, 3)
    uv_px = tf.constant([[[0.5, 0.5], [2.5, 1.5], [3.0, 1.5]],
                         [[4.5, 3.5], [1.0, 1.0], [0.1, 0.1]]], tf.float32)
    sampled = PixelSampling()(features, uv_px, tf.ones([2, 3])).numpy()
    f = features.numpy()
    np.testing.assert_allclose(sampled[0, 0], f[0, 0, 0], atol=1e-6)  # a pixel centre
    np.testing.assert_allclose(sampled[0, 1], f[0, 1, 2], atol=1e-6)
    np.testing.assert_allclose(sampled[0, 2], (f[0, 1, 2] + f[0, 1, 3]) / 2, atol=1e-6)
    np.testing.assert_allclose(sampled[1, 0], f[1, 3, 4], atol=1e-6)
    np.testing.assert_allclose(sampled[1, 1], f[1, :2, :2].mean(axis=(0, 1)), atol=1e-6)
    np.testing.assert_allclose(sampled[1, 2], f[1, 0, 0], atol=1e-6)  # border extended


def test_pixel_sampling_gives_zeros_outside_or_masked_and_has_gradients():
    features = _floats(1, 4, 4, 2)
    uv_px = tf.Variable([[[-0.5, 1.0], [1.0, 4.5], [1.2, 1.7], [1.2, 2.9]]])
    mask = tf.constant([[1.0, 1.0, 0.0, 1.0]])
    with tf.GradientTape() as tape:
        sampled = PixelSampling()(features, uv_px, mask)
        total = tf.reduce_sum(sampled)
    np.testing.assert_array_equal(sampled.numpy()[0, :3], 0.0)
    assert np.all(sampled.numpy()[0, 3] != 0)
    gradient = tape.gradient(total, uv_px).numpy()
    assert np.all(gradient[0, :3] == 0) and np.all(gradient[0, 3] != 0)


def test_random_fourier_features_are_fixed_seeded_and_on_the_unit_circle():
    points = _floats(2, 5, 3)
    layer = RandomFourierFeatures(output_dim=8, sigma=10.0, seed=3)
    features = layer(points).numpy()
    assert features.shape == (2, 5, 8)
    np.testing.assert_allclose(features[..., :4] ** 2 + features[..., 4:] ** 2, 1.0, atol=1e-5)
    assert not layer.trainable_weights and layer.non_trainable_weights[0].shape == (3, 4)
    same = RandomFourierFeatures(8, 10.0, seed=3)(points).numpy()
    other = RandomFourierFeatures(8, 10.0, seed=4)(points).numpy()
    np.testing.assert_array_equal(features, same)
    assert not np.allclose(features, other)
    phase = 2 * np.pi * points.numpy() @ layer.frequencies.numpy()
    np.testing.assert_allclose(features[..., :4], np.cos(phase), atol=1e-4)
    with pytest.raises(ValueError, match="output_dim"):
        RandomFourierFeatures(7)


def _unet_params(filters, input_channels, output_dim):
    """Parameters of UNet's topology, layer by layer (BatchNorm: 4 per channel)."""
    def conv(c_in, c_out, k):
        return k * k * c_in * c_out + c_out

    def separable(c_in, c_out):  # 3x3 depthwise (no bias) + 1x1 pointwise with bias
        return 9 * c_in + c_in * c_out + c_out

    count = conv(input_channels, filters[0], 3) + 4 * filters[0]
    width = filters[0]
    for w in filters[1:]:
        count += separable(width, w) + separable(w, w) + 2 * 4 * w + conv(width, w, 1)
        width = w
    for w in reversed(filters):
        count += conv(width, w, 3) + conv(w, w, 3) + 2 * 4 * w + conv(width, w, 1)
        width = w
    return count + conv(width, output_dim, 3)


def test_unet_output_shape_and_paper_parameter_count():
    unet = UNet(filters=(4, 8, 16), output_dim=5)
    assert unet.size_multiple_px == 8
    assert unet(_floats(2, 16, 8, 4)).shape == (2, 16, 8, 5)
    assert unet.count_params() == _unet_params((4, 8, 16), 4, 5)
    # The paper's figure: Keras' image-segmentation U-Net with RGB + D in, 128 features out.
    assert _unet_params((32, 64, 128, 256), 3, 3) == 2_058_979  # that example, as published
    paper = UNet(filters=(32, 64, 128, 256), output_dim=128)
    paper.build((1, 128, 64, 4))
    assert paper.count_params() == 2_095_392
    # The ablations drop input channels: only the stem's kernel shrinks (9 x 32 per channel).
    for channels in (3, 1):
        ablation = UNet(filters=(32, 64, 128, 256), output_dim=128)
        ablation.build((1, 128, 64, channels))
        assert paper.count_params() - ablation.count_params() == 9 * 32 * (4 - channels)
    with pytest.raises(ValueError, match="divisible by 8"):
        UNet(filters=(4, 8, 16)).build((1, 20, 8, 4))


def test_unet_graph_is_remapped_without_a_grappler_error(capfd):
    """TensorFlow's Grappler remapper optimizes the U-Net's graph, forward and backward,
    without "remapper failed" (it logs that on stderr and then skips every fusion)."""
    unet = UNet(filters=(4, 8, 16), output_dim=5)
    images = _floats(2, 16, 8, 4)
    unet(images)

    @tf.function
    def step(x):
        with tf.GradientTape() as tape:
            loss = tf.reduce_sum(unet(x, training=True) ** 2)
        return unet(x, training=False), tape.gradient(loss, unet.trainable_variables)

    outputs, gradients = step(images)
    assert outputs.shape == (2, 16, 8, 5) and all(g is not None for g in gradients)
    assert "remapper failed" not in capfd.readouterr().err


def test_unet_features_see_the_whole_crop():
    """The bottleneck is 4 x 2 cells for a 32 x 16 input: a change in the top-left pixel
    reaches the bottom-right output, through the residual blocks alone."""
    unet = UNet(filters=(4, 8, 16), output_dim=3)
    images = _floats(1, 32, 16, 2)
    corner = np.zeros((1, 32, 16, 2), "float32")
    corner[0, 0, 0] = 10.0
    before, changed = unet(images).numpy(), unet(images + corner).numpy()
    assert changed.shape == (1, 32, 16, 3)
    assert not np.allclose(before[0, -1, -1], changed[0, -1, -1], atol=1e-6)


def test_point_tokens_hold_camera_features_and_position():
    intrinsic = tf.constant([[2000.0, 2000.0, 960.0, 640.0, 0.1, 0.2, 0.3, 0.4, 0.5]])
    image_size_px = tf.constant([[1920.0, 1280.0]])
    pixel_features, points = _floats(1, 3, 4), _floats(1, 3, 3)
    mask = tf.constant([[1.0, 1.0, 0.0]])
    raw = PointTokens(use_rff=False)(intrinsic, image_size_px, pixel_features, points, mask)
    raw = raw.numpy()
    assert CAMERA_DIM == 9 and raw.shape == (1, 3, 9 + 4 + 3)
    np.testing.assert_allclose(raw[0, 0, :9], [2.0, 2.0, 0.5, 0.5, 0.1, 0.2, 0.3, 0.4, 0.5],
                               rtol=1e-6)
    np.testing.assert_allclose(raw[0, :2, 9:13], pixel_features.numpy()[0, :2])
    np.testing.assert_allclose(raw[0, :2, 13:], points.numpy()[0, :2])
    np.testing.assert_array_equal(raw[0, 2], 0.0)  # padding
    rff = PointTokens(fourier_dim=6)(intrinsic, image_size_px, pixel_features, points, mask)
    assert rff.shape == (1, 3, 9 + 4 + 6)


def _encoder(**kwargs):
    return TransformerEncoder(**{**dict(embed_dim=8, num_joints=14, num_layers=2, num_heads=2,
                                        mlp_dim=16), **kwargs})


def test_transformer_encoder_ignores_padding_tokens():
    encoder = _encoder()
    tokens, points = _floats(2, 6, 5), _floats(2, 6, 3)
    mask = tf.constant([[1.0] * 4 + [0.0] * 2, [1.0] * 6])
    joints = encoder(tokens, points, mask).numpy()
    assert joints.shape == (2, 14, 8)
    changed = tf.concat([tokens[:, :4], 100 * _floats(2, 2, 5)], axis=1)
    joints_changed = encoder(changed, points, mask).numpy()
    np.testing.assert_allclose(joints_changed[0], joints[0], atol=1e-5)
    assert not np.allclose(joints_changed[1], joints[1])
    # With no real point the joint tokens attend to themselves only: finite outputs.
    assert np.all(np.isfinite(encoder(tokens, points, tf.zeros([2, 6])).numpy()))


def test_encoder_layer_attention_equals_keras_multi_head_attention_with_a_boolean_mask():
    layer = TransformerEncoderLayer(embed_dim=8, num_heads=2, mlp_dim=16)
    x = _floats(2, 5, 8)
    key_valid = tf.constant([[True] * 3 + [False] * 2, [True] * 5])
    y = layer(x, key_padding_bias(key_valid))
    # The same sub-blocks with Keras' own attention call and its boolean [B, T, S] mask.
    normed = layer.attention_norm(x)
    mask = tf.broadcast_to(key_valid[:, None, :], [2, 5, 5])
    x_keras = x + layer.attention(normed, normed, attention_mask=mask)
    y_keras = x_keras + layer.mlp_output(layer.mlp_hidden(layer.mlp_norm(x_keras)))
    np.testing.assert_allclose(y.numpy(), y_keras.numpy(), atol=1e-5)
    assert not np.allclose(y.numpy(), layer(x).numpy(), atol=1e-3)  # the bias matters
    # With query_length only the first tokens are updated, to the same values.
    first = layer(x, key_padding_bias(key_valid), query_length=2)
    assert first.shape == (2, 2, 8)
    np.testing.assert_allclose(first.numpy(), y.numpy()[:, :2], atol=1e-6)


def test_transformer_and_head_parameter_counts_match_the_paper():
    # The paper's token: camera vector, D_f = 128 pixel features, D_p = 128 Fourier features.
    token_dim = CAMERA_DIM + 128 + 128
    encoder = _encoder(embed_dim=256, num_layers=4, num_heads=8, mlp_dim=1024)
    encoder.build((1, 1024, token_dim))
    layer = 4 * (256 * 256 + 256) + 2 * 2 * 256 + (256 * 1024 + 1024) + (1024 * 256 + 256)
    assert layer == 789_760
    expected = 4 * layer + (token_dim * 256 + 256) + 14 * 256 + 2 * 256
    assert encoder.count_params() == expected == 3_231_232
    assert abs(encoder.count_params() / 3_229_696 - 1) < 0.005
    head = JointHead()
    assert head(_floats(1, 14, 256)).shape == (1, 14, 3)
    trainable = sum(int(np.prod(w.shape)) for w in head.trainable_weights)
    assert trainable == 256 * 3 + 3  # the paper's 771; the pose prior [14, 3] is not trained


def test_an_untrained_head_predicts_its_pose_prior():
    head = JointHead()
    head.build((None, 14, 8))
    prior = np.random.default_rng(0).normal(size=(14, 3)).astype(np.float32)
    head.set_pose_prior(prior)
    # Within 2 cm: the kernel starts small, not zero (every upstream weight gets a gradient).
    np.testing.assert_allclose(head(_floats(2, 14, 8)).numpy(),
                               np.broadcast_to(prior, (2, 14, 3)), atol=0.02)


_MASK = np.array([[1, 1, 0, 1, 1, 1], [1, 0, 1, 1, 1, 1]], "float32")  # [2, 6] points


def _positive(*shape, scale=1.0):
    return np.abs(RNG.normal(size=shape)).astype("float32") * scale


def _camera_inputs():
    """intrinsic [2, 9], image size [2, 2] (px), pixel features [2, 6, 4], points [2, 6, 3]."""
    return (_positive(2, 9), _positive(2, 2, scale=1000.0), _floats(2, 6, 4).numpy(),
            _floats(2, 6, 3).numpy(), _MASK)


# (layer, init kwargs, inputs, output shape, trainable weights, non-trainable weights, params,
# further run_layer_test arguments)
LAYER_CASES = [
    (DepthMap, dict(height_px=8, width_px=4),
     lambda: (_positive(2, 6, 2, scale=3.0), _positive(2, 6) + 1, _MASK), (2, 8, 4, 1), 0, 0, 0,
     {}),
    (PixelSampling, {}, lambda: (_floats(2, 8, 4, 3).numpy(), _positive(2, 6, 2, scale=3.0),
                                 _MASK), (2, 6, 3), 0, 0, 0, {}),
    (JointHead, {}, lambda: _floats(2, 14, 8).numpy(), (2, 14, 3), 2, 1, 8 * 3 + 3 + 14 * 3, {}),
    (RandomFourierFeatures, dict(output_dim=6, sigma=2.0, seed=1),
     lambda: _floats(2, 6, 3).numpy(), (2, 6, 6), 0, 1, 3 * 3, {}),
    (PointTokens, dict(fourier_dim=6, fourier_sigma=2.0, use_rff=False, seed=1), _camera_inputs,
     (2, 6, CAMERA_DIM + 4 + 3), 0, 0, 0, {}),
    (PointTokens, dict(fourier_dim=6, fourier_sigma=2.0, seed=1), _camera_inputs,
     (2, 6, CAMERA_DIM + 4 + 6), 0, 1, 3 * 3, {}),
    # 4 attention projections, 2 layer norms, the 2 MLP layers. Not in a functional model:
    # Keras refuses compute_output_shape's query_length (no _shape suffix); TransformerEncoder
    # calls it eagerly in its own call, and is saved below.
    (TransformerEncoderLayer, dict(embed_dim=8, num_heads=2, mlp_dim=16, dropout=0.1),
     lambda: (_floats(2, 6, 8).numpy(), key_padding_bias(tf.constant(_MASK > 0)).numpy()),
     (2, 6, 8), 16, 0, 4 * (8 * 8 + 8) + 2 * 2 * 8 + (8 * 16 + 16) + (16 * 8 + 8),
     dict(run_saving_test=False)),
    # One encoder layer (600), the token projection, the joint tokens, the final norm.
    (TransformerEncoder, dict(embed_dim=8, num_joints=14, num_layers=1, num_heads=2, mlp_dim=16),
     lambda: (_floats(2, 6, 5).numpy(), _floats(2, 6, 3).numpy(), _MASK), (2, 14, 8), 21, 0,
     600 + (5 * 8 + 8) + 14 * 8 + 2 * 8, {}),
    (UNet, dict(filters=(4, 8), output_dim=3), lambda: _floats(2, 16, 8, 4).numpy(),
     (2, 16, 8, 3), 38, 14, _unet_params((4, 8), 4, 3), {}),
]


@pytest.mark.parametrize("case", LAYER_CASES,
                         ids=[f"{case[0].__name__}-{i}" for i, case in enumerate(LAYER_CASES)])
def test_layer_shapes_weights_config_and_keras_round_trip(case):
    layer_cls, kwargs, inputs, output_shape, trainable, non_trainable, params, extra = case
    run_layer_test(layer_cls, kwargs, output_shape, input_data=inputs(),
                   expected_num_trainable_weights=trainable,
                   expected_num_non_trainable_weights=non_trainable, expected_num_params=params,
                   atol=1e-5, **extra)
