"""The exported SavedModel and ONNX model on a tiny config: signature, parity with the Keras
model, preprocessing, bad requests, atomic versions (a killed export included), the CLI's
errors, ONNX Runtime against TensorFlow."""

import errno
import importlib.util
import json
import os
import pathlib
import signal
import subprocess
import sys
import zipfile

import keras
import numpy as np
import onnxruntime
import pytest
import tensorflow as tf

from conftest import smallest_model_config
from hum3dil_tf import camera, crop, export
from hum3dil_tf.model import build_model
from hum3dil_tf.serve.rows import stack_rows
from hum3dil_tf.data.points import select_points
from hum3dil_tf.serve.signature import (INPUT_SPECS, OUTPUT_NAMES, OUTPUT_SPECS, SIGNATURE_NAME,
                                        check_dtypes, preprocess)
from hum3dil_tf.serve.testing import rig_rows

TINY = smallest_model_config()
FEW, MANY = 7, TINY.max_points + 9  # point counts below and above max_points
CROP_PX = (40, 20)  # crops larger than the model's, so resizing is exercised
# keypoints_2d in pixels: near 1000 px one float32 step is 6e-5 to 1.2e-4 px, so pixels are
# compared relatively (1e-6 is about 10 steps).
TOLERANCE = {"keypoints_3d": dict(rtol=0, atol=1e-5), "keypoints_2d": dict(rtol=1e-6, atol=1e-5)}
REPOSITORY = pathlib.Path(__file__).resolve().parents[1]
CLI = REPOSITORY / "export.py"
KILL_TIMEOUT_S = 300  # the killed export's subprocess: TensorFlow's import and one tiny model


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
def checkpoint(model, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("checkpoint") / "model.keras")
    model.save(path)
    return path


@pytest.fixture(scope="module")
def saved_model_dir(checkpoint, tmp_path_factory):
    """Exported through the CLI from a .keras checkpoint, as a user would."""
    root = tmp_path_factory.mktemp("export")
    _cli().main(["--checkpoint", checkpoint, "--export-root", str(root / "saved_models")])
    return str(root / "saved_models" / "hum3dil" / "1")


@pytest.fixture(scope="module")
def signature(saved_model_dir):
    return tf.saved_model.load(saved_model_dir).signatures[SIGNATURE_NAME]


def _batch(count, num_points, seed=0):
    return stack_rows(rig_rows(count, num_points, CROP_PX, seed=seed))


def _call(signature, batch, **changes):
    inputs = {name: tf.constant(value) for name, value in dict(batch, **changes).items()}
    return {name: value.numpy() for name, value in signature(**inputs).items()}


def _assert_outputs_close(actual, expected, tolerance=None):
    """Every output of actual as expected's: equal validity, coordinates within TOLERANCE."""
    for name in OUTPUT_NAMES:
        if name == "keypoints_2d_valid":
            np.testing.assert_array_equal(actual[name], expected[name])
        else:
            np.testing.assert_allclose(actual[name], expected[name],
                                       **(tolerance or TOLERANCE[name]))


def _specs(specs):
    return {name: (spec.dtype, spec.shape.as_list()) for name, spec in specs.items()}


def test_signature_has_named_inputs_and_outputs(signature):
    assert _specs(signature.structured_input_signature[1]) == _specs(INPUT_SPECS)
    assert _specs(signature.structured_outputs) == _specs(OUTPUT_SPECS)
    assert _specs(OUTPUT_SPECS) == {
        "keypoints_3d": (tf.float32, [None, 14, 3]), "keypoints_2d": (tf.float32, [None, 14, 2]),
        "keypoints_2d_valid": (tf.bool, [None, 14])}


