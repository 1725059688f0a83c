"""Training in a new process forked from a fork server that has imported TensorFlow and the
package once (a fresh interpreter per process spent most of a test's time importing them):
for the tests of what must run before TensorFlow starts (logical devices, a cluster) and of
processes killed mid-run (tests/fault_killer.py)."""

import json
import multiprocessing
import os
import tempfile

import pytest

PRELOAD = ["hum3dil_tf.training", "conftest", "train_process", "fault_killer"]


def start(target, *args):
    """A started process running target(*args), forked from the fork server."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)  # when this process starts the server
    process = context.Process(target=target, args=args)
    process.start()
    return process


def wait(processes, timeout_s, what):
    """Waits for every process (timeout_s each); when one is still running then, kills them
    all and fails the test naming `what`. The exit codes are the caller's to check."""
    for process in processes:
        process.join(timeout=timeout_s)
    if any(process.exitcode is None for process in processes):
        for process in processes:
            process.kill()
            process.join()
        pytest.fail(f"{what} ran over {timeout_s} s")


def log_to(log_path):
    """This process's stdout and stderr (file descriptors 1 and 2) go to log_path."""
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(log, 1)
    os.dup2(log, 2)


def train(log_path, result_path, environ, logical_cpus, train_fields, data, run,
          resume=False, strategy_name="default", data_fields=None):
    """Trains (or resumes) run with the tiny model config, TrainConfig(**train_fields) and
    DataConfig(**data_fields) (default: DataConfig()) in this process and writes to
    result_path as JSON {"history": its rows, "replicas": the replicas of a MirroredStrategy
    here (for strategy_name "mirrored", else null)}; stdout and stderr go to log_path.
    environ: variables to set first (TF_CONFIG, TMPDIR); logical_cpus > 0: the CPU split into
    that many logical devices (before TensorFlow starts)."""
    log_to(log_path)
    os.environ.update(environ)
    tempfile.tempdir = None  # gettempdir() reads TMPDIR again
    import tensorflow as tf

    from conftest import tiny_model_config
    from hum3dil_tf import training
    from hum3dil_tf.config import DataConfig, TrainConfig

    if logical_cpus:
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(
            cpu, [tf.config.LogicalDeviceConfiguration()] * logical_cpus)
    replicas = None
    if strategy_name == "mirrored":  # the strategy that train makes of the same devices
        replicas = training.make_strategy(strategy_name).num_replicas_in_sync
    history = training.train(tiny_model_config(), TrainConfig(**train_fields), data, run,
                             data_config=DataConfig(**(data_fields or {})), resume=resume,
                             strategy_name=strategy_name, verbose=0)
    with open(result_path, "w") as result:
        json.dump({"history": history, "replicas": replicas}, result)


def train_in_processes(tmp_path, environs, logical_cpus, train_fields, data, run,
                       resume=False, strategy_name="default", timeout_s=900, data_fields=None):
    """Runs `train` in one new process per environ at once; returns each one's result
    ({"history", "replicas"}). A process that fails fails the test with the end of its log."""
    paths = [(tmp_path / f"train-{index}.log", tmp_path / f"train-{index}.json")
             for index in range(len(environs))]
    processes = [start(train, str(log), str(result), environ, logical_cpus, train_fields,
                       data, run, resume, strategy_name, data_fields)
                 for (log, result), environ in zip(paths, environs)]
    wait(processes, timeout_s, f"training with strategy {strategy_name}")
    for process, (log, _) in zip(processes, paths):
        assert process.exitcode == 0, log.read_text()[-3000:]
    return [json.loads(result.read_text()) for _, result in paths]
