"""Reduced precision: TrainConfig.precision "mixed_bfloat16" (the flag, which
layers compute in which dtype, a mixed-precision run's checkpoint) and the exports' bfloat16
SavedModel and int8 ONNX variants, each against float32 on the same weights."""

import importlib.util
import os
import pathlib

import keras
import numpy as np
import pytest
import tensorflow as tf
from conftest import smallest_model_config, steps_run_eagerly, tiny_model_config

import train as train_cli
from benchmarks import common
from hum3dil_tf import evaluation, export, training
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.model import build_model, dummy_inputs, with_precision
from hum3dil_tf.run import Run, load_model
from hum3dil_tf.serve import signature

BF16 = "mixed_bfloat16"
EXPORT_CLI = pathlib.Path(__file__).resolve().parents[1] / "export.py"
# The joint head's kernel for the comparisons: a trained head's spread (joints some 20 cm
# apart across inputs) rather than the near-zero initial one, under which every precision
# predicts the pose prior.
HEAD_STDDEV = 0.05


def test_precision_is_validated_naming_the_field():
    assert TrainConfig().precision == "float32"
    assert TrainConfig(precision=BF16).precision == BF16
    with pytest.raises(ValueError, match="^precision: expected one of"):
        TrainConfig(precision="float16")


def test_train_cli_precision_flag(capsys):
    parser = train_cli.make_parser()
    _, _, train_config, _ = train_cli.parse_args(parser, ["--precision", BF16])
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


def test_a_bf16_run_saves_its_policy_and_evaluates_in_bf16(synthetic_data, tmp_path):
    run = Run(str(tmp_path / "run"))
    with steps_run_eagerly():
        training.train(tiny_model_config(), TrainConfig(batch_size=4, epochs=1,
                                                        steps_per_epoch=2, precision=BF16),
                       synthetic_data, run.path, verbose=0)
    assert run.read_config()["train"]["precision"] == BF16
    assert np.isfinite(run.read_history()[0]["loss"])
    model = load_model(run.best_path)
    assert model.dtype_policy.name == BF16 and model.backbone.compute_dtype == "bfloat16"
    assert model.joint_head.compute_dtype == "float32"
    predictions = evaluation.predict_split(model, synthetic_data, "test")
    assert predictions["keypoints_3d_pred"].dtype == np.float32
    assert np.isfinite(predictions["keypoints_3d_pred"]).all()


@pytest.fixture(scope="module")
def spread_checkpoint(tmp_path_factory):
    """A .keras file of the smallest config whose joint head has HEAD_STDDEV weights."""
    keras.utils.set_random_seed(0)
    model = build_model(smallest_model_config())
    kernel = model.joint_head.dense.kernel
    kernel.assign(np.random.default_rng(0).normal(0, HEAD_STDDEV, kernel.shape))
    path = str(tmp_path_factory.mktemp("spread") / "model.keras")
    model.save(path)
    return path


def test_bf16_predictions_follow_float32_on_the_same_weights(spread_checkpoint, synthetic_data):
    """Joints 0.5 cm and 1 px from float32's on average (bfloat16's 8 significant bits on
    features of a ~20 cm spread); the test MPJPE within export's
    PRECISION_TOLERANCE of 0.1 cm and 0.5 px."""
    model = load_model(spread_checkpoint)
    float32, bf16 = (evaluation.predict_split(with_precision(model, precision), synthetic_data,
                                              "test") for precision in ("float32", BF16))
    shift_cm = 100 * np.linalg.norm(bf16["keypoints_3d_pred"] - float32["keypoints_3d_pred"],
                                    axis=-1)
    shift_px = np.linalg.norm(bf16["keypoints_2d_pred"] - float32["keypoints_2d_pred"], axis=-1)
    spread_cm = 100 * np.std(float32["keypoints_3d_pred"] - float32["box_3d"][:, None, :3],
                             axis=0).mean()
    assert spread_cm > 5  # the head's weights matter
    assert 0 < shift_cm.mean() <= 0.5 and np.nanmean(shift_px) <= 1
    before, after = evaluation.summarize(float32), evaluation.summarize(bf16)
    assert abs(after["mpjpe_3d_cm"] - before["mpjpe_3d_cm"]) <= 0.1
    assert abs(after["mpjpe_2d_px"] - before["mpjpe_2d_px"]) <= 0.5


