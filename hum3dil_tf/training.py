"""Training a HUM3DIL model into a run folder: optimiser, schedule, callbacks, resume.

Run folder layout (RUN = --out):
  RUN/config.json                 model config, train config, data folder, strategy
  RUN/checkpoints/epoch-NNN.keras full model with optimizer state after epoch NNN (1-based)
  RUN/best.keras                  the model with the lowest validation MPJPE so far
  RUN/history.csv                 one row per epoch: losses, val metrics, learning rate
  RUN/logs/                       TensorBoard (train/ and validation/)
  RUN/learning_curve.png          loss and validation MPJPE per epoch

Determinism: epoch e trains on batches drawn with the seed (seed, e) and `fit` runs one epoch
at a time, so a run resumed from epoch-k.keras sees the same batches as an uninterrupted run
and ends with the same weights.
"""

import csv
import dataclasses
import glob
import json
import math
import os
import re
import time

import keras
import tensorflow as tf

from hum3dil_tf import plots
from hum3dil_tf.config import ModelConfig, TrainConfig
from hum3dil_tf.data import pipeline, schema, statistics
from hum3dil_tf.model import INPUT_KEYS, build_model

MONITOR = "val_mpjpe_3d_cm"
_EPOCH_FILE = re.compile(r"epoch-(\d+)\.keras$")
EPOCH_SEED_STRIDE = 1000003  # the data of epoch e is drawn with seed * stride + e


def make_optimizer(train_config, steps_per_epoch):
    """Adam with the learning rate multiplied by lr_decay_rate once per epoch."""
    schedule = keras.optimizers.schedules.ExponentialDecay(
        train_config.learning_rate, decay_steps=steps_per_epoch,
        decay_rate=train_config.lr_decay_rate, staircase=True)
    return keras.optimizers.Adam(learning_rate=schedule)


def make_strategy(name, devices=None):
    """None for the default strategy, or tf.distribute.MirroredStrategy for "mirrored"."""
    if name in (None, "default"):
        return tf.distribute.get_strategy()
    if name == "mirrored":
        return tf.distribute.MirroredStrategy(devices)
    raise ValueError(f"strategy: expected 'default' or 'mirrored', got {name!r}")


def last_checkpoint(run_dir):
    """(epoch, path) of the newest RUN/checkpoints/epoch-NNN.keras, or (0, None)."""
    found = []
    for path in glob.glob(os.path.join(run_dir, "checkpoints", "epoch-*.keras")):
        match = _EPOCH_FILE.search(path)
        if match:
            found.append((int(match.group(1)), path))
    return max(found) if found else (0, None)


def read_history(run_dir):
    """Rows of RUN/history.csv as dicts of floats (empty when absent)."""
    path = os.path.join(run_dir, "history.csv")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def _write_run_config(run_dir, model_config, train_config, data_dir, strategy_name):
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"model": dataclasses.asdict(model_config),
                   "train": dataclasses.asdict(train_config),
                   "data": os.path.abspath(data_dir), "strategy": strategy_name}, f, indent=1)


