"""Training settings refused before a run starts (batch shares, step counts, TF_CONFIG), the
metrics of what an epoch did not measure, training without 3D labels and the same history
from identical runs."""

import dataclasses
import math
import os

import numpy as np
import pytest

import train as train_cli
from conftest import tiny_model_config
from hum3dil_tf import schedules, training
from hum3dil_tf.config import MAX_COUNT, DataConfig, TrainConfig, check_batch_mix
from hum3dil_tf.data import statistics
from hum3dil_tf.run import Run, load_model
from hum3dil_tf.task import MeanOrNaN

TRAIN_FIELDS = dict(batch_size=4, epochs=1, steps_per_epoch=3, learning_rate=1e-3, seed=7)
DATA_CONFIG = DataConfig(frac_3d=0.25, augment=True)


def _train_cli_error(argv, capsys):
    """The one stderr line of train.py refusing argv (exit status 2)."""
    with pytest.raises(SystemExit) as done:
        train_cli.main(argv)
    assert done.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith("train.py: error: ")
    return err[-1]


@pytest.mark.parametrize("batch_size, frac_3d, message", [
    (1, 0.25, "expected at least 1 3D-labelled example in every batch, got round(0.25 * "
              "batch_size 1) = 0"),
    (3, 0.1, "got round(0.1 * batch_size 3) = 0; use frac_3d >= 0.5 / batch_size (0.167)"),
    (1, 0.5, "expected at least 1 2D-only example in every batch, got round(0.5 * batch_size "
             "1) = 1 of 1"),
    (8, 0.95, "got round(0.95 * batch_size 8) = 8 of 8; use frac_3d < 1 - 0.5 / batch_size "
              "(0.938)"),
])
def test_a_batch_share_that_rounds_to_nothing_is_refused(batch_size, frac_3d, message):
    with pytest.raises(ValueError, match="^frac_3d: ") as error:
        check_batch_mix(TrainConfig(batch_size=batch_size), DataConfig(frac_3d=frac_3d))
    assert message in str(error.value)
    with pytest.raises(ValueError, match="^frac_3d: "):  # before anything is written
        training.train(tiny_model_config(), TrainConfig(batch_size=batch_size), "no-data",
                       "no-run", data_config=DataConfig(frac_3d=frac_3d))


@pytest.mark.parametrize("batch_size, frac_3d", [(1, 0.0), (1, 1.0), (2, 0.25), (4, 0.75),
                                                 (16, 0.25), (16, 1 / 32)])
def test_every_batch_share_that_holds_an_example_is_accepted(batch_size, frac_3d):
    check_batch_mix(TrainConfig(batch_size=batch_size), DataConfig(frac_3d=frac_3d))


def test_train_cli_names_both_flags_of_a_share_that_rounds_to_nothing(capsys):
    line = _train_cli_error(["--batch-size", "1"], capsys)
    assert line.startswith("train.py: error: argument --frac-3d: frac_3d: expected at least 1 "
                           "3D-labelled example in every batch")
    assert "(--batch-size)" in line


def test_no_3d_share_needs_the_2d_loss(capsys):
    line = _train_cli_error(["--frac-3d", "0", "--lambda", "0"], capsys)
    assert "argument --lambda: lambda_2d: expected > 0 with frac_3d 0, got 0" in line
    check_batch_mix(TrainConfig(lambda_2d=0.01), DataConfig(frac_3d=0))


@pytest.mark.parametrize("flag", ["--epochs", "--steps-per-epoch", "--warmup-steps"])
def test_step_counts_past_the_bound_are_refused_before_anything_is_written(flag, synthetic_data,
                                                                           tmp_path, capsys):
    out = tmp_path / "run"
    line = _train_cli_error([flag, str(10**20), "--lr-schedule", "cosine", "--data",
                             synthetic_data, "--out", str(out)], capsys)
    assert f"argument {flag}: " in line and "expected an integer in [" in line
    assert "2**31)" in line
    assert not out.exists()


def test_the_largest_step_counts_make_a_schedule():
    # The largest accepted counts: epochs x steps fits int64, and the rates are finite.
    largest = MAX_COUNT - 1
    for lr_schedule in ("cosine", "exponential"):
        config = TrainConfig(epochs=largest, steps_per_epoch=largest, warmup_steps=largest,
                             lr_schedule=lr_schedule)
        schedule = schedules.make_schedule(config, config.steps_per_epoch)
        for step in (0, config.epochs * config.steps_per_epoch - 1):
            assert math.isfinite(float(schedule(step)))
    with pytest.raises(ValueError, match=r"^epochs: expected an integer in \[1, 2\*\*31\)"):
        TrainConfig(epochs=MAX_COUNT)


