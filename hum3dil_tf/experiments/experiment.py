"""One experiment: train a config for a fixed number of steps, evaluate its last checkpoint.

An experiment's folder is a training run folder (hum3dil_tf.training) plus RUN/experiment.json,
its record: the configs, the data folder, the parameter count, the training time and the
metrics on val and test of the model after the last step (not RUN/best.keras, which is chosen
on val). A folder whose experiment.json holds the same configs and data is read back instead
of trained again, and an unfinished run is resumed, so an interrupted ablation or sweep
continues where it stopped.

Experiments can train side by side (run_experiments, jobs > 1), each in its own process pinned
to its share of the CPUs: on 2 cores, one step of the small preset (batch 16) does not keep both
busy, and two one-core runs made 1.27 times the steps per second of one two-core run over 6,000
steps (docs/experiments.md, "Two runs at once").
"""

import concurrent.futures
import ctypes
import json
import multiprocessing
import os
import signal
import time

import keras

from hum3dil_tf import devices, evaluation, training
from hum3dil_tf.config import check_batch_mix
from hum3dil_tf.data import batching
from hum3dil_tf.json_file import write_json
from hum3dil_tf.model import build_model
from hum3dil_tf.quiet import quiet_worker
from hum3dil_tf.run import Run, with_current_sections
from hum3dil_tf.task import compile_for_training

RECORD_FILE = "experiment.json"
SPLITS = ("val", "test")
METRIC_KEYS = ("mpjpe_3d_cm", "mpjpe_2d_px", "pem_3d_cm", "oks_ap_3d", "num_examples")
WARMUP_STEPS = 5


def _configs(model_config, train_config, data_config, data_dir):
    """The part of a record that identifies the experiment, as JSON would read it back."""
    return {"model": model_config.to_dict(), "train": train_config.to_dict(),
            "data_config": data_config.to_dict(), "data": os.path.abspath(data_dir)}


def run_experiment(model_config, train_config, data_config, data_dir, run_dir, verbose=2):
    """Trains one experiment into run_dir (or reads it back) and returns its record.

    Record: {"model": ModelConfig fields, "train": TrainConfig fields, "data_config":
    DataConfig fields, "data": absolute path, "params": int, "train_seconds": wall time of
    training.train (steps and per-epoch validation), "train_cpus": the CPUs the training
    process could run on, "val" and "test": {METRIC_KEYS: value or None}}.
    A record written before DataConfig (its fields in "train") reads as this version's
    (run.with_current_sections).
    Raises FileExistsError when run_dir holds another experiment, RunError when it holds an
    unfinished run with other settings.
    """
    configs = _configs(model_config, train_config, data_config, data_dir)
    path = os.path.join(run_dir, RECORD_FILE)
    if os.path.exists(path):
        with open(path) as f:
            record = json.load(f)
        if isinstance(record, dict):
            record = with_current_sections(record)
        stored = {key: record.get(key) for key in configs}
        if stored != configs:
            raise FileExistsError(f"{path}: holds an experiment with other configs or data; "
                                  "choose another --runs folder")
        return record
    start = time.perf_counter()
    run = Run(run_dir)
    training.train(model_config, train_config, data_dir, run_dir, data_config=data_config,
                   resume=run.exists(), verbose=verbose)
    train_seconds = time.perf_counter() - start
    _, model = run.last_checkpoint(task=False)
    record = dict(configs, params=model.count_params(), train_seconds=train_seconds,
                  train_cpus=len(devices.usable_cpus()))
    for split in SPLITS:
        summary = evaluation.summarize(evaluation.predict_split(model, data_dir, split))
        record[split] = {key: summary[key] for key in METRIC_KEYS}
    write_json(path, record)
    return record


