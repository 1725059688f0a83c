"""Training a HUM3DIL model into a run folder (hum3dil_tf.run.Run): checks, optimiser,
schedule, callbacks, resume.

Before anything is written, `train` takes the run folder's lock (Run.lock: one training at a
time in a folder) and checks the data (dataset.json, one counting pass over the train and val
splits, the label kinds frac_3d needs) and the run folder (a new one, or on resume the same
settings as its config.json, no fewer epochs and a history.csv with a row for each epoch
before the checkpoint it resumes from); then it writes config.json and trains.

Each epoch ends with, in this order, its history.csv row, its checkpoint and, when validation
MPJPE improved, best.keras (each file written atomically). The checkpoint is the commit
point: `--resume` continues from the newest checkpoint that loads, keeps the history rows of
the epochs before it (a row written after it is trained again) and sets best.keras from those
rows, so a run killed at any point resumes to the same files as an uninterrupted run.

Determinism: epoch e trains on batches drawn with the seed (seed, e) and `fit` runs one epoch
at a time, so a run resumed from epoch-k.keras sees the same batches as an uninterrupted run
and ends with the same weights.
"""

import contextlib
import gc
import json
import math
import os
import tempfile
import time

import keras
import numpy as np
import tensorflow as tf

from hum3dil_tf import devices, plots
from hum3dil_tf.config import (DataConfig, check_batch_mix, check_data_weights,
                               num_3d_per_batch)
from hum3dil_tf.data import batching, pipeline, records, schema, statistics
from hum3dil_tf.model import build_model
from hum3dil_tf.run import MONITOR, Run, RunError, load_model
from hum3dil_tf.task import compile_for_training

EPOCH_SEED_STRIDE = 1000003  # the data of epoch e is drawn with seed * stride + e
COUNTED_SPLITS = ("train", "val")


STRATEGIES = ("default", "mirrored", "multi_worker")


def make_strategy(name, devices=None):
    """The tf.distribute strategy named (one of STRATEGIES): the default strategy,
    MirroredStrategy over `devices` (default: the visible ones), or MultiWorkerMirroredStrategy
    over the cluster of TF_CONFIG (docs/multi_worker.md).

    A MultiWorkerMirroredStrategy must be made before the process runs any TensorFlow op,
    so `train` makes its strategy first."""
    if name in (None, "default"):
        return tf.distribute.get_strategy()
    if name == "mirrored":
        return tf.distribute.MirroredStrategy(devices)
    if name == "multi_worker":
        check_tf_config(os.environ.get("TF_CONFIG", ""))
        return tf.distribute.MultiWorkerMirroredStrategy()
    raise ValueError(f"strategy: expected one of {STRATEGIES}, got {name!r}")


def check_tf_config(text):
    """ValueError naming TF_CONFIG unless text (its value) is the JSON object of a cluster that
    MultiWorkerMirroredStrategy reads: {"cluster": {job: ["host:port", ...]}, "task": {"type":
    job, "index": i}}, the task one of the cluster's."""
    expected = ('expected a JSON object {"cluster": {"worker": ["host:port", ...]}, "task": '
                '{"type": "worker", "index": 0}} (docs/multi_worker.md)')
    try:
        tf_config = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"TF_CONFIG: {expected}, got text that is not JSON ({error})") from None
    cluster = tf_config.get("cluster") if isinstance(tf_config, dict) else None
    task = tf_config.get("task") if isinstance(tf_config, dict) else None
    if not (isinstance(cluster, dict) and isinstance(task, dict)):
        raise ValueError(f"TF_CONFIG: {expected}, got {text}")
    jobs = cluster.get(task.get("type"))
    index = task.get("index")
    if not (isinstance(jobs, list) and isinstance(index, int) and not isinstance(index, bool)
            and 0 <= index < len(jobs)):
        raise ValueError(f"TF_CONFIG: {expected}; its task {task} is not one of its cluster's")


