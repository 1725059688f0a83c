"""The benchmarks' own arithmetic: the FLOP count of the traced graph, against the layer sizes."""

import pytest
from conftest import tiny_model_config

from benchmarks.inference import count_flops
from hum3dil_tf.layers.point_tokens import CAMERA_DIM
from hum3dil_tf.model import build_model, dummy_inputs


def unet_flops(config, batch):
    """2 per multiply-add of the U-Net's convolutions (hum3dil_tf.layers.UNet's topology):
    SeparableConv2D = 3x3 depthwise + 1x1 pointwise; Conv2DTranspose at stride 1."""
    height, width, channels = config.crop_height_px // 2, config.crop_width_px // 2, 4
    first = config.unet_filters[0]
    flops = 2 * height * width * 9 * channels * first  # the stride-2 stem
    channels = first
    for w in config.unet_filters[1:]:  # at the block's input resolution, then halved
        pixels = height * width
        flops += 2 * pixels * (9 * channels + channels * w + 9 * w + w * w)
        height, width = height // 2, width // 2
        flops += 2 * height * width * channels * w  # the 1x1 stride-2 residual
        channels = w
    for w in reversed(config.unet_filters):  # at the block's input resolution, then doubled
        flops += 2 * height * width * 9 * (channels * w + w * w)
        height, width = height * 2, width * 2
        flops += 2 * height * width * channels * w  # the 1x1 residual after upsampling
        channels = w
    flops += 2 * height * width * 9 * channels * config.feature_dim  # the output conv
    return batch * flops


@pytest.mark.parametrize("num_layers", [1, 2])
def test_backbone_flops_match_the_layer_sizes(num_layers):
    config = tiny_model_config(num_layers=num_layers)
    batch, points, joints = 2, config.max_points, 14
    flops = count_flops(build_model(config), dummy_inputs(config, batch))
    d, m, t = config.embed_dim, config.mlp_dim, joints + points
    token_dim = CAMERA_DIM + config.feature_dim + config.fourier_dim
    # 2 FLOPs per multiply-add. Every layer but the last updates all t tokens; the last one
    # only the joint tokens (its keys and values still come from all t).
    dense = 2 * batch * points * token_dim * d  # the token embedding
    attention = 0
    for queries in [t] * (num_layers - 1) + [joints]:
        dense += 2 * batch * (2 * queries * d * d + 2 * t * d * d + 2 * queries * d * m)
        attention += 2 * batch * 2 * queries * t * d  # QK^T and weights x V
    assert flops["backbone_dense"] == dense
    assert flops["backbone_attention"] == attention
    assert flops["unet"] == unet_flops(config, batch)
    assert flops["total"] == sum(v for k, v in flops.items() if k != "total")