def run_experiments(experiments, data_dir, jobs=1, verbose=2):
    """Yields the record of each (model_config, train_config, data_config, run_dir) of
    `experiments`, in order. ValueError naming the field, before any trains, when one's
    train_config and data_config cannot train together (config.check_batch_mix).

    jobs == 1 trains them one after another in this process. jobs > 1 trains up to `jobs` at
    once in their own processes, process k pinned to every jobs-th CPU of this process from
    the k-th (Linux); their Keras logs are silenced, so each record is printed by the caller.
    The processes end when this process does, however it ends (killed included).
    An error of one experiment is raised once the experiments already started have ended; those
    not started are cancelled (their folders stay as they were, a rerun resumes them).
    """
    for _, train_config, data_config, run_dir in experiments:
        try:
            check_batch_mix(train_config, data_config)
        except ValueError as error:
            raise ValueError(f"{error} (in {run_dir})") from None
    if jobs == 1:
        for model_config, train_config, data_config, run_dir in experiments:
            yield run_experiment(model_config, train_config, data_config, data_dir, run_dir,
                                 verbose)
        return
    if not 1 < jobs <= max_jobs():
        raise ValueError(f"jobs: expected 1 to {max_jobs()}, got {jobs}")
    cpus = sorted(devices.usable_cpus())
    # spawn: a forked child would inherit this process's TensorFlow runtime and its threads.
    context = multiprocessing.get_context("spawn")
    shares = context.Queue()
    for k in range(jobs):
        shares.put(cpus[k::jobs])
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context, initializer=_start,
                                                initargs=(shares, os.getpid())) as executor:
        futures = [executor.submit(run_experiment, model_config, train_config, data_config,
                                   data_dir, run_dir, 0)
                   for model_config, train_config, data_config, run_dir in experiments]
        try:
            for future in futures:
                yield future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def max_jobs():
    """The most experiments run_experiments can train at once here: one per CPU this process
    may use, where processes can be pinned to CPUs (Linux); 1 elsewhere."""
    return len(devices.usable_cpus()) if hasattr(os, "sched_setaffinity") else 1


def _start(shares, parent_pid):
    """Worker initializer: _end_with(parent_pid), _pin(shares), then quiet_worker (the
    TensorFlow start-up lines hidden as in the quiet CLI that started it)."""
    _end_with(parent_pid)
    _pin(shares)
    quiet_worker()


def _end_with(parent_pid):
    """This process gets SIGTERM when parent_pid ends (Linux): a killed `--jobs` command
    would otherwise leave its workers training for hours. By hand through ctypes: Python has
    no binding for prctl(PR_SET_PDEATHSIG), and the one PyPI package for it is not worth a
    dependency for one call."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(1, signal.SIGTERM) != 0:  # 1: PR_SET_PDEATHSIG
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:  # the parent ended before the call above
        os.kill(os.getpid(), signal.SIGTERM)


def _pin(shares):
    """Pins every thread of this process to the next share of CPUs (shares: a queue).

    Runs before the worker's first TensorFlow op, so TensorFlow sizes its thread pools (at
    its first op, from the CPUs the process may use) to the share. Each thread is pinned, as
    Linux keeps one CPU mask per thread (importing TensorFlow may already have started some)."""
    share = shares.get()
    for thread_id in os.listdir("/proc/self/task"):
        os.sched_setaffinity(int(thread_id), share)


def mean_pose_record(model_config, data_dir):
    """{"val": ..., "test": ...} metrics of evaluation.mean_pose_baseline, for reference."""
    record = {}
    for split in SPLITS:
        summary = evaluation.summarize(
            evaluation.mean_pose_baseline(data_dir, split, model_config))
        record[split] = {key: summary[key] for key in METRIC_KEYS}
    return record


def seconds_per_step(model_config, train_config, data_config, data_dir, timed_steps=20):
    """Wall seconds of one training step of model_config on this machine.

    Times `timed_steps` steps of model.fit after WARMUP_STEPS steps that trace the graph.
    """
    keras.utils.set_random_seed(train_config.seed)
    task = compile_for_training(build_model(model_config), train_config, timed_steps)
    dataset = training.train_batches(
        data_dir, model_config, train_config.batch_size, data_config, train_config.seed,
        batching.ExampleCache() if data_config.cache_examples else None)
    task.fit(dataset, steps_per_epoch=WARMUP_STEPS, epochs=1, verbose=0)
    start = time.perf_counter()
    task.fit(dataset, steps_per_epoch=timed_steps, epochs=1, verbose=0)
    return (time.perf_counter() - start) / timed_steps


def describe_budget(train_config, data_config):
    """One sentence on the training budget of train_config and data_config (for the result
    tables)."""
    t, d = train_config, data_config
    steps = t.epochs * t.steps_per_epoch
    schedule = (f"x{t.lr_decay_rate:g} per epoch" if t.lr_schedule == "exponential"
                else "cosine to 0")
    if t.warmup_steps:
        schedule += f", warm-up {t.warmup_steps} steps"
    return (f"{steps} steps ({t.epochs} epoch{'s' if t.epochs > 1 else ''} of "
            f"{t.steps_per_epoch}), batch {t.batch_size}, learning rate {t.learning_rate:g} "
            f"({schedule}), seed {t.seed}, augmentation {'on' if d.augment else 'off'}"
            + (", decoded examples held in memory" if d.cache_examples else ""))