class RunRecorder(keras.callbacks.Callback):
    """Writes the end of each epoch into the run: the history.csv row, the checkpoint and,
    when MONITOR improved, best.keras, in that order (module docstring).

    Hand-written rather than Keras' ModelCheckpoint and CSVLogger: those write their files in
    place (a kill mid-write leaves half a file under the final name; CSVLogger appends half a
    row) and in callback order, so a kill between them loses a row.

    A row: epoch (0-based), learning_rate (the rate of the epoch's steps), the logs of fit
    (losses, val_ metrics) and <split>_records_read / _declared of the data counts (epoch and
    the counts ints, the others floats).

    scratch_dir: on a worker of a multi-worker strategy that is not the chief, a folder of its
    own: it keeps the rows in `history` and saves each checkpoint there (removed at once)
    instead of writing the run. Every worker saves, as Keras documents (saving reads variables
    that the workers synchronise); the chief alone writes the run folder.
    """

    def __init__(self, run, history, counts, scratch_dir=None):
        super().__init__()
        self.run, self.history, self.scratch_dir = run, list(history), scratch_dir
        best = best_epoch(self.history)
        self.best = math.inf if best is None else self.history[best - 1][MONITOR]
        self.counts = {}
        for count in counts:
            self.counts[f"{count.split}_records_read"] = count.read
            self.counts[f"{count.split}_records_declared"] = count.declared
        self._learning_rate = None

    def on_epoch_begin(self, epoch, logs=None):
        self._learning_rate = float(np.asarray(self.model.optimizer.learning_rate))

    def on_epoch_end(self, epoch, logs=None):
        metrics = {key: float(value) for key, value in (logs or {}).items()}
        self.history.append({"epoch": epoch, "learning_rate": self._learning_rate, **metrics,
                             **self.counts})
        if self.scratch_dir is not None:
            copy = os.path.join(self.scratch_dir, "checkpoint.keras")
            self.model.save(copy)
            os.remove(copy)
            return
        self.run.write_history(self.history)
        self.run.save_checkpoint(self.model, epoch + 1)
        value = metrics.get(MONITOR, math.nan)
        if value < self.best:  # False for NaN
            self.best = value
            self.run.set_best(epoch + 1)


class SourceValidation(keras.callbacks.Callback):
    """With several data folders, adds to each epoch's logs the validation metrics of each
    folder's val split on its own, val_<name>_<metric> (name: pipeline.source_names, e.g.
    val_synthetic_mpjpe_3d_cm), beside Keras' val_<metric> of all of them together. It
    comes before RunRecorder and TensorBoard among the callbacks, which then log them; each
    epoch's validation then costs a second pass over the val splits.

    datasets: {name: (x, y) batches of that folder's val split}."""

    def __init__(self, datasets):
        super().__init__()
        self.datasets = datasets

    def on_epoch_end(self, epoch, logs=None):
        for name, dataset in self.datasets.items():
            metrics = self.model.evaluate(dataset, verbose=0, return_dict=True)
            logs.update({f"val_{name}_{key}": float(value) for key, value in metrics.items()})


def best_epoch(history):
    """The 1-based epoch of the lowest MONITOR in history rows, or None."""
    rows = [row for row in history if math.isfinite(row.get(MONITOR, math.nan))]
    return int(min(rows, key=lambda row: row[MONITOR])["epoch"]) + 1 if rows else None


class _CostEstimate(keras.callbacks.Callback):
    """Prints, after the first measured steps of this process, what the whole run will cost.

    The rate is that of the median step among the first MEASURED_STEPS after the first: a
    few early steps cost many ordinary ones (the step traced once more, relaxed, when the
    batches' point count first changes under point buckets; the input pipeline still filling
    its shuffle buffer), so a mean would overstate the cost several-fold.
    The estimate covers the training steps still to go, not validation. On a machine
    without a GPU a run of more than an hour also gets a pointer to the CPU-sized preset."""

    MEASURED_STEPS = 10

    def __init__(self, steps_to_go, on_gpu):
        super().__init__()
        self.steps_to_go, self.on_gpu = steps_to_go, on_gpu
        self._times, self._done = [], False

    def on_train_batch_end(self, batch, logs=None):
        if self._done:
            return
        self._times.append(time.perf_counter())
        measured = len(self._times) - 1
        if measured < min(self.MEASURED_STEPS, self.steps_to_go - 1):
            return
        self._done = True
        if measured < 1:
            return
        steps_per_s = 1 / float(np.median(np.diff(self._times)))
        hours = self.steps_to_go / steps_per_s / 3600
        print(f"\nmeasured {steps_per_s:.2f} training steps/s on this machine (median of "
              f"{measured} steps): {self.steps_to_go} steps to go = about {hours:.1f} h "
              "(validation not included)")
        if not self.on_gpu and hours > 1:
            print("no GPU here: `python train.py --preset small` is the CPU-sized network "
                  "(README, Results); see --epochs and --steps-per-epoch for the budget")


