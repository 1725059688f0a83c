"""bfloat16 (TrainConfig.precision "mixed_bfloat16"): the flag, which layers compute in which
dtype, outputs against float32 on the same weights, a mixed-precision run's checkpoint."""

import numpy as np
import pytest
from conftest import tiny_model_config

import train as train_cli
from benchmarks import common
from hum3dil_tf import training
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.model import build_model, dummy_inputs
from hum3dil_tf.run import Run, load_model

BF16 = "mixed_bfloat16"


def test_precision_is_validated_naming_the_field():
    assert TrainConfig().precision == "float32"
    assert TrainConfig(precision=BF16).precision == BF16
    with pytest.raises(ValueError, match="^precision: expected one of"):
        TrainConfig(precision="float16")


def test_train_cli_precision_flag(capsys):
    parser = train_cli.make_parser()
    _, _, train_config = train_cli.parse_args(parser, ["--precision", BF16])
    assert train_config.precision == BF16
    with pytest.raises(SystemExit) as done:
        train_cli.parse_args(parser, ["--precision", "bfloat16"])
    assert done.value.code == 2
    assert "argument --precision: precision: expected one of" in capsys.readouterr().err


def test_cpu_bf16_support_reads_the_flags():
    assert common.cpu_bf16_support({"avx2", "fma"}) == []
    assert common.cpu_bf16_support({"avx512_bf16", "amx_bf16"}) == ["amx_bf16", "avx512_bf16"]


@pytest.mark.parametrize("backbone", ["transformer", "pointnet", "pointnet++"])
def test_bf16_computes_the_network_and_keeps_geometry_and_outputs_float32(backbone):
    config = tiny_model_config(backbone=backbone, pointnet_mlp_widths=(16, 16),
                               pointnet2_num_centroids=(16, 4),
                               pointnet2_mlp_widths=((16,), (16,)),
                               pointnet2_global_mlp_widths=(16,))
    model = build_model(config, dtype=BF16)
    assert model.unet.compute_dtype == model.backbone.compute_dtype == "bfloat16"
    for layer in (model.camera_projection, model.depth_map, model.pixel_sampling,
                  model.point_tokens, model.joint_head):
        assert layer.compute_dtype == "float32", layer.name
    assert all(weight.dtype == "float32" for weight in model.weights)
    outputs = model(dummy_inputs(config, 2))
    assert {name: value.dtype.name for name, value in outputs.items()} == {
        "keypoints_3d_box": "float32", "keypoints_3d": "float32", "keypoints_2d": "float32",
        "keypoints_2d_valid": "bool"}


def test_a_bf16_run_saves_and_loads_its_policy(synthetic_data, tmp_path):
    run = Run(str(tmp_path / "run"))
    training.train(tiny_model_config(), TrainConfig(batch_size=4, epochs=1, steps_per_epoch=2,
                                                    precision=BF16),
                   synthetic_data, run.path, verbose=0)
    assert run.read_config()["train"]["precision"] == BF16
    model = load_model(run.best_path)
    assert model.dtype_policy.name == BF16 and model.backbone.compute_dtype == "bfloat16"
    assert model.joint_head.compute_dtype == "float32"
    assert np.isfinite(run.read_history()[0]["loss"])