def read_run_config(run_dir):
    """(ModelConfig, TrainConfig, data folder) stored in RUN/config.json."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: not a training run folder (no config.json)")
    with open(path) as f:
        stored = json.load(f)
    model = dict(stored["model"], unet_filters=tuple(stored["model"]["unet_filters"]))
    return ModelConfig(**model), TrainConfig(**stored["train"]), stored["data"]


class _SkippedRecords(keras.callbacks.Callback):
    """Prints at the end of each epoch which records failed to parse and were skipped."""

    def __init__(self, bad_records):
        super().__init__()
        self.bad_records = bad_records

    def on_epoch_begin(self, epoch, logs=None):
        self.bad_records.reset()

    def on_epoch_end(self, epoch, logs=None):
        if self.bad_records.count:
            print(f"epoch {epoch + 1}: {self.bad_records.summary()}")
        if logs is not None:
            logs["skipped_records"] = self.bad_records.count


class _CostEstimate(keras.callbacks.Callback):
    """Prints, after the first measured steps of this process, what the whole run will cost.

    The first step (tracing) is left out; the estimate covers the training steps still to go,
    not validation. On a machine without a GPU a run of more than an hour also gets a pointer
    to the CPU-sized preset."""

    MEASURED_STEPS = 5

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
        steps_per_s = measured / (self._times[-1] - self._times[0])
        hours = self.steps_to_go / steps_per_s / 3600
        print(f"\nmeasured {steps_per_s:.2f} training steps/s on this machine: "
              f"{self.steps_to_go} steps to go = about {hours:.1f} h (validation not included)")
        if not self.on_gpu and hours > 1:
            print("no GPU here: `python train.py --preset small` is the CPU-sized network "
                  "(README, Results); see --epochs and --steps-per-epoch for the budget")


def describe_devices():
    """One line: the GPUs training uses, or that it runs on the CPU."""
    gpus = tf.config.list_physical_devices("GPU")
    if gpus:
        names = [tf.config.experimental.get_device_details(gpu).get("device_name", gpu.name)
                 for gpu in gpus]
        return f"training on {len(gpus)} GPU(s): {', '.join(names)}"
    return f"training on the CPU ({os.cpu_count()} cores; no GPU visible to TensorFlow)"


def count_steps_per_epoch(data_dir, train_config):
    """Steps for one pass over the training split: ceil(records / batch size)."""
    files = schema.split_files(data_dir, "train")
    if not files:
        raise FileNotFoundError(f"{data_dir}/train: no *.tfrecord shards")
    records = int(tf.data.TFRecordDataset(files).reduce(0, lambda n, _: n + 1))
    return max(1, math.ceil(records / train_config.batch_size))


def train(model_config, train_config, data_dir, run_dir, resume=False, strategy_name="default",
          verbose="auto"):
    """Trains into run_dir; returns the keras History rows read back from history.csv."""
    checkpoints = os.path.join(run_dir, "checkpoints")
    start_epoch, checkpoint = last_checkpoint(run_dir)
    if checkpoint and not resume:
        raise FileExistsError(f"{run_dir}: holds checkpoints of an earlier run; pass --resume "
                              "to continue it or choose another --out")
    if resume:
        if checkpoint is None:
            raise FileNotFoundError(f"{run_dir}: --resume given but no checkpoints/epoch-*.keras")
        stored_model, stored_train, _ = read_run_config(run_dir)
        if stored_model != model_config:
            raise ValueError(f"{run_dir}: --resume with a model config that differs from the "
                             "run's config.json")
    os.makedirs(checkpoints, exist_ok=True)
    _write_run_config(run_dir, model_config, train_config, data_dir, strategy_name)

    keras.utils.set_random_seed(train_config.seed)
    strategy = make_strategy(strategy_name)
    bad_records = pipeline.BadRecords()
    steps = train_config.steps_per_epoch or count_steps_per_epoch(data_dir, train_config)
    val_data = pipeline.build_dataset(data_dir, "val", model_config, train_config.batch_size,
                                      training=False, bad_records=bad_records)
    # Only the model's inputs: tf.distribute cannot split the string ids across replicas.
    val_data = val_data.map(lambda x, y: ({key: x[key] for key in INPUT_KEYS}, y))

    with strategy.scope():
        if checkpoint:
            model = keras.saving.load_model(checkpoint)
        else:
            model = build_model(model_config, train_config.lambda_2d)
            # The untrained model predicts the mean training pose (layers.JointHead).
            model.set_pose_prior(statistics.mean_pose_box_m(data_dir, "train"))
            model.compile(optimizer=make_optimizer(train_config, steps))

    print(describe_devices())
    history = read_history(run_dir)
    best = min((row[MONITOR] for row in history if MONITOR in row), default=None)
    callbacks = [
        keras.callbacks.ModelCheckpoint(os.path.join(checkpoints, "epoch-{epoch:03d}.keras")),
        keras.callbacks.ModelCheckpoint(os.path.join(run_dir, "best.keras"), monitor=MONITOR,
                                        mode="min", save_best_only=True,
                                        initial_value_threshold=best),
        keras.callbacks.TensorBoard(os.path.join(run_dir, "logs")),
        _SkippedRecords(bad_records),
        keras.callbacks.CSVLogger(os.path.join(run_dir, "history.csv"), append=True),
        _CostEstimate((train_config.epochs - start_epoch) * steps,
                      on_gpu=bool(tf.config.list_physical_devices("GPU"))),
    ]
    for epoch in range(start_epoch, train_config.epochs):
        dataset = pipeline.build_dataset(
            data_dir, "train", model_config, train_config.batch_size, training=True,
            frac_3d=train_config.frac_3d, augment=train_config.augment,
            seed=train_config.seed * EPOCH_SEED_STRIDE + epoch, bad_records=bad_records)
        model.fit(dataset, validation_data=val_data, initial_epoch=epoch, epochs=epoch + 1,
                  steps_per_epoch=steps, callbacks=callbacks, verbose=verbose)
    history = read_history(run_dir)
    if history:
        epochs = [row["epoch"] + 1 for row in history]
        panels = {"loss": {name: list(zip(epochs, [row[key] for row in history]))
                           for name, key in (("train", "loss"), ("val", "val_loss"))
                           if all(key in row for row in history)},
                  "MPJPE 3D (cm)": {"val": [(e, row[MONITOR]) for e, row in zip(epochs, history)
                                            if MONITOR in row]}}
        plots.learning_curves(os.path.join(run_dir, "learning_curve.png"), panels)
    return history


DEFAULT_DATA_DIR = os.path.join("data", "synthetic")
DEFAULT_RUNS_DIR = "runs"
DEFAULT_SYNTHETIC_EXAMPLES = 20000


def ensure_default_data(data_dir=DEFAULT_DATA_DIR, num_examples=DEFAULT_SYNTHETIC_EXAMPLES,
                        seed=0):
    """Generates the default synthetic dataset into data_dir unless it already holds one."""
    if os.path.exists(os.path.join(data_dir, "dataset.json")):
        return data_dir
    from hum3dil_tf.data import synthetic  # only needed on a fresh checkout
    print(f"no dataset at {data_dir}: generating {num_examples} synthetic examples")
    synthetic.generate_dataset(data_dir, num_examples, seed=seed)
    return data_dir


def newest_run(runs_dir=DEFAULT_RUNS_DIR):
    """The most recently modified run folder under runs_dir that holds a best.keras."""
    runs = [d for d in glob.glob(os.path.join(runs_dir, "*"))
            if os.path.exists(os.path.join(d, "best.keras"))]
    if not runs:
        raise FileNotFoundError(f"{runs_dir}: no run folder with a best.keras; train first "
                                "(python train.py) or pass --checkpoint/--run")
    return max(runs, key=lambda d: os.path.getmtime(os.path.join(d, "best.keras")))
