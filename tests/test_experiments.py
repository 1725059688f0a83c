"""hum3dil_tf.experiments: one experiment end to end, the ablation and sweep CLIs (the heat-map
itself: tests/test_plots.py).

Training a model costs tens of seconds of graph tracing on a CPU, so one test trains and
evaluates a real (tiny) experiment, and the CLI tests replace run_experiment by a recorder
that checks what each variant or grid cell would train.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import matplotlib.image
import numpy as np
import pytest

from conftest import tiny_model_config
from hum3dil_tf import config as configs
from hum3dil_tf.experiments import __main__ as cli
from hum3dil_tf.experiments import ablations, experiment, report, sweep

BUDGET = ["--preset", "tiny", "--steps", "4", "--epochs", "2", "--batch-size", "4",
          "--lr", "1e-3"]


def test_run_experiment_trains_the_budget_evaluates_and_reads_back(synthetic_data, tmp_path):
    model_config = tiny_model_config()
    train_config = configs.TrainConfig(batch_size=4, epochs=1, steps_per_epoch=2,
                                       learning_rate=1e-3)
    data_config = configs.DataConfig()
    run = str(tmp_path / "run")
    record = experiment.run_experiment(model_config, train_config, data_config, synthetic_data,
                                       run, verbose=0)

    assert record["train"]["steps_per_epoch"] == 2 and record["model"]["embed_dim"] == 16
    assert record["data_config"] == data_config.to_dict()
    assert record["params"] > 0 and record["train_seconds"] > 0
    for split in experiment.SPLITS:
        assert record[split]["num_examples"] > 0
        assert np.isfinite(record[split]["mpjpe_3d_cm"]) and record[split]["mpjpe_3d_cm"] > 0
        assert np.isfinite(record[split]["mpjpe_2d_px"])
    with open(os.path.join(run, experiment.RECORD_FILE)) as f:
        assert json.load(f) == record

    checkpoint = os.path.join(run, "checkpoints", "epoch-001.keras")
    written = os.path.getmtime(checkpoint)
    assert experiment.run_experiment(model_config, train_config, data_config, synthetic_data,
                                     run) == record
    assert os.path.getmtime(checkpoint) == written  # read back, not trained again
    with pytest.raises(FileExistsError, match="other configs"):
        experiment.run_experiment(model_config, dataclasses.replace(train_config, seed=1),
                                  data_config, synthetic_data, run)
    # A record written before DataConfig (its fields in "train") and, older still, before
    # cache_examples reads back as this version's, cache_examples its default (off).
    older = {key: value for key, value in record.items() if key != "data_config"}
    older["train"] = {**record["train"], **{k: v for k, v in record["data_config"].items()
                                            if k != "cache_examples"}}
    with open(os.path.join(run, experiment.RECORD_FILE), "w") as f:
        json.dump(older, f)
    assert experiment.run_experiment(model_config, train_config, data_config, synthetic_data,
                                     run) == record
    for other in (configs.DataConfig(cache_examples=True), configs.DataConfig(frac_3d=0.5)):
        with pytest.raises(FileExistsError, match="other configs"):
            experiment.run_experiment(model_config, train_config, other, synthetic_data, run)


@pytest.mark.skipif(experiment.max_jobs() < 2, reason="needs 2 CPUs and Linux to pin to")
def test_experiments_side_by_side_train_on_one_cpu_each_in_order(synthetic_data, tmp_path):
    model_config = tiny_model_config()
    train_config = configs.TrainConfig(batch_size=4, epochs=1, steps_per_epoch=2,
                                       learning_rate=1e-3)
    data_config = configs.DataConfig()
    runs = [(model_config, dataclasses.replace(train_config, seed=seed), data_config,
             str(tmp_path / name)) for seed, name in ((3, "a"), (4, "b"))]
    records = list(experiment.run_experiments(runs, synthetic_data, jobs=2))

    assert [record["train"]["seed"] for record in records] == [3, 4]
    assert [record["train_cpus"] for record in records] == [1, 1]
    assert "on 1 of the machine's" in report.train_cpus(records)
    for record in records:
        assert np.isfinite(record["val"]["mpjpe_3d_cm"]) and record["params"] > 0
    assert list(experiment.run_experiments(runs, synthetic_data, jobs=1)) == records  # read back
    clash = [runs[0], (model_config, train_config, data_config, runs[1][3])]  # seed 0 into b's
    with pytest.raises(FileExistsError, match="other configs"):
        list(experiment.run_experiments(clash, synthetic_data, jobs=2))


def test_experiments_that_cannot_train_are_refused_before_any_trains(tmp_path):
    runs = [(tiny_model_config(), configs.TrainConfig(), configs.DataConfig(), str(tmp_path / "a")),
            (tiny_model_config(), configs.TrainConfig(lambda_2d=0.0),
             configs.DataConfig(frac_3d=0.0), str(tmp_path / "b"))]
    with pytest.raises(ValueError, match=r"^lambda_2d: expected > 0 with frac_3d 0.* \(in .*b\)"):
        next(experiment.run_experiments(runs, "no-data"))
    assert not os.listdir(tmp_path)


@pytest.fixture
def recorded(monkeypatch):
    """Replaces training by a recorder: cell i gets MPJPE 3D = i + 1 cm, 2D = 10 (i + 1) px."""
    monkeypatch.setitem(configs.PRESETS, "tiny", tiny_model_config())
    calls = []

    def run_experiment(model_config, train_config, data_config, data_dir, run_dir, verbose=2):
        calls.append({"model": model_config, "train": train_config, "data": data_config,
                      "run": run_dir})
        error = float(len(calls))
        metrics = {"mpjpe_3d_cm": error, "mpjpe_2d_px": 10 * error, "pem_3d_cm": None,
                   "oks_ap_3d": None, "num_examples": 8}
        return {"model": dataclasses.asdict(model_config),
                "train": dataclasses.asdict(train_config),
                "data_config": dataclasses.asdict(data_config), "data": data_dir,
                "params": 100 * len(calls), "train_seconds": 2.0, "val": metrics,
                "test": dict(metrics, mpjpe_3d_cm=error + 0.5)}

    monkeypatch.setattr(experiment, "run_experiment", run_experiment)
    monkeypatch.setattr(ablations, "mean_pose_record", lambda config, data: {
        split: {"mpjpe_3d_cm": 20.0, "mpjpe_2d_px": 30.0} for split in experiment.SPLITS})
    return calls


def _table_rows(md_path):
    """The cells of each row of the Markdown tables in md_path (separator lines left out)."""
    with open(md_path) as f:
        return [[cell.strip() for cell in line.split("|")[1:-1]]
                for line in f if line.startswith("| ")]


def test_ablations_cli_trains_the_chosen_variants_under_one_budget(recorded, synthetic_data,
                                                                   tmp_path):
    out, runs = tmp_path / "out", tmp_path / "runs"
    cli.main(["ablations", *BUDGET, "--data", synthetic_data, "--variants", "full,no_rgb",
              "--out", str(out), "--runs", str(runs)])

    no_rgb, full = recorded  # Table 3's order, whatever the order of --variants
    assert [no_rgb["run"], full["run"]] == [str(runs / "no_rgb"), str(runs / "full")]
    assert no_rgb["model"] == dataclasses.replace(full["model"], use_rgb=False)
    assert no_rgb["train"] == full["train"] and no_rgb["data"] == full["data"]
    assert (full["train"].epochs, full["train"].steps_per_epoch) == (2, 2)
    assert (full["train"].batch_size, full["train"].learning_rate) == (4, 1e-3)
    assert _table_rows(out / "ablations.md")[1:] == [
        ["w/o RGB", "8.06", "11.41", "1.00", "10.00", "1.50", "10.00", "100", "2"],
        ["full", "6.72", "8.33", "2.00", "20.00", "2.50", "20.00", "200", "2"],
        ["mean training pose (reference)", "", "", "20.00", "30.00", "20.00", "30.00", "0", ""]]
    with open(out / "ablations.json") as f:
        assert [row["variant"] for row in json.load(f)["rows"]] == ["no_rgb", "full"]
    with open(out / "ablations.md") as f:
        assert "on an unrecorded number of the machine's" in f.read()  # no train_cpus


def test_ablations_draw_the_val_curve_of_every_variant(recorded, synthetic_data, tmp_path):
    runs = tmp_path / "runs"
    for name, errors in (("full", (9.0, 7.0)), ("no_rgb", (10.0, 8.5))):
        (runs / name).mkdir(parents=True)
        rows = "".join(f"{epoch},{error}\n" for epoch, error in enumerate(errors))
        (runs / name / "history.csv").write_text("epoch,val_mpjpe_3d_cm\n" + rows)
    cli.main(["ablations", *BUDGET, "--data", synthetic_data, "--variants", "full,no_rgb",
              "--out", str(tmp_path / "out"), "--runs", str(runs)])
    with open(tmp_path / "out" / "ablations.json") as f:
        curves = {row["variant"]: row["val_curve"] for row in json.load(f)["rows"]}
    # BUDGET: 2 epochs of 2 steps, so the points are after steps 2 and 4.
    assert curves == {"no_rgb": [[2, 10.0], [4, 8.5]], "full": [[2, 9.0], [4, 7.0]]}
    assert "![val MPJPE 3D of every variant](ablations_curves.png)" in \
        (tmp_path / "out" / "ablations.md").read_text()
    assert matplotlib.image.imread(tmp_path / "out" / "ablations_curves.png").shape[1] > 100


def test_ablations_change_only_their_row_of_table_3(recorded, synthetic_data, tmp_path):
    cli.main(["ablations", *BUDGET, "--data", synthetic_data, "--out", str(tmp_path)])
    by_run = {os.path.basename(call["run"]): call for call in recorded}
    assert list(by_run) == list(ablations.VARIANTS)
    full = by_run["full"]
    assert by_run["lambda0"]["train"] == dataclasses.replace(full["train"], lambda_2d=0.0)
    assert full["train"].lambda_2d == 0.01
    assert all(call["data"] == full["data"] for call in recorded)
    expected = {"pointnet": {"backbone": "pointnet"}, "pointnet2": {"backbone": "pointnet++"},
                "no_rgb": {"use_rgb": False}, "no_depth": {"use_depth": False},
                "no_rff": {"use_rff": False}, "lambda0": {}}
    for name, changes in expected.items():
        assert by_run[name]["model"] == dataclasses.replace(full["model"], **changes), name


def test_sweep_cli_writes_the_grid_table_and_heatmap(recorded, synthetic_data, tmp_path):
    cli.main(["sweep", *BUDGET, "--data", synthetic_data, "--lambdas", "0", "0.1",
              "--fracs-3d", "0.5", "--out", str(tmp_path)])

    assert [(c["train"].lambda_2d, c["data"].frac_3d) for c in recorded] == [(0, 0.5), (0.1, 0.5)]
    assert recorded[0]["model"] == recorded[1]["model"]
    assert recorded[0]["train"] == dataclasses.replace(recorded[1]["train"], lambda_2d=0.0)
    assert recorded[0]["data"] == recorded[1]["data"]
    rows = _table_rows(tmp_path / "sweep.md")
    assert rows[:3] == [["λ \\ 3D fraction", "0.5"], ["0", "1.00"], ["0.1", "2.00"]]
    assert [row[:3] for row in rows[4:]] == [["0", "0.5", "1.00"], ["0.1", "0.5", "2.00"]]
    with open(tmp_path / "sweep.json") as f:
        assert [[c["val"]["mpjpe_3d_cm"] for c in row] for row in json.load(f)["cells"]] == \
            [[1.0], [2.0]]
    image = matplotlib.image.imread(tmp_path / "sweep.png")
    assert image.ndim == 3 and min(image.shape[:2]) > 100


def test_minutes_per_variant_become_one_step_count(recorded, synthetic_data, tmp_path,
                                                   monkeypatch):
    monkeypatch.setattr(experiment, "seconds_per_step", lambda *args: 0.7)
    cli.main(["ablations", "--preset", "tiny", "--minutes-per-variant", "1", "--epochs", "4",
              "--data", synthetic_data, "--variants", "full,pointnet", "--out", str(tmp_path)])
    # 60 s / 0.7 s = 85 steps, rounded down to a multiple of the 4 epochs.
    assert [(c["train"].epochs, c["train"].steps_per_epoch) for c in recorded] == [(4, 21)] * 2


def test_set_overrides_model_config_fields_of_every_variant(recorded, synthetic_data, tmp_path):
    cli.main(["ablations", *BUDGET, "--data", synthetic_data, "--variants", "full,no_rgb",
              "--set", "fourier_sigma=10", "--set", "use_depth=false", "--out", str(tmp_path)])
    no_rgb, full = recorded
    assert (full["model"].fourier_sigma, full["model"].use_depth) == (10.0, False)
    assert no_rgb["model"] == dataclasses.replace(full["model"], use_rgb=False)


_LONG_JOBS = """
import json, sys
from hum3dil_tf import config as configs
from hum3dil_tf.experiments import experiment
if __name__ == "__main__":
    model = configs.ModelConfig.from_dict(json.loads(sys.argv[3]))
    train = configs.TrainConfig(batch_size=4, epochs=1, steps_per_epoch=100_000)
    data = configs.DataConfig()
    runs = [(model, train, data, sys.argv[2] + "/a"), (model, train, data, sys.argv[2] + "/b")]
    list(experiment.run_experiments(runs, sys.argv[1], jobs=2))
