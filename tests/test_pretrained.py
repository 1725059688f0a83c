"""The shipped model (saved_models/hum3dil-synthetic), the command that makes it, and
`train.py --init-from`."""

import dataclasses
import io
import json
import os
import subprocess
import sys
import zipfile

import h5py
import keras
import numpy as np
import pytest
from conftest import tiny_model_config

import train as train_cli
from hum3dil_tf import evaluation, model_card, pretrained, training
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.data.synthetic.generator import SyntheticConfig, generate_dataset
from hum3dil_tf.model import build_model
from hum3dil_tf.predict import Predictor
from hum3dil_tf.run import Run, load_model
from hum3dil_tf.serve import signature
from hum3dil_tf.serve.rows import inputs_from_example, read_examples

REPOSITORY = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(REPOSITORY, pretrained.DEFAULT_DIR)
MAX_SHIPPED_BYTES = 25 * 2**20


@pytest.fixture(scope="module")
def fresh_data(tmp_path_factory):
    """40 examples the shipped model never saw (another seed), every train example with 3D
    labels so that the mean pose is well defined."""
    root = str(tmp_path_factory.mktemp("fresh"))
    config = dataclasses.replace(SyntheticConfig(), train_mix=(0, 1, 1), val_frac=0.1,
                                 test_frac=0.5)
    generate_dataset(root, 40, seed=20261219, workers=1, config=config, progress=False)
    return root


def test_shipped_files_are_all_there_and_small():
    names = sorted(os.listdir(SHIPPED))
    assert names == ["1", "MODEL_CARD.md", pretrained.KERAS_FILE, "metrics.json"]
    size = sum(os.path.getsize(os.path.join(folder, name))
               for folder, _, files in os.walk(SHIPPED) for name in files)
    assert size <= MAX_SHIPPED_BYTES, f"{size / 2**20:.1f} MB"
    with open(os.path.join(SHIPPED, "metrics.json")) as f:
        record = json.load(f)
    card = open(os.path.join(SHIPPED, model_card.CARD_FILE)).read()
    assert card == model_card.render(record)  # the card says what metrics.json holds
    assert "never trained on real sensor data" in card
    assert record["provenance"]["data"].startswith("python -m hum3dil_tf.data.synthetic")
    assert record["provenance"]["commit"] and "uncommitted" not in record["provenance"]["commit"]
    # The recipe of this checkout is the one the shipped model was trained with.
    assert pretrained.train_command("DATA", "RUN") == record["provenance"]["train"]


def test_the_card_says_who_the_training_data_held():
    with open(os.path.join(SHIPPED, "metrics.json"), encoding="utf-8") as f:
        record = json.load(f)
    assert "WOD-like\npedestrians only. It predicts the 14 3D keypoints of a pedestrian from" in \
        model_card.render(record)  # generator version 1: no cyclist class yet
    record["provenance"]["data_counts"]["train"]["cyclists"] = 960
    assert "pedestrians and cyclists (960 of 16,000 training examples cyclists). It predicts " \
           "the 14 3D keypoints of a pedestrian or cyclist" in model_card.render(record)


def test_shipped_keras_file_has_no_optimizer_state_and_the_small_network():
    path = pretrained.shipped_keras_path(SHIPPED)
    with zipfile.ZipFile(path) as archive:
        assert not json.loads(archive.read("config.json")).get("compile_config")
        with h5py.File(io.BytesIO(archive.read("model.weights.h5")), "r") as weights:
            assert "optimizer" not in weights and "joint_head" in weights
    model = load_model(path)
    assert dataclasses.replace(model.config, seed=0) == dataclasses.replace(
        pretrained.get_preset(pretrained.PRESET), seed=0)


def test_shipped_model_beats_the_mean_pose_twice_on_fresh_data(fresh_data):
    model = load_model(pretrained.shipped_keras_path(SHIPPED))
    ours = evaluation.summarize(evaluation.predict_split(model, fresh_data, "test"))
    baseline = evaluation.summarize(
        evaluation.mean_pose_baseline(fresh_data, "test", model.config))
    assert ours["num_joints_3d"] > 100
    assert 2 * ours["mpjpe_3d_cm"] <= baseline["mpjpe_3d_cm"], (ours["mpjpe_3d_cm"],
                                                                 baseline["mpjpe_3d_cm"])


