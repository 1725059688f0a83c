"""train.py / hum3dil_tf.training: run folder, resume determinism, settings checked on
resume, flags checked at parse time, the mirrored and multi-worker strategies."""

import dataclasses
import json
import os
import shutil
import socket

import keras
import numpy as np
import pytest

import train as train_cli
import train_process
from conftest import tiny_model_config
from hum3dil_tf import training
from hum3dil_tf.config import DataConfig, TrainConfig, get_preset
from hum3dil_tf.data import pipeline, schema, statistics
from hum3dil_tf.model import build_model
from hum3dil_tf.run import Run, RunError, load_model
from hum3dil_tf.task import compile_for_training

DATA_CONFIG = DataConfig(frac_3d=0.25, augment=True)


def _train_config(**overrides):
    fields = dict(batch_size=4, epochs=2, steps_per_epoch=3, learning_rate=1e-3, seed=7)
    fields.update(overrides)
    return TrainConfig(**fields)


def _train(model_config, train_config, data, run, data_config=DATA_CONFIG, **options):
    """training.train, with the data settings of this module's runs unless told."""
    return training.train(model_config, train_config, data, run, data_config=data_config,
                          **options)


def _weights(path):
    return [np.asarray(w) for w in keras.saving.load_model(path).weights]


@pytest.fixture(scope="module")
def graph_run(synthetic_data, tmp_path_factory):
    """An uninterrupted run of _train_config() with graph-mode steps, as users train
    (tests/test_faults.py resumes eager runs): (run folder, history rows)."""
    whole = str(tmp_path_factory.mktemp("graph_run") / "whole")
    return whole, _train(tiny_model_config(), _train_config(), synthetic_data, whole, verbose=0)


def _killed_before_last_checkpoint(run, copy):
    """copy: a copy of run as a kill before epoch 2's checkpoint leaves it (the history row
    of epoch 2 written)."""
    shutil.copytree(run, copy)
    os.remove(os.path.join(copy, "checkpoints", "epoch-002.keras"))
    return str(copy)


def test_run_folder_layout_and_resume_matches_uninterrupted(synthetic_data, graph_run,
                                                            tmp_path):
    config = tiny_model_config()
    whole, history = graph_run
    assert [row["epoch"] for row in history] == [0, 1]
    # The rate of each epoch's steps, and how many records of the declared ones were read.
    assert [row["learning_rate"] for row in history] == pytest.approx([1e-3, 0.99e-3])
    declared = json.loads(open(os.path.join(synthetic_data, "dataset.json")).read())["counts"]
    for split in ("train", "val"):
        assert history[0][f"{split}_records_read"] == declared[split]["examples"]
        assert history[0][f"{split}_records_declared"] == declared[split]["examples"]
    for name in ("config.json", "best.keras", "history.csv", "learning_curve.png",
                 "checkpoints/epoch-001.keras", "checkpoints/epoch-002.keras"):
        assert os.path.exists(os.path.join(whole, name)), name
    assert os.listdir(os.path.join(whole, "logs"))  # TensorBoard events
    assert all(np.isfinite(row["val_mpjpe_3d_cm"]) for row in history)
    # A fresh run starts its head about the mean training pose (the prior is not trained).
    prior = load_model(os.path.join(whole, "checkpoints", "epoch-002.keras")).joint_head.pose_prior
    np.testing.assert_allclose(np.asarray(prior), statistics.mean_pose_box_m(synthetic_data),
                               atol=1e-6)

    parts = _killed_before_last_checkpoint(whole, tmp_path / "parts")
    # Written as runs were before DataConfig: it resumes all the same, and is written again
    # in this version's layout.
    current = _written_before_the_data_config(Run(parts))
    with pytest.raises(FileExistsError, match="--resume"):
        _train(config, _train_config(), synthetic_data, parts, verbose=0)
    _train(config, _train_config(), synthetic_data, parts, resume=True, verbose=0)
    assert [row["epoch"] for row in Run(parts).read_history()] == [0, 1]
    assert json.loads(open(os.path.join(parts, "config.json")).read()) == current

    resumed = _weights(os.path.join(parts, "checkpoints", "epoch-002.keras"))
    uninterrupted = _weights(os.path.join(whole, "checkpoints", "epoch-002.keras"))
    first_epoch = _weights(os.path.join(whole, "checkpoints", "epoch-001.keras"))
    assert any(not np.array_equal(a, b) for a, b in zip(first_epoch, uninterrupted))
    for a, b in zip(resumed, uninterrupted):
        np.testing.assert_array_equal(a, b)  # bit-identical


