"""The run folder under misuse: a lock while a process trains in it, temporaries of live
writers kept, a resume that deletes nothing it cannot rebuild (a missing or damaged
history.csv, fewer epochs), integer columns kept as integers, an --out that cannot be
written refused before anything runs."""

import errno
import multiprocessing
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import pytest

import train as train_cli
from conftest import steps_run_eagerly, tiny_model_config
from hum3dil_tf import training
from hum3dil_tf.data import default_data
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.run import Run, RunError

TRAIN_FIELDS = dict(batch_size=4, epochs=2, steps_per_epoch=1, learning_rate=1e-3,
                    seed=5)
# CLI flags of a run that would take seconds, should a check let it through.
SHORT_RUN = ["--preset", "small", "--epochs", "1", "--steps-per-epoch", "1", "--batch-size", "4"]


@pytest.fixture(scope="module", autouse=True)
def eager_module():
    """This module's runs step eagerly: what is tested is what they write and read back."""
    with steps_run_eagerly():
        yield


def _train(data, run, resume=False, **overrides):
    return training.train(tiny_model_config(), TrainConfig(**{**TRAIN_FIELDS, **overrides}),
                          data, str(run), resume=resume, verbose=0)


@pytest.fixture(scope="module")
def finished(synthetic_data, tmp_path_factory):
    """A finished run of TRAIN_FIELDS (two epochs)."""
    path = tmp_path_factory.mktemp("finished") / "run"
    _train(synthetic_data, path)
    return Run(str(path))


def _copy(run, tmp_path):
    shutil.copytree(run.path, tmp_path / "run")
    return Run(str(tmp_path / "run"))


def _files(run):
    """{path relative to the run: bytes} of every file of the run but logs/."""
    found = {}
    for folder, folders, names in os.walk(run.path):
        folders[:] = [name for name in folders if name != "logs"]
        for name in names:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                found[os.path.relpath(path, run.path)] = f.read()
    return found


def _cli_error(argv, capsys):
    """The one line train.py ends with, which must exit with status 2."""
    with pytest.raises(SystemExit) as done:
        train_cli.main(argv)
    err = capsys.readouterr().err.splitlines()
    assert done.value.code == 2 and len(err) == 1, err
    assert err[0].startswith("train.py: error: ")
    return err[0]


def _hold_lock(path, ready):
    with Run(path).lock():
        ready.set()
        signal.pause()


def test_a_run_folder_in_use_is_refused_and_a_killed_holder_does_not_block(
        synthetic_data, tmp_path, capsys):
    run = Run(str(tmp_path / "run"))
    with run.lock():
        error = _cli_error(["--data", synthetic_data, "--out", run.path, *SHORT_RUN], capsys)
        assert run.path in error and f"pid {os.getpid()}" in error
        with pytest.raises(RunError, match=f"pid {os.getpid()}"):
            _train(synthetic_data, run.path)
    assert not run.exists()

    context = multiprocessing.get_context("fork")  # the child only takes the lock
    ready = context.Event()
    holder = context.Process(target=_hold_lock, args=(run.path, ready))
    holder.start()
    try:
        assert ready.wait(60)
        with pytest.raises(RunError, match=f"pid {holder.pid}"):
            _train(synthetic_data, run.path)
    finally:
        os.kill(holder.pid, signal.SIGKILL)  # as kill -9
        holder.join()
    with run.lock():  # the kernel let go of the killed holder's lock
        with open(run.lock_path) as f:
            assert f.read() == f"{os.getpid()}\n"


def test_temporaries_of_a_live_writer_are_kept(finished, tmp_path):
    run = _copy(finished, tmp_path)
    dead = _a_dead_pid()
    live = [f".history.tmp-{os.getpid()}.csv", f"checkpoints/.epoch-003.tmp-{os.getpid()}.keras"]
    stale = [f".best.tmp-{dead}.keras", f"checkpoints/.epoch-002.tmp-{dead}.keras"]
    for name in live + stale:
        (tmp_path / "run" / name).write_bytes(b"half")
    run.remove_temporaries()
    assert [os.path.exists(os.path.join(run.path, name)) for name in live + stale] == \
        [True, True, False, False]


def _a_dead_pid():
    """The pid of a process that has ended (and been waited for)."""
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def test_resume_without_the_history_of_its_checkpoints_deletes_nothing(finished, synthetic_data,
                                                                       tmp_path):
    run = _copy(finished, tmp_path)
    os.remove(run.history_path)
    before = _files(run)
    with pytest.raises(RunError, match=r"history\.csv: no such file.*epoch-002\.keras"):
        _train(synthetic_data, run.path, resume=True)
    assert _files(run) == before  # best.keras and every checkpoint kept

    with open(finished.history_path) as f:
        header, first, _ = f.read().splitlines()
    with open(run.history_path, "w") as f:
        f.write(f"{header}\n{first}\n")  # epoch 0's row only, but two checkpoints
    before = _files(run)
    with pytest.raises(RunError, match=r"history\.csv: 1 row.*epoch-002\.keras needs 2"):
        _train(synthetic_data, run.path, resume=True)
    assert _files(run) == before


def test_resume_refuses_fewer_epochs_than_the_run_has(finished, synthetic_data, tmp_path):
    run = _copy(finished, tmp_path)
    before = _files(run)
    with pytest.raises(RunError, match=r"train\.epochs 1 \(the run's: 2; --resume adds epochs"):
        _train(synthetic_data, run.path, resume=True, epochs=1)
    assert _files(run) == before