@pytest.fixture(scope="module")
def bf16_export(spread_checkpoint, synthetic_data, tmp_path_factory):
    """export.export's report of the bfloat16 SavedModel of spread_checkpoint, checked
    against float32 on 6 labelled test examples."""
    return export.export(checkpoint=spread_checkpoint, data=synthetic_data, num_examples=6,
                         export_root=str(tmp_path_factory.mktemp("bf16")), precision=BF16)


@pytest.fixture(scope="module")
def int8_export(spread_checkpoint, tmp_path_factory):
    """export.export's report of the ONNX export of spread_checkpoint and its int8 variant.
    int8 in a network of 4 to 16 channels moves the MPJPE of 6 examples by more than a trained
    network's (0.3 cm against +0.02 cm on 200: docs/benchmarks.md), so it is checked on the
    unlabelled rig: the mean joint shift (export.SHIFT_TOLERANCE)."""
    return export.export(checkpoint=spread_checkpoint, data=None, num_examples=6,
                         export_root=str(tmp_path_factory.mktemp("int8")), onnx=True,
                         quantize="int8")


@pytest.mark.parametrize("variant", ["bf16_export", "int8_export"])
def test_export_variant_is_checked_against_float32(variant, synthetic_data, request):
    report = request.getfixturevalue(variant)
    labelled = variant == "bf16_export"
    key = "precision_vs_float32" if labelled else "onnx_quantized_vs_float32"
    change = report[key]
    assert report["precision_tolerance"] == {**export.PRECISION_TOLERANCE,
                                             **export.SHIFT_TOLERANCE}
    assert 0 < change["mean_shift_3d_cm"] and not export.precision_failures(change)
    if labelled:
        for figure, bound in export.PRECISION_TOLERANCE.items():
            assert abs(change[figure]["change"]) <= bound
    batch = export.check_batches(smallest_model_config(), synthetic_data, 1)[0]
    if labelled:
        outputs = export.saved_model_function(report["saved_model"])(batch)
    else:
        assert os.path.isfile(report["onnx_quantized"])
        outputs = export.onnx_function(report["onnx_quantized"])(batch)
    assert outputs["keypoints_3d"].dtype == outputs["keypoints_2d"].dtype == np.float32


def test_quantize_onnx_quantizes_only_the_backbone(int8_export):
    import onnx

    graph = onnx.load(int8_export["onnx_quantized"]).graph
    quantized = [node.name for node in graph.node if node.op_type == "MatMulInteger"]
    assert quantized and all("/backbone/" in name for name in quantized)
    assert not [node.name for node in graph.node if "Integer" in node.op_type
                and any(scope in node.name for scope in ("camera_projection", "joint_head",
                                                         "point_tokens"))]


def test_precision_failures_bound_the_shift_and_where_labelled_the_mpjpe_change():
    shifts = {"mean_shift_3d_cm": 0.3, "max_shift_3d_cm": 3.0, "mean_shift_2d_px": 4.5,
              "max_shift_2d_px": 9.0}
    assert export.precision_failures(shifts) == {"mean_shift_2d_px": 4.5}
    labelled = dict(shifts, mean_shift_2d_px=0.4,
                    mpjpe_3d_cm={"float32": 10.0, "variant": 10.05, "change": 0.05},
                    mpjpe_2d_px={"float32": 9.0, "variant": 8.0, "change": -1.0})
    assert export.precision_failures(labelled) == {"mpjpe_2d_px": 1.0}
    assert "mean_shift_3d_cm" in export.precision_failures(dict(shifts,
                                                                mean_shift_3d_cm=float("nan")))


@pytest.mark.parametrize("args, message", [
    (["--quantize", "int8"], "quantize: int8 applies to the ONNX export"),
    (["--onnx", "--precision", BF16], "precision: ONNX is exported from float32"),
])
def test_export_cli_refuses_impossible_precision_options(spread_checkpoint, tmp_path, capsys,
                                                         args, message):
    spec = importlib.util.spec_from_file_location("export_cli", EXPORT_CLI)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    with pytest.raises(SystemExit) as done:
        cli.main(["--checkpoint", spread_checkpoint, "--export-root", str(tmp_path), *args])
    assert done.value.code == 2
    assert message in capsys.readouterr().err
    assert not os.listdir(tmp_path)  # refused before writing


def test_bf16_saved_model_signature_is_the_float32_one(bf16_export):
    served = tf.saved_model.load(bf16_export["saved_model"]).signatures[signature.SIGNATURE_NAME]
    assert {name: spec.dtype for name, spec in served.structured_outputs.items()} == {
        name: spec.dtype for name, spec in signature.OUTPUT_SPECS.items()}