def test_resume_needs_a_run_and_the_same_settings(synthetic_data, tmp_path, eager_steps):
    with pytest.raises(RunError, match="not a training run folder"):
        _train(tiny_model_config(), _train_config(), synthetic_data, str(tmp_path / "empty"),
               resume=True, verbose=0)
    run = str(tmp_path / "run")
    _train(tiny_model_config(), _train_config(epochs=1), synthetic_data, run, verbose=0)
    config_json = (tmp_path / "run" / "config.json").read_bytes()
    other_data = tmp_path / "other_data"
    other_data.symlink_to(synthetic_data)
    for model_config, train_config, data_config, data, field in (
            (tiny_model_config(embed_dim=32), _train_config(), DATA_CONFIG, synthetic_data,
             "model.embed_dim 32 (the run's: 16)"),
            (tiny_model_config(), _train_config(learning_rate=2e-3), DATA_CONFIG,
             synthetic_data, "train.learning_rate 0.002 (the run's: 0.001)"),
            (tiny_model_config(), _train_config(batch_size=8), DATA_CONFIG, synthetic_data,
             "train.batch_size 8 (the run's: 4)"),
            (tiny_model_config(), _train_config(), DataConfig(frac_3d=0.5, augment=True),
             synthetic_data, "data_config.frac_3d 0.5 (the run's: 0.25)"),
            (tiny_model_config(), _train_config(), DataConfig(frac_3d=0.25), synthetic_data,
             "data_config.augment False (the run's: True)"),
            (tiny_model_config(), _train_config(), DATA_CONFIG, str(other_data), "data ")):
        with pytest.raises(RunError, match="differ from its config.json") as error:
            _train(model_config, train_config, data, run, data_config=data_config,
                   resume=True, verbose=0)
        assert field in str(error.value)
        # A failed resume writes nothing.
        assert (tmp_path / "run" / "config.json").read_bytes() == config_json
    with pytest.raises(FileExistsError, match="--resume"):
        _train(tiny_model_config(), _train_config(), synthetic_data, run, verbose=0)


def test_a_run_written_before_the_schedule_fields_resumes_with_their_defaults(tmp_path):
    run = Run(str(tmp_path / "run"))
    config = Run.config(tiny_model_config(), _train_config(), DATA_CONFIG, "data", "default")
    older = dict(config, train={name: value for name, value in config["train"].items()
                                if name not in ("lr_schedule", "warmup_steps")},
                 data_config={name: value for name, value in config["data_config"].items()
                              if name != "cache_examples"})
    run.write_config(older)
    run.check_resume(config)
    with pytest.raises(RunError, match=r"train.warmup_steps 5 \(the run's: 0\)"):
        run.check_resume(Run.config(tiny_model_config(), _train_config(warmup_steps=5),
                                    DATA_CONFIG, "data", "default"))


def _written_before_the_data_config(run):
    """Rewrites run's config.json as runs were written before DataConfig: the data settings
    in "train" (and, older still, without cache_examples); returns the config it held."""
    config = run.read_config()
    older = {key: value for key, value in config.items() if key != "data_config"}
    older["train"] = {**config["train"], **{name: value for name, value
                                            in config["data_config"].items()
                                            if name != "cache_examples"}}
    run.write_config(older)
    return config


def test_a_run_written_before_the_data_config_reads_as_one(tmp_path):
    run = Run(str(tmp_path / "run"))
    config = Run.config(tiny_model_config(), _train_config(), DATA_CONFIG, "data", "default")
    run.write_config(config)
    assert _written_before_the_data_config(run) == config
    assert "data_config" not in json.loads((tmp_path / "run" / "config.json").read_text())
    assert run.read_config() == config
    run.check_resume(config)
    with pytest.raises(RunError, match=r"data_config.frac_3d 0.5 \(the run's: 0.25\)"):
        run.check_resume(Run.config(tiny_model_config(), _train_config(),
                                    DataConfig(frac_3d=0.5, augment=True), "data", "default"))