def test_a_resumed_history_keeps_its_integer_columns_integers(finished, synthetic_data,
                                                              tmp_path):
    run = _copy(finished, tmp_path)
    os.remove(run.checkpoint_path(2))  # killed before epoch 2's checkpoint: resume at epoch 1
    _train(synthetic_data, run.path, resume=True)
    with open(finished.history_path) as f:
        uninterrupted = f.read().splitlines()
    with open(run.history_path) as f:
        resumed = f.read().splitlines()
    assert resumed[:2] == uninterrupted[:2]  # the kept row, byte for byte
    integers = [name for name in resumed[0].split(",") if name == "epoch" or "_records_" in name]
    assert len(integers) == 5
    for row in run.read_history():
        assert all(type(row[name]) is int for name in integers), row
        assert type(row["loss"]) is float
    assert [line.split(",")[0] for line in resumed[1:]] == ["0", "1"]


@pytest.mark.parametrize("damage, message", [
    (lambda cells: cells[:2] + ["x"] + cells[3:], r"line 3: \w+ 'x' is not a number"),
    (lambda cells: cells + ["7"], r"line 3: \d+ cells, its header has \d+"),
    (lambda cells: cells[:3], r"line 3: \d+ cells, its header has \d+"),
    (lambda cells: ["5"] + cells[1:], r"line 3: epoch 5, expected 1"),
    (lambda cells: ["1.5"] + cells[1:], r"line 3: epoch 1.5, expected 1"),
])
def test_a_garbage_row_of_history_csv_is_named(finished, synthetic_data, tmp_path, damage,
                                               message):
    run = _copy(finished, tmp_path)
    with open(run.history_path) as f:
        header, first, second = f.read().splitlines()
    with open(run.history_path, "w") as f:
        f.write("\n".join([header, first, ",".join(damage(second.split(",")))]) + "\n")
    before = _files(run)
    with pytest.raises(RunError, match=f"history.csv: {message}"):
        _train(synthetic_data, run.path, resume=True)
    assert _files(run) == before


def test_a_history_csv_that_is_not_text_is_named(tmp_path):
    run = Run(str(tmp_path))
    with open(run.history_path, "wb") as f:
        f.write(b"epoch,loss\n\xff\xfe\x00,1\n")
    with pytest.raises(RunError, match="history.csv: not a CSV file"):
        run.read_history()


def test_an_out_that_cannot_be_written_is_refused_before_anything_runs(
        synthetic_data, tmp_path, capsys, monkeypatch):
    def no_data(*args, **kwargs):
        raise AssertionError("the default dataset was made before --out was checked")
    monkeypatch.setattr(default_data, "ensure_default_data", no_data)
    (tmp_path / "somefile").write_text("")
    error = _cli_error(["--out", str(tmp_path / "somefile" / "run"), *SHORT_RUN], capsys)
    assert "--out" in error and "somefile is not a folder" in error
    with pytest.raises(SystemExit) as done:  # argparse: its usage, then the one error line
        train_cli.main(["--out", "", *SHORT_RUN])
    assert done.value.code == 2 and capsys.readouterr().err.splitlines()[-1] == (
        "train.py: error: argument --out: expected the path of a folder, got an empty string")

    read_only = tmp_path / "read-only"
    read_only.mkdir()
    read_only.chmod(0o555)
    if os.geteuid() == 0:  # root writes there anyway: the filesystem refuses as for others
        temporary_file = tempfile.TemporaryFile

        def refuse(*args, dir=None, **kwargs):
            if dir and os.path.abspath(dir).startswith(str(read_only)):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS))
            return temporary_file(*args, dir=dir, **kwargs)
        monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    for out in (read_only, read_only / "new" / "run"):
        error = _cli_error(["--out", str(out), *SHORT_RUN], capsys)
        assert f"--out {out}" in error and "cannot write" in error
    assert os.listdir(read_only) == []


def test_the_default_dataset_appears_whole_or_not_at_all(tmp_path, monkeypatch):
    from hum3dil_tf.data import synthetic

    def stopped(out_dir, num_examples, seed):
        (Path(out_dir) / "train").mkdir()
        (Path(out_dir) / "train" / "train-00000-of-00002.tfrecord").write_bytes(b"half")
        raise KeyboardInterrupt

    def whole(out_dir, num_examples, seed):
        (Path(out_dir) / "dataset.json").write_text(f'{{"seed": {seed}}}')

    data_dir = tmp_path / "data" / "synthetic"
    monkeypatch.setattr(synthetic, "generate_dataset", stopped)
    with pytest.raises(KeyboardInterrupt):
        default_data.ensure_default_data(str(data_dir), 4, seed=3)
    assert os.listdir(tmp_path / "data") == []  # neither a half dataset nor its temporary
    monkeypatch.setattr(synthetic, "generate_dataset", whole)
    assert default_data.ensure_default_data(str(data_dir), 4, seed=3) == str(data_dir)
    assert (data_dir / "dataset.json").read_text() == '{"seed": 3}'
    assert os.listdir(tmp_path / "data") == ["synthetic"]
    # A folder left by an older, stopped generation is named, not mixed into a new dataset.
    (data_dir / "dataset.json").unlink()
    (data_dir / "train").mkdir()
    with pytest.raises(FileExistsError, match="holds files but no dataset.json"):
        default_data.ensure_default_data(str(data_dir), 4, seed=3)