def check_data(data_dir, batch_size, data_config, strict=False):
    """[[RecordCount of train, of val] of each dataset folder] (records.count_records), each
    printed as one line (after the folder's path when there are several); data_dir: a
    dataset folder, or a list of them (the sources, train.py's --data in order).

    Raises FileNotFoundError (no dataset.json or shards) or schema.DatasetError when the data
    cannot train batches of batch_size drawn as data_config says: an invalid dataset.json, no
    train split with the label kind that every batch needs (with data_config.data_weights,
    none of a folder whose weight is above 0), an empty val split, or, when strict, a split
    that is not complete (a record that does not parse or has implausible labels, a damaged
    shard, fewer or more records than declared).
    """
    folders = pipeline.folders(data_dir)
    counts = []
    for folder in folders:
        counts.append(list(records.count_splits(folder, COUNTED_SPLITS, strict).values()))
        for count in counts[-1]:
            print(count.summary() if len(folders) == 1 else f"{folder}: {count.summary()}")
    num_3d = num_3d_per_batch(data_config.frac_3d, batch_size)
    where = ", ".join(f"{folder}/train" for folder in folders)
    for kind, per_batch, has_3d in (("3D-labelled", num_3d, True),
                                    ("2D-only", batch_size - num_3d, False)):
        available = [train.with_3d if has_3d else train.read - train.with_3d
                     for train, _ in counts]
        needs = f"but frac_3d {data_config.frac_3d} puts {per_batch} in every batch of {batch_size}"
        if per_batch and not any(available):
            raise schema.DatasetError(f"{where}: no readable {kind} example, {needs}")
        if per_batch and not any(batching.source_weights(available, data_config.data_weights)):
            raise schema.DatasetError(
                f"{where}: the {kind} examples are all in folders of weight 0 (data_weights "
                f"{','.join(map(str, data_config.data_weights))}), {needs}")
    for folder, (_, val_count) in zip(folders, counts):
        if not val_count.read:
            raise schema.DatasetError(f"{folder}/val: no readable example to validate on")
    return counts


class InitError(ValueError):
    """A --init-from model file that cannot start this run: missing, not a HUM3DIL .keras
    file, or of another network."""


# ModelConfig fields a file's weights may differ in: the seed only draws the Fourier
# features' B, which is a weight and so comes from the file too.
INIT_IGNORED_FIELDS = ("seed",)


def init_weights_from(model, path):
    """Sets every weight of model (a built HUM3DIL; the pose prior and the Fourier features'
    B included) to those of the .keras file at path; no optimizer state is read. Raises
    InitError naming each ModelConfig field in which the file's network differs."""
    try:
        source = load_model(path)
    except (FileNotFoundError, RunError) as error:
        raise InitError(f"--init-from: {error}") from error
    mine, theirs = model.config.to_dict(), source.config.to_dict()
    differences = [f"{name} {mine[name]} (the file's: {theirs[name]})" for name in mine
                   if name not in INIT_IGNORED_FIELDS and mine[name] != theirs[name]]
    if differences:
        raise InitError(f"--init-from {path}: the file's network differs from this run's in "
                        f"{'; '.join(differences)}; train with the file's preset (--preset) "
                        "or start without --init-from")
    model.set_weights(source.get_weights())