@pytest.mark.parametrize("stored", [
    [], {"model": {}, "train": {}}, {"model": {}, "train": {}, "data": 3},
    {"model": {}, "train": {}, "data_config": 5, "data": "DIR"}, {"model": {}, "train": 1},
])
def test_a_config_json_that_training_does_not_write_is_named(stored, tmp_path):
    run = Run(str(tmp_path / "run"))
    run.write_config(stored)
    with pytest.raises(RunError, match="config.json: expected an object with model, train and "
                                       r"data_config \(objects\) and data \(a folder, or a "
                                       r"list of them\)"):
        run.read_config()


def test_more_epochs_continue_a_run_but_one_whose_cosine_schedule_has_ended(tmp_path):
    for schedule in ("exponential", "cosine"):
        run = Run(str(tmp_path / schedule))
        run.write_config(Run.config(tiny_model_config(),
                                    _train_config(epochs=1, lr_schedule=schedule), DATA_CONFIG,
                                    "data", "default"))
        longer = Run.config(tiny_model_config(), _train_config(epochs=3, lr_schedule=schedule),
                            DATA_CONFIG, "data", "default")
        if schedule == "cosine":
            with pytest.raises(RunError, match=r"train.epochs 3 \(the run's: 1\)"):
                run.check_resume(longer)
        else:
            run.check_resume(longer)


def test_a_run_with_the_example_cache_decodes_once_and_trains(synthetic_data, tmp_path,
                                                              capsys):
    rows = _train(tiny_model_config(), _train_config(), synthetic_data, str(tmp_path / "run"),
                  data_config=DataConfig(cache_examples=True), verbose=0)
    [(train_count, _)] = training.check_data(synthetic_data, 4, DATA_CONFIG)
    held = [line for line in capsys.readouterr().out.splitlines() if line.startswith("held")]
    assert len(held) == 1  # the first epoch decodes, the second reads the cache
    assert held[0].startswith(f"held {train_count.read} decoded examples in memory")
    assert [row["epoch"] for row in rows] == [0, 1]
    assert all(np.isfinite(row["loss"]) and np.isfinite(row["val_mpjpe_3d_cm"]) for row in rows)