"""


def _state_and_parent(pid):
    """(state letter, parent pid) of a process from /proc, or None when there is none."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state, ppid = f.read().rpartition(")")[2].split()[:2]
    except (OSError, ValueError):  # not a process, or it ended meanwhile
        return None
    return state, int(ppid)


def _alive(pid):
    """The process exists and is not a zombie."""
    found = _state_and_parent(pid)
    return found is not None and found[0] != "Z"


def _workers_of(parent_pid):
    """pids of the live multiprocessing workers whose parent is parent_pid."""
    pids = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                spawned = b"spawn_main" in f.read()
        except OSError:
            continue
        state, ppid = _state_and_parent(entry) or ("Z", None)  # None: it ended meanwhile
        if spawned and ppid == parent_pid and state != "Z":
            pids.append(int(entry))
    return pids


@pytest.mark.skipif(experiment.max_jobs() < 2, reason="needs 2 CPUs and Linux to pin to")
def test_side_by_side_experiments_end_when_their_command_is_killed(synthetic_data, tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", _LONG_JOBS, synthetic_data,
                               str(tmp_path), json.dumps(tiny_model_config().to_dict())])
    workers, deadline = [], time.monotonic() + 180
    try:
        while time.monotonic() < deadline and not (
                len(workers) == 2 and all(os.path.exists(tmp_path / name / "config.json")
                                          for name in "ab")):
            assert parent.poll() is None, "the command ended before its workers trained"
            workers = _workers_of(parent.pid)
            time.sleep(0.5)
        assert len(workers) == 2, "the two workers never started training"
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(map(_alive, workers)):
            time.sleep(0.5)
        assert not any(map(_alive, workers)), "a worker kept training after its command died"
    finally:
        parent.kill()
        for pid in filter(_alive, workers):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(experiment.max_jobs() < 2, reason="--jobs 2 needs 2 CPUs and Linux")