@pytest.mark.parametrize("tf_config, message", [
    ("{bad", "got text that is not JSON (Expecting property name"),
    ("[]", "got []"),
    ('{"cluster": {"worker": ["127.0.0.1:1"]}}', 'got {"cluster"'),
    ('{"cluster": {"worker": ["127.0.0.1:1"]}, "task": {"type": "worker", "index": 1}}',
     "its task {'type': 'worker', 'index': 1} is not one of its cluster's"),
    ('{"cluster": {"worker": ["127.0.0.1:1"]}, "task": {"type": "chief", "index": 0}}',
     "is not one of its cluster's"),
])
def test_a_malformed_tf_config_is_one_line_naming_it(tf_config, message, monkeypatch, capsys):
    monkeypatch.setenv("TF_CONFIG", tf_config)
    line = _train_cli_error(["--strategy", "multi_worker", "--data", ".", "--out", "run"], capsys)
    assert line.startswith("train.py: error: argument --strategy: TF_CONFIG: expected a JSON "
                           'object {"cluster": ')
    assert message in line
    with pytest.raises(ValueError, match="^TF_CONFIG: expected a JSON object"):
        training.make_strategy("multi_worker")


def test_a_tf_config_of_the_cluster_passes():
    training.check_tf_config('{"cluster": {"worker": ["127.0.0.1:1", "127.0.0.1:2"]}, '
                             '"task": {"type": "worker", "index": 1}}')


def test_a_mean_of_nothing_is_nan_not_zero():
    metric = MeanOrNaN(name="mpjpe_3d_cm")
    assert math.isnan(float(metric.result()))
    metric.update_state([3.0, 5.0], sample_weight=[0.0, 0.0])
    assert math.isnan(float(metric.result()))
    metric.update_state([3.0, 5.0], sample_weight=[1.0, 0.0])
    assert float(metric.result()) == 3.0


@pytest.fixture(scope="module")
def two_d_only_data(tmp_path_factory):
    """A tiny synthetic dataset whose train split has no 3D label (val and test have both)."""
    from hum3dil_tf.data.synthetic.generator import SyntheticConfig, generate_dataset

    root = tmp_path_factory.mktemp("two_d_only")
    config = dataclasses.replace(SyntheticConfig(), train_mix=(1, 0, 0), val_frac=0.25,
                                 test_frac=0.1)
    generate_dataset(str(root), 20, seed=5, workers=1, config=config, progress=False)
    return str(root)


def test_frac_3d_0_trains_from_the_box_centre_without_3d_labels(two_d_only_data, tmp_path,
                                                                 capsys, eager_steps):
    prior_m, unlabelled = statistics.pose_prior_box_m(two_d_only_data, "train")
    assert unlabelled == list(range(14)) and not prior_m.any()
    with pytest.raises(ValueError, match="are never labelled in 3D"):
        statistics.mean_pose_box_m(two_d_only_data, "train")

    run = tmp_path / "run"
    config = TrainConfig(**dict(TRAIN_FIELDS, steps_per_epoch=2))
    [row] = training.train(tiny_model_config(), config, two_d_only_data, str(run),
                           data_config=DataConfig(frac_3d=0.0, augment=True), verbose=0)
    assert ("/train: joints [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13] have no 3D label; "
            "the untrained model predicts them at the box centre") in capsys.readouterr().out
    # No 3D joint in training: its MPJPE is NaN, not 0; val has 3D labels.
    assert math.isnan(row["mpjpe_3d_cm"]) and math.isnan(Run(str(run)).read_history()[0][
        "mpjpe_3d_cm"])
    assert np.isfinite(row["loss"]) and row["loss_3d"] == 0 and row["loss_2d"] > 0
    assert np.isfinite(row["val_mpjpe_3d_cm"])
    model = load_model(str(run / "checkpoints" / "epoch-001.keras"))
    assert not np.asarray(model.joint_head.pose_prior).any()


def _graph_run(data, path):
    return training.train(tiny_model_config(), TrainConfig(**TRAIN_FIELDS), data, path,
                          data_config=DATA_CONFIG, verbose=0)


def test_identical_runs_log_the_same_history(synthetic_data, tmp_path):
    # The logged loss is L3D + lambda_2d * L2D of the logged (float32) means, exactly; the
    # steps run as graphs, as users train.
    first = _graph_run(synthetic_data, str(tmp_path / "first"))
    lambda_2d = np.float32(TrainConfig.lambda_2d)
    for row in first:
        for prefix in ("", "val_"):
            terms = [np.float32(row[f"{prefix}{key}"]) for key in ("loss", "loss_3d", "loss_2d")]
            assert terms[0] == terms[1] + lambda_2d * terms[2], (prefix, terms)
    second = _graph_run(synthetic_data, str(tmp_path / "second"))
    history = [open(os.path.join(tmp_path, name, "history.csv")).read()
               for name in ("first", "second")]
    assert first == second and history[0] == history[1]