def test_data_is_counted_once_and_checked_before_training(synthetic_data, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(synthetic_data, data)
    (data / "train" / "train-random.tfrecord").write_bytes(np.random.default_rng(0).bytes(5000))
    [(train_count, val_count)] = training.check_data(str(data), 4, DATA_CONFIG)
    assert train_count.damaged_shards == ("train-random.tfrecord",) and val_count.complete
    assert "damaged shards end early: train-random.tfrecord" in capsys.readouterr().out
    with pytest.raises(schema.DatasetError, match="train: not every declared record was read"):
        training.check_data(str(data), 4, DATA_CONFIG, strict=True)
    for shard in (data / "train").glob("train-0*"):  # only the damaged shard is left
        shard.unlink()
    with pytest.raises(schema.DatasetError, match="no readable 3D-labelled example, but "
                                                  "frac_3d 0.25 puts 1 in every batch of 4"):
        training.check_data(str(data), 4, DATA_CONFIG)


@pytest.mark.parametrize("flags, message", [
    (["--lr", "-1"], "argument --lr: learning_rate: expected a finite number > 0"),
    (["--lr", "nan"], "argument --lr: learning_rate"),
    (["--lambda", "-1"], "argument --lambda: lambda_2d: expected a finite number >= 0"),
    (["--lambda", "nan"], "argument --lambda: lambda_2d"),
    (["--lr-decay", "-1"], "argument --lr-decay: lr_decay_rate: expected a factor in (0, 1]"),
    (["--lr-decay", "1.5"], "argument --lr-decay"),
    (["--lr-schedule", "linear"],
     "argument --lr-schedule: lr_schedule: expected one of ('exponential', 'cosine')"),
    (["--warmup-steps", "-1"],
     "argument --warmup-steps: warmup_steps: expected an integer in [0, 2**31)"),
    (["--epochs", "0"], "argument --epochs: epochs: expected an integer in [1, 2**31)"),
    (["--epochs", "-1"], "argument --epochs"),
    (["--steps-per-epoch", "-1"], "argument --steps-per-epoch: steps_per_epoch"),
    (["--batch-size", "0"], "argument --batch-size: batch_size"),
    (["--frac-3d", "1.5"], "argument --frac-3d: frac_3d"),
    (["--frac-3d", "nan"], "argument --frac-3d: frac_3d: expected a fraction in [0, 1], got nan"),
    (["--point-buckets", "-1"], "argument --point-buckets: point_buckets: expected an integer"),
    (["--preset", "small", "--point-buckets", "257"],
     "argument --point-buckets: expected at most the small preset's max_points (256), got 257"),
    (["--seed", "-1"], "argument --seed: seed"),
    (["--synthetic-examples", "0"], "argument --synthetic-examples: expected an integer >= 1"),
    (["--data", "/nonexistent"], "argument --data: /nonexistent: no such folder"),
    (["--resume"], "argument --resume: needs --out"),
    (["--preset", "huge"], "argument --preset: invalid choice"),
])
def test_train_cli_names_a_bad_flag(flags, message, capsys):
    with pytest.raises(SystemExit) as done:
        train_cli.main(flags)
    assert done.value.code == 2
    assert message in capsys.readouterr().err.splitlines()[-1]


def test_train_cli_flags_take_the_config_defaults_and_one_seed():
    parser = train_cli.make_parser()
    _, *configs = train_cli.parse_args(parser, [])
    assert configs == [get_preset("paper"), TrainConfig(), DataConfig()]
    _, model_config, train_config, data_config = train_cli.parse_args(
        parser, ["--seed", "3", "--lambda", "0.5", "--augment", "--point-buckets", "0",
                 "--cache-examples", "--frac-3d", "0.5"])
    assert model_config == dataclasses.replace(get_preset("paper"), seed=3)
    assert train_config == TrainConfig(seed=3, lambda_2d=0.5)
    assert data_config == DataConfig(frac_3d=0.5, point_buckets=0, augment=True,
                                     cache_examples=True)


def test_train_cli_reports_data_and_generation_errors_in_one_line(tmp_path, capsys,
                                                                  monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "dataset.json").write_text("{not json")
    with pytest.raises(SystemExit) as done:
        train_cli.main(["--data", str(tmp_path / "data"), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.splitlines()
    assert done.value.code == 2 and len(err) == 1
    assert err[0].startswith("train.py: error: ") and "dataset.json: not valid JSON" in err[0]
    assert not (tmp_path / "run").exists()

    from hum3dil_tf.data import synthetic
    from hum3dil_tf.data.synthetic.generator import GenerationError

    def fail(*args, **kwargs):
        raise GenerationError("a synthetic worker process died: test")
    monkeypatch.setattr(synthetic, "generate_dataset", fail)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as done:
        train_cli.main(["--epochs", "1"])
    err = capsys.readouterr().err.splitlines()
    assert done.value.code == 2
    assert err == ["train.py: error: a synthetic worker process died: test"]


def test_train_step_fits_one_batch_from_the_mean_pose(synthetic_data):
    # Gradients reach every part: from the mean-pose prior, repeated train steps on one mixed
    # batch (2D and 3D labels) drive its loss well below the prior's (seen 0.50 -> 0.20 in 60
    # steps on generator version 2's data; its loss still falls after them).
    # train_on_batch returns the loss of the step's forward pass, before its update.
    keras.utils.set_random_seed(0)
    config = tiny_model_config()
    x, y = next(iter(pipeline.train_dataset(synthetic_data, "train", config, 8, frac_3d=0.5,
                                            seed=0)))
    model = build_model(config)
    model.set_pose_prior(statistics.mean_pose_box_m(synthetic_data, "train"))
    task = compile_for_training(model, _train_config(learning_rate=1e-2), 1)
    step_losses = [task.train_on_batch(x, y, return_dict=True)["loss"] for _ in range(60)]
    assert all(np.isfinite(step_losses))
    assert step_losses[-1] < 0.6 * step_losses[0], step_losses


def test_mirrored_strategy_on_two_logical_cpus(synthetic_data, tmp_path):
    # Logical devices must be set before TensorFlow starts, hence a new process.
    fields = dict(batch_size=4, epochs=1, steps_per_epoch=2, seed=1)
    [result] = train_process.train_in_processes(
        tmp_path, [{}], 2, fields, synthetic_data, str(tmp_path / "run"),
        strategy_name="mirrored")
    assert result["replicas"] == 2
    assert np.isfinite(result["history"][-1]["loss"])
    assert os.path.exists(tmp_path / "run" / "checkpoints" / "epoch-001.keras")


def _free_ports(count):
    sockets = [socket.socket() for _ in range(count)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def test_two_workers_resume_a_run_as_one_process_continues_it(synthetic_data, graph_run,
                                                              tmp_path):
    """strategy_name="multi_worker": two workers on 127.0.0.1 resume the run and train it as
    one process does on the same global batches (one of 4, 2 per worker, so one of them has
    no 3D-labelled example); the chief alone writes the run folder."""
    single, expected = graph_run
    run = _killed_before_last_checkpoint(single, tmp_path / "workers")
    workers = [f"127.0.0.1:{port}" for port in _free_ports(2)]
    environs = []
    for index in range(2):
        environs.append(dict(TMPDIR=str(tmp_path / f"tmp{index}"), CUDA_VISIBLE_DEVICES="",
                             TF_CONFIG=json.dumps({"cluster": {"worker": workers},
                                                   "task": {"type": "worker", "index": index}})))
        os.makedirs(environs[-1]["TMPDIR"])
    fields = dataclasses.asdict(_train_config())
    chief, other = (result["history"] for result in train_process.train_in_processes(
        tmp_path, environs, 0, fields, synthetic_data, run, resume=True,
        strategy_name="multi_worker", data_fields=dataclasses.asdict(DATA_CONFIG)))

    history = Run(run).read_history()
    assert [row["epoch"] for row in history] == [0, 1]
    for row, row_expected in zip(history, expected):
        assert row.keys() == row_expected.keys()
        for key in row:
            assert row[key] == pytest.approx(row_expected[key], rel=1e-5), key
    assert chief == other == history  # every worker logs the global batch's values
    # The chief rewrote the run folder; nothing of the other worker's is in it, and its
    # temporary folder is gone.
    assert json.loads(open(os.path.join(run, "config.json")).read())["strategy"] == \
        "multi_worker"
    assert sorted(os.listdir(run)) == sorted(os.listdir(single))
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["epoch-001.keras",
                                                                    "epoch-002.keras"]
    assert not [name for name in os.listdir(tmp_path / "tmp1") if "hum3dil-worker" in name]

    got = _weights(os.path.join(run, "checkpoints", "epoch-002.keras"))
    want = _weights(os.path.join(single, "checkpoints", "epoch-002.keras"))
    for a, b in zip(got, want):
        # Weights near zero (biases that barely moved) differ by the workers' float32
        # reduction order, ~1e-5; the history above matches to 1e-5 relative.
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=5e-5)


@pytest.mark.parametrize("tf_config, flags, message", [
    (None, ["--data", ".", "--out", "run"], "multi_worker reads its cluster from TF_CONFIG"),
    ('{"cluster": {}}', ["--out", "run"], "multi_worker needs --data and --out"),
    ('{"cluster": {}}', ["--data", "."], "multi_worker needs --data and --out"),
])
def test_multi_worker_flags_need_tf_config_data_and_out(tf_config, flags, message, monkeypatch,
                                                        capsys):
    monkeypatch.delenv("TF_CONFIG", raising=False)
    if tf_config:
        monkeypatch.setenv("TF_CONFIG", tf_config)
    with pytest.raises(SystemExit) as done:
        train_cli.parse_args(train_cli.make_parser(), ["--strategy", "multi_worker", *flags])
    assert done.value.code == 2
    assert f"argument --strategy: {message}" in capsys.readouterr().err


def test_cost_estimate_is_the_median_step_not_the_traces(monkeypatch, capsys):
    # Batch-end times (s): two slow steps of 9 s (a retrace, a pipeline still filling) among
    # steps of 1 s; the first step is left out.
    times = iter(np.cumsum([0, 1, 9, 1, 1, 1, 1, 1, 1, 1, 9]).tolist())
    monkeypatch.setattr(training.time, "perf_counter", lambda: next(times))
    estimate = training._CostEstimate(steps_to_go=7200, on_gpu=False)
    for batch in range(11):
        estimate.on_train_batch_end(batch)
    estimate.on_train_batch_end(11)  # measured once: perf_counter is not read again
    out = capsys.readouterr().out
    assert ("measured 1.00 training steps/s on this machine (median of 10 steps): 7200 steps "
            "to go = about 2.0 h") in out
    assert "no GPU here: `python train.py --preset small`" in out
