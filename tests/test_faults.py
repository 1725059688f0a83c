"""Fault injection: training killed (SIGKILL) at each point where it writes a file of its run,
then resumed, ends with the same weights, history and best model as an uninterrupted run.

The kills are real: a new process (tests/fault_killer.py) trains a tiny config with
os.replace wrapped so that the process kills itself when it publishes a given file, either
just before the rename (the temporary half-written, as by a kill mid-write) or just after it.
One run goes through every write point: its first try fails a write (a file size limit, as
`ulimit -f`), each resume is killed at the next point, and the last resume completes it.
After each fault every file under its final name must be whole. Also: the half-written
checkpoint and best.keras that older versions, which wrote in place, left.

Every run here, in-process and killed, runs its train and test steps eagerly
(tf.config.run_functions_eagerly): what is tested is the run folder's writes, and tracing the
steps again in each of the nine processes would be most of the test's time.
"""

import os
import shutil
import signal

import keras
import numpy as np
import pytest

import fault_killer
import train_process
from conftest import steps_run_eagerly, tiny_model_config
from hum3dil_tf import training
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.run import Run, RunError, load_model

TRAIN_FIELDS = dict(batch_size=4, epochs=2, steps_per_epoch=2, learning_rate=1e-3,
                    seed=5)


@pytest.fixture(scope="module", autouse=True)
def eager_module():
    """This module's in-process runs step eagerly, as its subprocesses (module docstring)."""
    with steps_run_eagerly():
        yield


def _train(data, run, resume=False):
    return training.train(tiny_model_config(), TrainConfig(**TRAIN_FIELDS), data, str(run),
                          resume=resume, verbose=0)


def _weights(path):
    return [np.asarray(w) for w in keras.saving.load_model(path).weights]


@pytest.fixture(scope="module")
def uninterrupted(synthetic_data, tmp_path_factory):
    run = tmp_path_factory.mktemp("uninterrupted") / "run"
    _train(synthetic_data, run)
    return Run(str(run))


def _assert_whole(run):
    """Every file of the run under its final name is complete: config.json parses, history
    rows are consecutive epochs with every column, models load."""
    if os.path.exists(run.config_path):
        run.read_config()
    history = run.read_history()
    assert [row["epoch"] for row in history] == list(range(len(history)))
    assert all(len(row) == len(history[0]) for row in history)
    for _, path in run.checkpoints():
        load_model(path)
    if os.path.exists(run.best_path):
        load_model(run.best_path)


def _assert_same(run, uninterrupted):
    """The same history, checkpoints and best model as the uninterrupted run, and no
    temporaries."""
    assert run.read_history() == uninterrupted.read_history()
    assert [e for e, _ in run.checkpoints()] == [e for e, _ in uninterrupted.checkpoints()]
    for path in (run.checkpoint_path(TRAIN_FIELDS["epochs"]), run.best_path):
        expected = os.path.join(uninterrupted.path, os.path.relpath(path, run.path))
        for a, b in zip(_weights(path), _weights(expected)):
            np.testing.assert_array_equal(a, b)  # bit-identical
    assert os.path.exists(run.learning_curve_path)
    leftovers = [name for folder in (run.path, run.checkpoint_dir)
                 for name in os.listdir(folder) if ".tmp-" in name]
    assert not leftovers


def _train_in_subprocess(data, run, target="", when="", resume=False, limit_bytes=0):
    """Trains (or resumes) run in a new process (fault_killer.train_until_killed) that kills
    itself at the first publication of the file named target (when: "before" or "after" its
    rename), under a file size limit when limit_bytes; returns (exit code, its stderr and
    stdout). A process killed by signal N exits with -N."""
    log_path = f"{run}.log"
    process = train_process.start(fault_killer.train_until_killed, target, when, data, run,
                                  resume, limit_bytes, TRAIN_FIELDS, log_path)
    train_process.wait([process], 600, f"training killed at {target} ({when})")
    with open(log_path) as log:
        return process.exitcode, log.read()


# Each resume is killed at the next point; the comment says what the kill leaves.
KILL_POINTS = [
    ("history.csv", "before"),         # the first row half-written: no history, no checkpoint
    ("epoch-001.keras", "before"),     # a row but no checkpoint: resume from the start
    ("epoch-001.keras", "after"),      # a checkpoint, best.keras not yet set
    ("best.keras", "before"),          # killed setting best.keras on resume
    ("history.csv", "after"),          # epoch 2's row, not its checkpoint
    ("epoch-002.keras", "before"),     # the last checkpoint half-written
    ("learning_curve.png", "before"),  # every epoch done
]


def test_a_run_killed_at_every_write_resumes_to_the_uninterrupted_files(
        synthetic_data, uninterrupted, tmp_path):
    run = Run(str(tmp_path / "run"))
    limit = os.path.getsize(uninterrupted.best_path) // 2  # a checkpoint does not fit
    exit_code, log = _train_in_subprocess(synthetic_data, run.path, limit_bytes=limit)
    assert exit_code == 1
    assert "epoch-001.keras: cannot write it ([Errno 27] File too large)" in log
    assert not os.listdir(run.checkpoint_dir)  # no checkpoint, no temporary
    _assert_whole(run)
    for target, when in KILL_POINTS:
        exit_code, log = _train_in_subprocess(synthetic_data, run.path, target, when,
                                              resume=True)
        assert exit_code == -signal.SIGKILL, (target, when, log[-3000:])
        _assert_whole(run)
    _train(synthetic_data, run.path, resume=True)
    _assert_same(run, uninterrupted)


def test_killed_writing_config_json_leaves_no_run(synthetic_data, tmp_path):
    run = Run(str(tmp_path / "run"))
    exit_code, log = _train_in_subprocess(synthetic_data, run.path, "config.json", "before")
    assert exit_code == -signal.SIGKILL, log[-3000:]
    assert not run.exists() and not run.checkpoints()
    with pytest.raises(RunError, match="not a training run folder"):
        _train(synthetic_data, run.path, resume=True)


def test_half_written_files_of_in_place_writes_are_reported_and_recovered(
        synthetic_data, uninterrupted, tmp_path, capsys):
    run = Run(str(tmp_path / "run"))
    shutil.copytree(uninterrupted.path, run.path)
    last = run.checkpoint_path(TRAIN_FIELDS["epochs"])
    for path in (last, run.best_path):  # as a kill during an in-place write left them
        os.truncate(path, 2031)
    _train(synthetic_data, run.path, resume=True)
    assert f"{last}: cannot load it as a .keras model saved by training" in \
        capsys.readouterr().out
    _assert_same(run, uninterrupted)