@pytest.mark.parametrize("batch_size", [1, 5])
@pytest.mark.parametrize("num_points", [FEW, MANY])
def test_saved_model_matches_keras_model(model, signature, batch_size, num_points):
    batch = _batch(batch_size, num_points, seed=batch_size)
    outputs = model(preprocess(batch, model.config), training=False)
    served = _call(signature, batch)
    for name in OUTPUT_NAMES:
        assert served[name].shape == (batch_size, *outputs[name].shape[1:])
    _assert_outputs_close(served, outputs)
    assert served["keypoints_2d_valid"].all()  # the rig's pedestrians are in view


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
    inputs = preprocess(batch, TINY)
    for i in range(2):
        np.testing.assert_allclose(inputs["image"][i], crop.resize_crop(batch["image"][i], 16, 8),
                                   atol=1e-6)
    rows = np.floor(np.arange(TINY.max_points) * MANY / TINY.max_points).astype(int)
    np.testing.assert_array_equal(inputs["points_vehicle"], batch["points_vehicle"][:, rows])
    np.testing.assert_array_equal(inputs["points_mask"], 1.0)
    assert sorted(inputs["camera"]) == sorted(camera.CAMERA_KEYS)
    for name, value in _recentred(batch).items():
        if name in ("pose", "frame_pose", "pose_timestamp", "shutter", "camera_trigger_time",
                    "camera_readout_done_time"):
            np.testing.assert_allclose(inputs["camera"][name], value, atol=1e-6)


def test_raw_and_recentred_poses_give_the_same_answer(signature):
    batch = _batch(2, FEW)
    raw, recentred = _call(signature, batch), _call(signature, _recentred(batch))
    _assert_outputs_close(raw, recentred, dict(rtol=1e-6, atol=1e-5))


