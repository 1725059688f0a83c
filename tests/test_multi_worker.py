"""train(strategy_name="multi_worker"): two worker processes on 127.0.0.1 resume a run and
train it as one process does on the same global batches; the chief alone writes the run
folder; train.py's checks of the flags."""

import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap

import keras
import numpy as np
import pytest

import train as train_cli
from conftest import tiny_model_config
from hum3dil_tf import training
from hum3dil_tf.config import TrainConfig
from hum3dil_tf.run import Run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The two workers' run: measured 3 to 7 minutes on 2 cores shared with other test runs.
TIMEOUT_S = 900
# One global batch of 4 (2 per worker, so one of them has no 3D-labelled example).
TRAIN_FIELDS = dict(batch_size=4, frac_3d=0.25, steps_per_epoch=3, learning_rate=1e-3, seed=7,
                    augment=True)
WORKER = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    from conftest import tiny_model_config
    from hum3dil_tf import training
    from hum3dil_tf.config import TrainConfig
    history = training.train(tiny_model_config(), TrainConfig(**{fields!r}, epochs={epochs}),
                             {data!r}, {run!r}, resume={resume}, strategy_name="multi_worker",
                             verbose=0)
    print("HISTORY", json.dumps(history))
""")


def _free_ports(count):
    sockets = [socket.socket() for _ in range(count)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def _launch_workers(data, run, epochs, resume, tmp_dir):
    """Runs train on two workers, each with its TMPDIR tmp_dir/tmp<index>, to their end or
    TIMEOUT_S; returns the history each returned."""
    workers = [f"127.0.0.1:{port}" for port in _free_ports(2)]
    script = WORKER.format(tests=os.path.join(REPO, "tests"), fields=TRAIN_FIELDS,
                           epochs=epochs, data=data, run=run, resume=resume)
    processes = []
    for index in range(2):
        env = dict(os.environ, TMPDIR=str(tmp_dir / f"tmp{index}"), CUDA_VISIBLE_DEVICES="",
                   TF_CONFIG=json.dumps({"cluster": {"worker": workers},
                                         "task": {"type": "worker", "index": index}}))
        os.makedirs(env["TMPDIR"], exist_ok=True)
        processes.append(subprocess.Popen(
            [sys.executable, "-c", script], cwd=REPO, env=env, text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    outputs = []
    try:
        for process in processes:
            outputs.append(process.communicate(timeout=TIMEOUT_S))
    finally:
        for process in processes:
            process.kill()
    for process, (_, err) in zip(processes, outputs):
        assert process.returncode == 0, err[-3000:]
    return [json.loads(out.split("HISTORY")[-1]) for out, _ in outputs]


def _weights(path):
    return [np.asarray(w) for w in keras.saving.load_model(str(path), compile=False).weights]


def test_two_workers_resume_a_run_as_one_process_continues_it(synthetic_data, tmp_path):
    single = tmp_path / "single"
    expected = training.train(tiny_model_config(), TrainConfig(**TRAIN_FIELDS, epochs=2),
                              synthetic_data, str(single), verbose=0)
    # The run as a kill after epoch 1 leaves it (history row of epoch 2, no checkpoint);
    # the workers resume it and train epoch 2.
    run = tmp_path / "workers"
    shutil.copytree(single, run)
    (run / "checkpoints" / "epoch-002.keras").unlink()
    chief, other = _launch_workers(synthetic_data, str(run), epochs=2, resume=True,
                                   tmp_dir=tmp_path)

    history = Run(str(run)).read_history()
    assert [row["epoch"] for row in history] == [0, 1]
    for row, row_expected in zip(history, expected):
        assert row.keys() == row_expected.keys()
        for key in row:
            assert row[key] == pytest.approx(row_expected[key], rel=1e-5), key
    assert chief == other == history  # every worker logs the global batch's values
    # The chief rewrote the run folder; nothing of the other worker's is in it, and its
    # temporary folder is gone.
    assert json.loads((run / "config.json").read_text())["strategy"] == "multi_worker"
    assert sorted(os.listdir(run)) == sorted(os.listdir(single))
    assert sorted(os.listdir(run / "checkpoints")) == ["epoch-001.keras", "epoch-002.keras"]
    assert not [name for name in os.listdir(tmp_path / "tmp1") if "hum3dil-worker" in name]

    got = _weights(run / "checkpoints" / "epoch-002.keras")
    want = _weights(single / "checkpoints" / "epoch-002.keras")
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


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