def test_shipped_saved_model_answers_the_signature_as_the_keras_file(fresh_data):
    rows = [inputs_from_example(e) for e in read_examples(fresh_data, "test", 3)]
    served = Predictor(pretrained.shipped_saved_model_path(SHIPPED)).predict_rows(rows)
    loaded = Predictor(pretrained.shipped_keras_path(SHIPPED)).predict_rows(rows)
    assert Predictor().model_path == os.path.join(REPOSITORY, "saved_models",
                                                  "hum3dil-synthetic", "1")
    for a, b in zip(served, loaded):
        assert set(a) == set(signature.OUTPUT_NAMES)
        assert a["keypoints_3d"].shape == (14, 3) and a["keypoints_2d_valid"].dtype == bool
        np.testing.assert_allclose(a["keypoints_3d"], b["keypoints_3d"], atol=1e-5)


def test_shipped_saved_model_has_the_request_checks_of_this_checkout(fresh_data):
    # A reflected extrinsic (det -1) passes R^T R = I: only the signature of this checkout
    # refuses it, so a SavedModel exported before it was added answers instead.
    import tensorflow as tf
    from hum3dil_tf.serve.rows import stack_rows

    batch = stack_rows([inputs_from_example(e) for e in read_examples(fresh_data, "test", 1)])
    batch["extrinsic"][:, :3, 1] *= -1
    served = tf.saved_model.load(pretrained.shipped_saved_model_path(SHIPPED))
    with pytest.raises(tf.errors.InvalidArgumentError, match="extrinsic: expected a proper"):
        served.signatures[signature.SIGNATURE_NAME](
            **{name: tf.constant(value) for name, value in batch.items()})


def test_make_runs_the_whole_recipe(monkeypatch, tmp_path):
    """The command at a tiny size: data, training, the files, the card's figures from its own
    evaluation."""
    monkeypatch.setattr(pretrained, "DATA_NUM_EXAMPLES", 60)
    monkeypatch.setattr(pretrained, "PRESET", "small")
    monkeypatch.setattr(pretrained, "TRAIN_CONFIG", dataclasses.replace(
        pretrained.TRAIN_CONFIG, epochs=1, steps_per_epoch=2, batch_size=4))
    monkeypatch.setattr(pretrained, "get_preset", lambda name: tiny_model_config())
    out, work = str(tmp_path / "out"), str(tmp_path / "work")
    record = pretrained.make(out, work)
    assert sorted(os.listdir(out)) == ["1", "MODEL_CARD.md", pretrained.KERAS_FILE,
                                       "metrics.json"]
    model = load_model(pretrained.shipped_keras_path(out))
    again = evaluation.summarize(evaluation.predict_split(model, os.path.join(work, "data"),
                                                          "test"))
    assert again["mpjpe_3d_cm"] == pytest.approx(record["test"]["model"]["mpjpe_3d_cm"],
                                                 abs=1e-4)
    assert "--num 60 --seed 0" in record["provenance"]["data"]
    assert "--epochs 1 --steps-per-epoch 2" in record["provenance"]["train"]
    assert record["provenance"]["train"].endswith("--cache-examples")  # DATA_CONFIG's
    assert record["provenance"]["data_config"] == pretrained.DATA_CONFIG.to_dict()
    assert Run(os.path.join(work, "run")).read_config()["data_config"]["cache_examples"]
    assert record["provenance"]["data_counts"]["test"]["examples"] == again["num_examples"]
    assert Run(os.path.join(work, "run")).read_history()

    # --export-only: 1/ anew from the same weights, the export recorded, nothing else changed.
    before = open(pretrained.shipped_keras_path(out), "rb").read()
    exported = pretrained.export_only(out)
    assert exported["test"] == record["test"]
    assert exported["provenance"]["exported"]["command"] == (
        f"python -m hum3dil_tf.pretrained --export-only --out {out}")
    with open(os.path.join(out, "metrics.json")) as f:
        assert json.load(f) == exported
    card = open(os.path.join(out, model_card.CARD_FILE)).read()
    assert card == model_card.render(exported) and "written again from the same weights" in card
    assert open(pretrained.shipped_keras_path(out), "rb").read() == before
    rows = [inputs_from_example(e) for e in read_examples(os.path.join(work, "data"), "test", 2)]
    for a, b in zip(Predictor(pretrained.shipped_saved_model_path(out)).predict_rows(rows),
                    Predictor(pretrained.shipped_keras_path(out)).predict_rows(rows)):
        np.testing.assert_allclose(a["keypoints_3d"], b["keypoints_3d"], atol=1e-5)


