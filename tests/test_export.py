"""The exported SavedModel and ONNX model on a tiny config: signature, parity with the Keras
model, preprocessing, bad requests, atomic versions, ONNX Runtime against TensorFlow."""

import dataclasses
import importlib.util
import json
import os
import pathlib

import keras
import numpy as np
import onnxruntime
import pytest
import tensorflow as tf

from hum3dil_tf import export, geometry, serve
from hum3dil_tf.config import get_preset
from hum3dil_tf.data.pipeline import resize_crop
from hum3dil_tf.model import build_model

TINY = dataclasses.replace(
    get_preset("small"), crop_height_px=16, crop_width_px=8, max_points=32,
    unet_filters=(4, 8), feature_dim=4, fourier_dim=8, embed_dim=16, num_layers=1,
    num_heads=2, mlp_dim=16)
FEW, MANY = 7, TINY.max_points + 9  # point counts below and above max_points
CROP_PX = (40, 20)  # crops larger than the model's, so resizing is exercised
# keypoints_2d in pixels: near 1000 px one float32 step is 6e-5 to 1.2e-4 px, so pixels are
# compared relatively (1e-6 is about 10 steps).
TOLERANCE = {"keypoints_3d": dict(rtol=0, atol=1e-5), "keypoints_2d": dict(rtol=1e-6, atol=1e-5)}
CLI = pathlib.Path(__file__).resolve().parents[1] / "export.py"


def _cli():
    spec = importlib.util.spec_from_file_location("export_cli", CLI)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def model():
    keras.utils.set_random_seed(0)
    return build_model(TINY)


@pytest.fixture(scope="module")
def saved_model_dir(model, tmp_path_factory):
    """Exported through the CLI from a .keras checkpoint, as a user would."""
    root = tmp_path_factory.mktemp("export")
    checkpoint = str(root / "model.keras")
    model.save(checkpoint)
    _cli().main(["--checkpoint", checkpoint, "--export-root", str(root / "saved_models")])
    return str(root / "saved_models" / "hum3dil" / "1")


@pytest.fixture(scope="module")
def signature(saved_model_dir):
    return tf.saved_model.load(saved_model_dir).signatures[serve.SIGNATURE_NAME]


def _batch(count, num_points, seed=0):
    return serve.stack_rows(serve.rig_rows(count, num_points, CROP_PX, seed=seed))


def _call(signature, batch, **changes):
    inputs = {name: tf.constant(value) for name, value in dict(batch, **changes).items()}
    return {name: value.numpy() for name, value in signature(**inputs).items()}


def test_signature_has_named_inputs_and_outputs(signature):
    inputs = signature.structured_input_signature[1]
    assert {name: (spec.dtype, spec.shape.as_list()) for name, spec in inputs.items()} == {
        name: (spec.dtype, spec.shape.as_list()) for name, spec in serve.INPUT_SPECS.items()}
    outputs = {name: spec.shape.as_list() for name, spec in signature.structured_outputs.items()}
    assert outputs == {"keypoints_3d": [None, 14, 3], "keypoints_2d": [None, 14, 2]}


@pytest.mark.parametrize("batch_size", [1, 5])
@pytest.mark.parametrize("num_points", [FEW, MANY])
def test_saved_model_matches_keras_model(model, signature, batch_size, num_points):
    batch = _batch(batch_size, num_points, seed=batch_size)
    outputs = model(export.preprocess(batch, model.config), training=False)
    served = _call(signature, batch)
    for name in serve.OUTPUT_NAMES:
        assert served[name].shape == (batch_size, *outputs[name].shape[1:])
        np.testing.assert_allclose(served[name], outputs[name], **TOLERANCE[name])


def _recentred(batch):
    """batch with poses and times re-centred in NumPy, as hum3dil_tf.data.schema stores them."""
    out = dict(batch)
    origin = batch["frame_pose"][:, :3, 3]
    for name in ("frame_pose", "pose"):
        out[name] = batch[name].copy()
        out[name][:, :3, 3] -= origin
    for name in ("pose_timestamp", "camera_trigger_time", "camera_readout_done_time"):
        out[name] = batch[name] - batch["pose_timestamp"]
    return out


