"""The benchmarks' own arithmetic: the FLOP count of the traced graph, against the layer sizes."""

import pytest
from conftest import tiny_model_config

from benchmarks.inference import count_flops
from hum3dil_tf.model import build_model, dummy_inputs


@pytest.mark.parametrize("num_layers", [1, 2])
def test_backbone_flops_match_the_layer_sizes(num_layers):
    config = tiny_model_config(num_layers=num_layers)
    batch, points, joints = 2, config.max_points, 14
    flops = count_flops(build_model(config), dummy_inputs(config, batch))
    d, m, t = config.embed_dim, config.mlp_dim, joints + points
    token_dim = 9 + config.feature_dim + config.fourier_dim
    # 2 FLOPs per multiply-add. Every layer but the last updates all t tokens; the last one
    # only the joint tokens (its keys and values still come from all t).
    dense = 2 * batch * points * token_dim * d  # the token embedding
    attention = 0
    for queries in [t] * (num_layers - 1) + [joints]:
        dense += 2 * batch * (2 * queries * d * d + 2 * t * d * d + 2 * queries * d * m)
        attention += 2 * batch * 2 * queries * t * d  # QK^T and weights x V
    assert flops["backbone_dense"] == dense
    assert flops["backbone_attention"] == attention
    assert flops["unet"] > 0
    assert flops["total"] == sum(v for k, v in flops.items() if k != "total")