def test_select_points_keeps_valid_rows_and_pads_to_the_largest_count():
    points = tf.reshape(tf.range(2 * 50 * 3, dtype=tf.float32), [2, 50, 3]) + 1.0
    selected, mask = select_points(points, tf.constant([3, 50]), max_points=8)
    np.testing.assert_array_equal(mask[0], [1, 1, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(selected[0, :3], points[0, :3])
    np.testing.assert_array_equal(selected[0, 3:], 0.0)
    np.testing.assert_array_equal(mask[1], 1.0)
    np.testing.assert_array_equal(selected[1], tf.gather(points[1], [0, 6, 12, 18, 25, 31, 37, 43]))
    # Counts below max_points: T = the largest count, however many rows were sent.
    few, few_mask = select_points(points, tf.constant([3, 5]), max_points=8)
    np.testing.assert_array_equal(few_mask, [[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]])
    np.testing.assert_array_equal(few[1], points[1, :5])
    # No point at all: one padding row.
    for rows in (50, 0):
        empty, empty_mask = select_points(points[:, :rows], tf.constant([0, 0]), 8)
        assert empty.shape == (2, 1, 3)
        np.testing.assert_array_equal(empty, 0.0)
        np.testing.assert_array_equal(empty_mask, 0.0)


@pytest.mark.parametrize("counts", [[FEW, FEW], [FEW, 1], [0, FEW], [MANY, FEW]])
def test_serving_cost_follows_the_points_with_outputs_of_the_padded_computation(model, counts):
    batch = _batch(2, MANY)
    batch["num_points"] = np.array(counts, np.int32)
    inputs = preprocess(batch, model.config)
    assert inputs["points_vehicle"].shape[1] == max(1, min(max(counts), TINY.max_points))
    padding = TINY.max_points - inputs["points_vehicle"].shape[1]
    padded = dict(inputs, **{name: tf.pad(inputs[name], [[0, 0], [0, padding]] + extra)
                             for name, extra in (("points_vehicle", [[0, 0]]),
                                                 ("points_mask", []))})
    assert padded["points_vehicle"].shape[1] == TINY.max_points
    outputs, outputs_padded = (model(x, training=False) for x in (inputs, padded))
    _assert_outputs_close(outputs, outputs_padded)


def test_zero_points_predict_from_the_image(signature):
    batch = _batch(2, FEW)
    no_points = _call(signature, batch, num_points=np.zeros(2, np.int32))
    other_padding = _call(signature, batch, num_points=np.zeros(2, np.int32),
                          points_vehicle=batch["points_vehicle"] + 5.0)
    no_rows = _call(signature, batch, num_points=np.zeros(2, np.int32),
                    points_vehicle=np.zeros((2, 0, 3), np.float32))
    with_points = _call(signature, batch)
    for name in ("keypoints_3d", "keypoints_2d"):
        assert np.isfinite(no_points[name]).all()
    _assert_outputs_close(no_points, other_padding)
    _assert_outputs_close(no_points, no_rows)
    assert not np.allclose(no_points["keypoints_3d"], with_points["keypoints_3d"], atol=1e-4)


def test_crop_box_partly_outside_the_image_is_taken_as_given(signature):
    batch = _batch(1, FEW)
    crop_box = batch["crop_box"].copy()
    crop_box[:, 2] = batch["width"] + 30.0
    outputs = _call(signature, batch, crop_box=crop_box)
    assert all(np.isfinite(value).all() for value in outputs.values())


def test_joints_behind_the_camera_are_marked_invalid(signature):
    batch = _batch(2, FEW)
    behind = np.array([-40.0, 0.0, 0.0], np.float32)  # the rig's boxes are 8-20 m ahead
    box_3d = batch["box_3d"].copy()
    box_3d[:, :3] += behind
    outputs = _call(signature, batch, box_3d=box_3d,
                    points_vehicle=batch["points_vehicle"] + behind)
    assert outputs["keypoints_2d_valid"].dtype == bool
    assert not outputs["keypoints_2d_valid"].any()
    np.testing.assert_array_equal(outputs["keypoints_2d"], -1.0)  # Waymo's (-1, -1)


def _bad_requests(batch):
    nan_points = batch["points_vehicle"].copy()
    nan_points[0, 0, 1] = np.nan
    inf_pose = batch["pose"].copy()
    inf_pose[0, 0, 3] = np.inf
    outside = batch["crop_box"].copy()
    outside[:, [0, 2]] = batch["width"][:, None] + [10.0, 50.0]
    empty = batch["crop_box"].copy()
    empty[:, 2] = empty[:, 0]
    singular_pose = batch["pose"].copy()
    singular_pose[:, :3, :3] = 0.0
    huge_frame_pose = batch["frame_pose"].copy()
    huge_frame_pose[:, 0, 3] = 1e300  # finite in float64, not once re-centred in float32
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
        "batch of 0": ({name: value[:0] for name, value in batch.items()},
                       "image: expected a batch of at least 1 row"),
        "all-zero extrinsic": ({"extrinsic": 0 * batch["extrinsic"]},
                               "extrinsic: expected a rigid transform"),
        "scaled extrinsic": ({"extrinsic": 2 * batch["extrinsic"]},
                             "extrinsic: expected a rigid transform"),
        "singular pose": ({"pose": singular_pose}, "pose: expected a rigid transform"),
        "huge frame_pose": ({"frame_pose": huge_frame_pose}, "frame_pose: expected values within"),
        "huge pose_timestamp": ({"pose_timestamp": batch["pose_timestamp"] + 1e300},
                                "pose_timestamp: expected values within"),
    }


@pytest.mark.parametrize("case", list(_bad_requests(_batch(2, FEW))))
def test_bad_request_raises_an_error_naming_the_input(signature, case):
    batch = _batch(2, FEW)
    changes, message = _bad_requests(batch)[case]
    with pytest.raises(tf.errors.InvalidArgumentError, match=message):
        _call(signature, batch, **changes)


def test_wrong_dtype_is_refused_and_check_dtypes_names_the_input(signature):
    batch = _batch(1, FEW)
    image = batch["image"].astype(np.float32)
    # The signature knows positions only: inputs in alphabetical order, image is #7.
    assert sorted(INPUT_SPECS).index("image") == 7
    with pytest.raises(tf.errors.InvalidArgumentError,
                       match=r"input #7\(zero-based\) was expected to be a uint8 tensor"):
        _call(signature, batch, image=image)
    check_dtypes(batch)
    with pytest.raises(ValueError, match="^image: expected uint8, got float32$"):
        check_dtypes(dict(batch, image=image))
    with pytest.raises(ValueError, match="^width: expected int32, got int64$"):
        check_dtypes(dict(batch, width=tf.constant(batch["width"], tf.int64)))
    with pytest.raises(ValueError, match=r"missing \['box_3d'\], unknown \['box'\]"):
        check_dtypes({**{k: v for k, v in batch.items() if k != "box_3d"}, "box": 0})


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
    with pytest.raises(export.ExportError, match="disk full"):
        export.save_serving_model(model, str(tmp_path / "hum3dil"))
    assert os.listdir(tmp_path / "hum3dil") == []


# Run in a subprocess: SIGKILLed once the SavedModel is written into its temporary folder,
# before the rename that publishes it.
KILLED_EXPORT = """
import os, signal, sys
from hum3dil_tf import export

def killed(temporary, target, force):
    os.kill(os.getpid(), signal.SIGKILL)

export._move_into_place = killed
export.export(checkpoint=sys.argv[1], export_root=sys.argv[2])
"""


def test_killed_export_leaves_no_version_and_the_next_export_cleans_up(
        tmp_path, checkpoint, model):
    root = tmp_path / "saved_models"
    process = subprocess.run(
        [sys.executable, "-c", KILLED_EXPORT, checkpoint, str(root)], cwd=REPOSITORY,
        env=dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2", CUDA_VISIBLE_DEVICES=""),
        capture_output=True, text=True, timeout=KILL_TIMEOUT_S)
    assert process.returncode == -signal.SIGKILL, process.stderr[-2000:]
    model_dir = root / "hum3dil"
    [left] = os.listdir(model_dir)  # the temporary folder only, no numbered version
    assert left.startswith(".tmp-") and (model_dir / left / "saved_model.pb").is_file()
    assert export.next_version(str(model_dir)) == 1
    export.save_serving_model(model, str(model_dir))
    assert os.listdir(model_dir) == ["1"]


def test_only_temporaries_of_gone_processes_are_removed(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()
    mine = os.getpid()
    for entry in (f".tmp-{gone.pid}-3-abc", f".tmp-{mine}-4-def", "3", ".tmp-notes"):
        (tmp_path / entry).mkdir()
    (tmp_path / f".tmp-{gone.pid}-3.onnx").write_text("half")
    assert export.remove_stale_temporaries(str(tmp_path)) == [
        f".tmp-{gone.pid}-3-abc", f".tmp-{gone.pid}-3.onnx"]
    assert sorted(os.listdir(tmp_path)) == sorted(["3", f".tmp-{mine}-4-def", ".tmp-notes"])


def _cli_error(capsys, *args):
    """(exit status, stderr lines) of the export CLI run with args."""
    with pytest.raises(SystemExit) as exit_info:
        _cli().main(list(args))
    return exit_info.value.code, capsys.readouterr().err.splitlines()


VERSION_RANGE = f"argument --version: expected an integer in 1..{2**63 - 1}"


@pytest.mark.parametrize("args, message", [
    (["--name", "../escaped"], "name: expected"), (["--name", "a/b"], "name: expected"),
    (["--name", ".."], "name: expected"), (["--version", "0"], VERSION_RANGE),
    (["--version", "-2"], VERSION_RANGE), (["--version", str(2**63)], VERSION_RANGE),
    (["--version", "99999999999999999999"], VERSION_RANGE), (["--version", "1e3"], VERSION_RANGE)])
def test_cli_refuses_a_bad_name_or_version_in_one_line(tmp_path, checkpoint, capsys, args,
                                                       message):
    root = tmp_path / "root"
    status, lines = _cli_error(capsys, "--checkpoint", checkpoint, "--export-root", str(root),
                               *args)
    assert status == 2 and message in lines[-1]  # after argparse's usage for a flag's type
    assert args[0] == "--version" or len(lines) == 1
    assert os.listdir(tmp_path) == []  # nothing written, inside the root or outside it


def test_versions_up_to_int64_are_accepted():
    export.check_version(2**63 - 1)
    with pytest.raises(export.ExportError, match="TF Serving's int64"):
        export.check_version(2**63)


def _read_only(*args, **kwargs):
    raise OSError(errno.EROFS, "Read-only file system")


@pytest.mark.parametrize("root_is", ["a file", "under a file", "read-only"])
def test_cli_names_an_export_root_it_cannot_write_in_one_line(tmp_path, checkpoint, capsys,
                                                              monkeypatch, root_is):
    a_file = tmp_path / "file"
    a_file.write_text("")
    root = {"a file": a_file, "under a file": a_file / "root"}.get(root_is, tmp_path / "root")
    if root_is == "read-only":
        monkeypatch.setattr(export.atomic_file.tempfile, "TemporaryFile", _read_only)
    monkeypatch.setattr(export, "load_model", _read_only)  # checked before loading
    status, lines = _cli_error(capsys, "--checkpoint", checkpoint, "--export-root", str(root))
    assert status == 2 and len(lines) == 1
    assert lines[0].startswith(f"export.py: error: export_root (--export-root): {root}")
    assert {"a file": f"cannot make it; {a_file} is not a folder",
            "under a file": f"cannot make it; {a_file} is not a folder",
            "read-only": f"cannot write in {tmp_path} (Read-only file system)"}[root_is] \
        in lines[0]
    assert os.listdir(tmp_path) == ["file"] and a_file.read_text() == ""


def test_cli_on_a_full_disk_says_so_in_one_line_and_leaves_no_version(tmp_path, checkpoint,
                                                                      capsys, monkeypatch):
    def half_then_full(archive, path, **kwargs):
        (pathlib.Path(path) / "saved_model.pb").write_bytes(b"half")
        raise tf.errors.ResourceExhaustedError(None, None, "No space left on device")

    # The backend's class, which keras.export.ExportArchive() makes.
    monkeypatch.setattr(type(keras.export.ExportArchive()), "write_out", half_then_full)
    root = tmp_path / "root"
    status, lines = _cli_error(capsys, "--checkpoint", checkpoint, "--export-root", str(root))
    assert status == 2 and len(lines) == 1
    assert lines[0] == (f"export.py: error: export_root (--export-root): cannot write "
                        f"{root / 'hum3dil' / '1'} (No space left on device); nothing was left "
                        "under its name")
    assert os.listdir(root / "hum3dil") == []


def test_a_failed_onnx_write_leaves_no_file(tmp_path):
    (tmp_path / "1.onnx").write_text("earlier")

    def half_then_full(temporary):
        pathlib.Path(temporary).write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(export.ExportError, match="No space left on device"):
        export._write_file(str(tmp_path / "1.onnx"), half_then_full)
    assert os.listdir(tmp_path) == ["1.onnx"] and (tmp_path / "1.onnx").read_text() == "earlier"


@pytest.mark.parametrize("content", ["junk", "a zip without a model"])
def test_cli_names_a_junk_checkpoint_in_one_line(tmp_path, capsys, content):
    path = tmp_path / "model.keras"
    if content == "junk":
        path.write_text("junk")
    else:
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("notes.txt", "not a model")
    status, lines = _cli_error(capsys, "--checkpoint", str(path), "--export-root",
                               str(tmp_path / "out"))
    assert status == 2 and len(lines) == 1
    assert f"{path}: cannot load it as a .keras model saved by training" in lines[0]


def test_cli_reports_a_missing_checkpoint_and_an_existing_version_in_one_line(
        tmp_path, checkpoint, capsys):
    root = tmp_path / "out"
    status, lines = _cli_error(capsys, "--checkpoint", str(tmp_path / "none.keras"),
                               "--export-root", str(root))
    assert status == 2 and len(lines) == 1 and "none.keras: no such Keras model file" in lines[0]
    (root / "hum3dil" / "1").mkdir(parents=True)
    status, lines = _cli_error(capsys, "--checkpoint", checkpoint, "--export-root", str(root),
                               "--version", "1")
    assert status == 2 and len(lines) == 1 and "exists; pass force (--force)" in lines[0]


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
    assert sorted(i.name for i in session.get_inputs()) == sorted(INPUT_SPECS)
    assert sorted(o.name for o in session.get_outputs()) == sorted(OUTPUT_NAMES)
    batches = export.check_batches(TINY) + [_batch(2, 0)]
    differences = export.onnx_differences(saved_model_dir, onnx_path, batches)
    assert differences.keys() == export.ONNX_TOLERANCE.keys()
    for name, difference in differences.items():
        assert difference <= export.ONNX_TOLERANCE[name], (name, difference)
    print(json.dumps({"onnx_max_abs_diff": differences}))