def train(model_config, train_config, data_dir, run_dir, data_config=None, resume=False,
          strategy_name="default", strict=False, verbose="auto", init_from=None):
    """Trains into the run folder run_dir (module docstring); returns the history.csv rows.
    data_dir: a dataset folder, or a list of them (the sources: every batch draws from their
    train splits, validation reports each apart, SourceValidation, and all together).
    data_config: how the batches are drawn from the train splits (None: DataConfig()).

    Raises, before writing anything: ValueError naming the field when train_config and
    data_config cannot train together (config.check_batch_mix) or data_config's
    data_weights are not one per folder (config.check_data_weights); RunError when another
    process trains in run_dir (its lock, Run.lock, is held while this trains) or run_dir
    cannot be written; FileNotFoundError or schema.DatasetError for data that cannot give
    those batches (check_data; strict: any damaged record); FileExistsError when run_dir
    holds a run and resume is False; RunError when resume is True and run_dir holds no run,
    one with other settings (Run.check_resume), or a history.csv that is damaged
    (Run.read_history) or lacks a row of an epoch before the checkpoint it resumes from
    (best.keras could not be set again).

    init_from: a .keras file whose weights start a new run (init_weights_from; InitError when
    its network differs); a resumed run continues from its own checkpoint instead.

    strategy_name: one of STRATEGIES. Under "multi_worker" every worker of the cluster runs
    this with the same arguments and data_dir and run_dir on storage that each of them reads
    (docs/multi_worker.md); each checks the data and the run folder, then the chief alone
    writes the run folder (RunRecorder); the others return the rows they would have written.
    """
    data_config = data_config or DataConfig()
    check_batch_mix(train_config, data_config)
    check_data_weights(data_config, len(pipeline.folders(data_dir)))
    strategy = make_strategy(strategy_name)  # first: before any TensorFlow op
    run = Run(run_dir)
    # The chief alone writes the run folder; it holds the lock from before its checks.
    with run.lock() if strategy.extended.should_checkpoint else contextlib.nullcontext():
        return _train(strategy, run, model_config, train_config, data_config, data_dir, resume,
                      strategy_name, strict, verbose, init_from)


def _train(strategy, run, model_config, train_config, data_config, data_dir, resume,
           strategy_name, strict, verbose, init_from):
    """train, in the run folder that this process has locked (the chief) or only reads."""
    config = Run.config(model_config, train_config, data_config, data_dir, strategy_name)
    if init_from:
        config["init_from"] = os.path.abspath(init_from)
    if resume:
        run.check_resume(config)
        history = run.read_history()
    elif run.exists() or run.checkpoints():
        raise FileExistsError(f"{run.path}: holds an earlier run; pass --resume to continue "
                              "it or choose another --out")
    else:
        history = []
    counts = check_data(data_dir, train_config.batch_size, data_config, strict)
    totals = [records.total(split_counts) for split_counts in zip(*counts)]
    steps = train_config.steps_per_epoch or max(1, math.ceil(totals[0].read
                                                             / train_config.batch_size))
    chief = strategy.extended.should_checkpoint
    _wait_for_every_worker(strategy)  # every worker checked run_dir before the chief writes
    keras.utils.set_random_seed(train_config.seed)
    with strategy.scope():
        start_epoch, task = run.last_checkpoint() if resume else (0, None)
        if task is None:
            network = build_model(model_config, dtype=train_config.precision)
            # The untrained model predicts the mean training pose (layers.JointHead).
            prior_m, unlabelled = statistics.pose_prior_box_m(data_dir, "train")
            if unlabelled:
                where = ", ".join(f"{folder}/train" for folder in pipeline.folders(data_dir))
                print(f"{where}: joints {unlabelled} have no 3D label; the "
                      "untrained model predicts them at the box centre")
            network.set_pose_prior(prior_m)
            if init_from:
                init_weights_from(network, init_from)  # the file's pose prior replaces it
            task = compile_for_training(network, train_config, steps)
    history = _history_before(run, history, start_epoch)
    if chief:
        run.remove_temporaries()
        run.write_config(config)
        run.set_best(best_epoch(history))

    folders = pipeline.folders(data_dir)
    val_data = _validation_data(folders, model_config, train_config.batch_size)
    print(devices.describe_devices())
    scratch = contextlib.nullcontext() if chief else tempfile.TemporaryDirectory(
        prefix="hum3dil-worker-")
    with scratch as scratch_dir:
        recorder = RunRecorder(run, history, totals, scratch_dir)
        callbacks = [recorder, _CostEstimate(max(0, train_config.epochs - start_epoch) * steps,
                                             on_gpu=bool(tf.config.list_physical_devices("GPU")))]
        if chief:
            callbacks.insert(1, keras.callbacks.TensorBoard(run.logs_dir))
        if len(folders) > 1:  # first: the recorder and TensorBoard log what it adds
            callbacks.insert(0, SourceValidation({
                name: _validation_data(folder, model_config, train_config.batch_size)
                for name, folder in zip(pipeline.source_names(folders), folders)}))
        cache = batching.ExampleCache() if data_config.cache_examples else None
        for epoch in range(start_epoch, train_config.epochs):
            dataset = train_batches(data_dir, model_config, train_config.batch_size,
                                    data_config, train_config.seed * EPOCH_SEED_STRIDE + epoch,
                                    cache, [train for train, _ in counts])
            if cache is not None and epoch == start_epoch:
                print(cache.summary())
            task.fit(_shard_by_data(dataset), validation_data=val_data, initial_epoch=epoch,
                      epochs=epoch + 1, steps_per_epoch=steps, callbacks=callbacks,
                      verbose=verbose, shuffle=False)  # the pipeline shuffles
    rows = recorder.history
    if isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy):
        # Every worker lets go of the model and its data, then meets the others: a worker
        # that exited while another still held them left that one hanging at exit.
        del task, val_data, callbacks, recorder
        gc.collect()
        _wait_for_every_worker(strategy)
    if not chief:
        return rows
    history = run.read_history()
    if history:
        _draw_learning_curve(run, history)
    return history