def test_preprocess_matches_the_input_pipeline():
    batch = _batch(2, MANY)
    inputs = export.preprocess(batch, TINY)
    for i in range(2):
        np.testing.assert_allclose(inputs["image"][i], resize_crop(batch["image"][i], 16, 8),
                                   atol=1e-6)
    rows = np.floor(np.arange(TINY.max_points) * MANY / TINY.max_points).astype(int)
    points_box = geometry.vehicle_to_box(batch["points_vehicle"][:, rows], batch["box_3d"])
    np.testing.assert_allclose(inputs["points_box"], points_box, atol=1e-5)
    np.testing.assert_array_equal(inputs["points_mask"], 1.0)
    for name, value in _recentred(batch).items():
        if name in ("pose", "frame_pose", "pose_timestamp", "shutter", "camera_trigger_time",
                    "camera_readout_done_time"):
            np.testing.assert_allclose(inputs[name], value, atol=1e-6)


def test_raw_and_recentred_poses_give_the_same_answer(signature):
    batch = _batch(2, FEW)
    raw, recentred = _call(signature, batch), _call(signature, _recentred(batch))
    for name in serve.OUTPUT_NAMES:
        np.testing.assert_allclose(raw[name], recentred[name], rtol=1e-6, atol=1e-5)


def test_select_points_keeps_valid_rows_and_pads_to_the_largest_count():
    points = tf.reshape(tf.range(2 * 50 * 3, dtype=tf.float32), [2, 50, 3]) + 1.0
    selected, mask = export.select_points(points, tf.constant([3, 50]), max_points=8)
    np.testing.assert_array_equal(mask[0], [1, 1, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(selected[0, :3], points[0, :3])
    np.testing.assert_array_equal(selected[0, 3:], 0.0)
    np.testing.assert_array_equal(mask[1], 1.0)
    np.testing.assert_array_equal(selected[1], tf.gather(points[1], [0, 6, 12, 18, 25, 31, 37, 43]))
    # Counts below max_points: T = the largest count, however many rows were sent.
    few, few_mask = export.select_points(points, tf.constant([3, 5]), max_points=8)
    np.testing.assert_array_equal(few_mask, [[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]])
    np.testing.assert_array_equal(few[1], points[1, :5])
    # No point at all: one padding row.
    for rows in (50, 0):
        empty, empty_mask = export.select_points(points[:, :rows], tf.constant([0, 0]), 8)
        assert empty.shape == (2, 1, 3)
        np.testing.assert_array_equal(empty, 0.0)
        np.testing.assert_array_equal(empty_mask, 0.0)


@pytest.mark.parametrize("counts", [[FEW, FEW], [FEW, 1], [0, FEW], [MANY, FEW]])
def test_serving_cost_follows_the_points_with_outputs_of_the_padded_computation(model, counts):
    batch = _batch(2, MANY)
    batch["num_points"] = np.array(counts, np.int32)
    inputs = export.preprocess(batch, model.config)
    assert inputs["points_box"].shape[1] == max(1, min(max(counts), TINY.max_points))
    padding = TINY.max_points - inputs["points_box"].shape[1]
    padded = dict(inputs, **{name: tf.pad(inputs[name], [[0, 0], [0, padding]] + extra)
                             for name, extra in (("points_box", [[0, 0]]), ("points_mask", []))})
    assert padded["points_box"].shape[1] == TINY.max_points
    outputs, outputs_padded = (model(x, training=False) for x in (inputs, padded))
    for name in serve.OUTPUT_NAMES:
        np.testing.assert_allclose(outputs[name], outputs_padded[name], **TOLERANCE[name])


def test_zero_points_predict_from_the_image(signature):
    batch = _batch(2, FEW)
    no_points = _call(signature, batch, num_points=np.zeros(2, np.int32))
    other_padding = _call(signature, batch, num_points=np.zeros(2, np.int32),
                          points_vehicle=batch["points_vehicle"] + 5.0)
    no_rows = _call(signature, batch, num_points=np.zeros(2, np.int32),
                    points_vehicle=np.zeros((2, 0, 3), np.float32))
    with_points = _call(signature, batch)
    for name in serve.OUTPUT_NAMES:
        assert np.isfinite(no_points[name]).all()
        np.testing.assert_allclose(no_points[name], other_padding[name], **TOLERANCE[name])
        np.testing.assert_allclose(no_points[name], no_rows[name], **TOLERANCE[name])
    assert not np.allclose(no_points["keypoints_3d"], with_points["keypoints_3d"], atol=1e-4)


def test_crop_box_partly_outside_the_image_is_taken_as_given(signature):
    batch = _batch(1, FEW)
    crop_box = batch["crop_box"].copy()
    crop_box[:, 2] = batch["width"] + 30.0
    outputs = _call(signature, batch, crop_box=crop_box)
    assert all(np.isfinite(value).all() for value in outputs.values())


def _bad_requests(batch):
    nan_points = batch["points_vehicle"].copy()
    nan_points[0, 0, 1] = np.nan
    inf_pose = batch["pose"].copy()
    inf_pose[0, 0, 3] = np.inf
    outside = batch["crop_box"].copy()
    outside[:, [0, 2]] = batch["width"][:, None] + [10.0, 50.0]
    empty = batch["crop_box"].copy()
    empty[:, 2] = empty[:, 0]
    return {
        "points_vehicle [B, N]": ({"points_vehicle": batch["points_vehicle"][..., 0]},
                                  "points_vehicle"),
        "box_3d [B, 6]": ({"box_3d": batch["box_3d"][:, :6]}, "box_3d"),
        "NaN point": ({"points_vehicle": nan_points}, "points_vehicle: expected finite"),
        "infinite pose": ({"pose": inf_pose}, "pose: expected finite"),
        "crop box outside the image": ({"crop_box": outside},
                                       "crop_box: expected a box that overlaps"),
        "empty crop box": ({"crop_box": empty}, "crop_box: expected x_min < x_max"),
        "zero width": ({"width": 0 * batch["width"]}, "width: expected the full image size"),
        "num_points > N": ({"num_points": batch["num_points"] + 1}, "num_points"),
        "negative num_points": ({"num_points": -batch["num_points"]}, "num_points"),
        "batch sizes differ": ({"box_3d": batch["box_3d"][:1]}, "box_3d: batch size"),
    }


@pytest.mark.parametrize("case", list(_bad_requests(_batch(2, FEW))))
def test_bad_request_raises_an_error_naming_the_input(signature, case):
    batch = _batch(2, FEW)
    changes, message = _bad_requests(batch)[case]
    with pytest.raises(tf.errors.InvalidArgumentError, match=message):
        _call(signature, batch, **changes)


def test_wrong_dtype_is_refused(signature):
    batch = _batch(1, FEW)
    with pytest.raises(tf.errors.InvalidArgumentError, match="expected to be a uint8 tensor"):
        _call(signature, batch, image=batch["image"].astype(np.float32))


def test_next_version_and_no_overwrite_without_force(tmp_path, model):
    model_dir = tmp_path / "hum3dil"
    assert export.next_version(str(model_dir)) == 1
    for entry in ("1", "3", "7.onnx", ".tmp-9-x", "notes"):
        (model_dir / entry).mkdir(parents=True)
    assert export.next_version(str(model_dir)) == 4
    (model_dir / "3" / "saved_model.pb").write_text("old")
    with pytest.raises(FileExistsError, match="--force"):
        export.save_serving_model(model, str(model_dir), version=3)
    assert (model_dir / "3" / "saved_model.pb").read_text() == "old"


def test_move_into_place_replaces_only_with_force(tmp_path):
    target, new = tmp_path / "2", tmp_path / ".tmp-2-x"
    target.mkdir()
    (target / "old").write_text("old")
    new.mkdir()
    (new / "new").write_text("new")
    with pytest.raises(FileExistsError):
        export._move_into_place(str(new), str(target), force=False)
    export._move_into_place(str(new), str(target), force=True)
    assert sorted(os.listdir(tmp_path)) == ["2"]
    assert os.listdir(target) == ["new"]


def test_failed_export_leaves_no_version(tmp_path, model, monkeypatch):
    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(keras.export, "ExportArchive", fail)
    with pytest.raises(OSError, match="disk full"):
        export.save_serving_model(model, str(tmp_path / "hum3dil"))
    assert os.listdir(tmp_path / "hum3dil") == []


def test_cli_wrote_one_readable_version(saved_model_dir):
    model_dir = os.path.dirname(saved_model_dir)
    assert os.listdir(model_dir) == ["1"]
    assert os.path.isfile(os.path.join(saved_model_dir, "saved_model.pb"))
    assert os.stat(saved_model_dir).st_mode & 0o055 == 0o055  # readable by a server's user


@pytest.fixture(scope="module")
def onnx_path(saved_model_dir):
    return export.save_onnx(saved_model_dir, f"{saved_model_dir}.onnx")


def test_onnx_matches_tensorflow(saved_model_dir, onnx_path):
    session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    assert sorted(i.name for i in session.get_inputs()) == sorted(serve.INPUT_SPECS)
    assert sorted(o.name for o in session.get_outputs()) == sorted(serve.OUTPUT_NAMES)
    batches = export.check_batches(TINY) + [_batch(2, 0)]
    differences = export.onnx_differences(saved_model_dir, onnx_path, batches)
    assert differences.keys() == export.ONNX_TOLERANCE.keys()
    for name, difference in differences.items():
        assert difference <= export.ONNX_TOLERANCE[name], (name, difference)
    print(json.dumps({"onnx_max_abs_diff": differences}))