def test_jobs_reach_the_experiments(recorded, synthetic_data, tmp_path, monkeypatch):
    jobs = []

    def run_experiments(experiments, data_dir, jobs_at_once, verbose):
        jobs.append(jobs_at_once)
        return experiment.run_experiments(experiments, data_dir, 1, verbose)

    monkeypatch.setattr(ablations, "run_experiments", run_experiments)
    monkeypatch.setattr(sweep, "run_experiments", run_experiments)
    cli.main(["ablations", *BUDGET, "--data", synthetic_data, "--variants", "full", "--jobs",
              "2", "--out", str(tmp_path / "a")])
    cli.main(["sweep", *BUDGET, "--data", synthetic_data, "--lambdas", "0", "--fracs-3d", "0.5",
              "--out", str(tmp_path / "s")])
    assert jobs == [2, 1] and len(recorded) == 2


@pytest.mark.parametrize("argv, message", [
    (["ablations", "--steps", "3", "--epochs", "2"], "multiple of --epochs"),
    (["ablations", "--variants", "full,bogus"], "comma-separated subset"),
    (["ablations", "--steps", "2", "--minutes-per-variant", "1"], "not allowed with"),
    (["sweep", "--fracs-3d", "1.5"], "fraction in"),
    (["sweep", "--lambdas", "-1"], ">= 0"),
    (["ablations", "--set", "fourier_sigmaa=1"], "FIELD one of"),
    (["ablations", "--set", "fourier_sigma=x"], "fourier_sigma: expected a float"),
    (["ablations", "--set", "use_rgb=yes"], "use_rgb: expected true or false"),
    (["ablations", "--set", "seed=3"], "set it with --seed"),
    (["ablations", "--jobs", "0"], "integer >= 1"),
    (["sweep", "--jobs", "1000"], "--jobs: expected 1 to"),
    (["sweep", "--lambdas", "0", "0.1", "--fracs-3d", "0", "0.5"],
     "argument --lambdas 0 with --fracs-3d 0: lambda_2d: expected > 0 with frac_3d 0"),
    (["ablations", "--frac-3d", "0", "--variants", "full,lambda0"],
     "argument --variants lambda0 with --frac-3d 0: lambda_2d: expected > 0 with frac_3d 0"),
    (["ablations", "--batch-size", "2", "--frac-3d", "0.1"],
     "argument --frac-3d: frac_3d: expected at least 1 3D-labelled example"),
    (["sweep", "--batch-size", "2", "--fracs-3d", "0.5", "0.1"],
     "argument --lambdas 0 with --fracs-3d 0.1: frac_3d: expected at least 1 3D-labelled"),
])
def test_bad_arguments_name_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit):
        cli.parse_args(argv)
    assert message in capsys.readouterr().err


def test_missing_dataset_is_a_message_not_a_traceback(tmp_path):
    with pytest.raises(SystemExit, match="experiments: .*dataset.json"):
        cli.main(["ablations", "--data", str(tmp_path / "none"), "--out", str(tmp_path)])