def train_batches(data_dir, model_config, batch_size, data_config, seed, cache=None,
                  counts=None):
    """pipeline.train_dataset of the train split of data_dir (a folder, or a list of them)
    drawn as data_config says, with seed; cache: None, or the batching.ExampleCache that
    data_config.cache_examples asks for; counts: None, or each folder's RecordCount of train
    (check_data), which several folders need (None: counted again)."""
    return pipeline.train_dataset(
        data_dir, "train", model_config, batch_size, frac_3d=data_config.frac_3d,
        point_buckets=data_config.point_buckets, augment=data_config.augment, seed=seed,
        cache=cache, data_weights=data_config.data_weights, counts=counts)


def _validation_data(data_dir, model_config, batch_size):
    """The (x, y) batches of the val split of data_dir (a folder, or a list of them: their
    examples together), for fit and evaluate."""
    val_data = pipeline.eval_dataset(data_dir, "val", model_config, batch_size)
    # Without the metadata: fit would read it as sample weights, and tf.distribute cannot
    # split the string ids across replicas.
    return _shard_by_data(val_data.map(lambda x, y, metadata: (x, y)))


def _history_before(run, history, start_epoch):
    """The rows of history (Run.read_history) of the epochs before start_epoch, which a
    resume keeps; RunError when one is missing: best.keras is set from them."""
    if len(history) < start_epoch:
        found = (f"{len(history)} row{'s' if len(history) != 1 else ''}"
                 if os.path.exists(run.history_path) else "no such file")
        raise RunError(f"{run.history_path}: {found}, but resuming from "
                       f"{os.path.basename(run.checkpoint_path(start_epoch))} needs "
                       f"{start_epoch}, one for each epoch before it; --resume deletes nothing "
                       "it cannot rebuild: put back this run's history.csv, or train into "
                       "another --out")
    return history[:start_epoch]


def _wait_for_every_worker(strategy):
    """Returns once every worker of a MultiWorkerMirroredStrategy has called it."""
    if isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy):
        count = tf.function(lambda: strategy.run(
            lambda: tf.distribute.get_replica_context().all_reduce("sum", tf.constant(1.0))))
        count()


def _shard_by_data(dataset):
    """dataset, split among the workers of a multi-worker strategy by batch element
    (AutoShardPolicy.DATA): each worker reads every shard and keeps its replicas' slices of
    each global batch, as MirroredStrategy splits it, so that every batch keeps its exact
    3D share and the workers' steps add up to a single process's step."""
    options = tf.data.Options()
    options.experimental_distribute.auto_shard_policy = tf.data.experimental.AutoShardPolicy.DATA
    return dataset.with_options(options)


def _draw_learning_curve(run, history):
    plots.training_curves(run.learning_curve_path, history, MONITOR)