def _train_config(**overrides):
    return TrainConfig(**dict(dict(batch_size=4, epochs=1, steps_per_epoch=1, seed=1),
                              **overrides))


def test_init_from_copies_every_weight_and_refuses_another_network(tmp_path):
    source = build_model(tiny_model_config(seed=5))
    source.set_pose_prior(np.full((14, 3), 0.25))
    path = str(tmp_path / "source.keras")
    source.save(path)
    model = build_model(tiny_model_config(seed=9))
    training.init_weights_from(model, path)
    for mine, theirs in zip(model.weights, source.weights):
        np.testing.assert_array_equal(np.asarray(mine), np.asarray(theirs))

    other = build_model(tiny_model_config(embed_dim=32))
    with pytest.raises(training.InitError, match=r"embed_dim 32 \(the file's: 16\)"):
        training.init_weights_from(other, path)
    with pytest.raises(training.InitError, match="no such"):
        training.init_weights_from(other, str(tmp_path / "missing.keras"))


def test_a_run_started_from_a_file_starts_from_its_weights(synthetic_data, tmp_path,
                                                           eager_steps):
    source = build_model(tiny_model_config(seed=5))
    path = str(tmp_path / "source.keras")
    source.save(path)
    run_dir = str(tmp_path / "run")
    # One step at a negligible rate: the trained weights stay those of the file (BatchNorm's
    # statistics move with the batch).
    training.train(tiny_model_config(), _train_config(learning_rate=1e-12), synthetic_data,
                   run_dir, verbose=0, init_from=path)
    trained = keras.saving.load_model(Run(run_dir).checkpoint_path(1))
    assert len(trained.trainable_weights) == len(source.trainable_weights)
    for mine, theirs in zip(trained.trainable_weights, source.trainable_weights):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(theirs), atol=1e-6)
    assert Run(run_dir).read_config()["init_from"] == os.path.abspath(path)


def test_train_cli_init_from_a_file_of_another_preset_is_one_line(tmp_path, capsys,
                                                                  synthetic_data):
    path = str(tmp_path / "tiny.keras")
    build_model(tiny_model_config()).save(path)
    with pytest.raises(SystemExit) as done:
        train_cli.main(["--init-from", path, "--preset", "small", "--data", synthetic_data,
                        "--out", str(tmp_path / "run"), "--epochs", "1"])
    err = capsys.readouterr().err.splitlines()
    assert done.value.code == 2 and len(err) == 1
    assert "crop_height_px 64 (the file's: 32)" in err[0] and "--preset" in err[0]
    assert not (tmp_path / "run").exists()
    with pytest.raises(SystemExit) as done:
        train_cli.main(["--init-from", path, "--resume", "--out", str(tmp_path / "run")])
    assert done.value.code == 2 and "not with --resume" in capsys.readouterr().err


def test_demo_predicts_every_pedestrian_of_the_generated_frame_with_the_shipped_model(tmp_path):
    out = tmp_path / "demo"
    done = subprocess.run([sys.executable, "predict.py", "--demo", "--out", str(out)],
                          cwd=REPOSITORY, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    frame_files = sorted(os.listdir(out / "frame"))
    assert frame_files == ["boxes.json", "calibration.json", "image.png", "labels.json",
                           "points.bin", "points.npy"]
    with open(out / "predictions.json") as f:
        predictions = json.load(f)["predictions"]
    assert len(predictions) >= 3 and all(p["skipped"] is None for p in predictions)
    for p in predictions:
        assert os.path.getsize(out / f"box-{p['id']}.png") > 10000
    error_cm = float(done.stdout.split("MPJPE 3D against the generated joints: ")[1].split()[0])
    assert error_cm < 15.0, done.stdout
    assert os.path.getsize(out / "overlay.png") > 100000
