"""A training run folder: its files, how they are written, and how a model is loaded.

Layout (RUN = train.py --out):
  RUN/config.json                 {"model": ModelConfig fields, "train": TrainConfig fields,
                                   "data_config": DataConfig fields, "data": [absolute data
                                   folders, in --data's order], "strategy": name}; one
                                   written before DataConfig, or with one data folder as a
                                   string, reads as this (with_current_sections)
  RUN/checkpoints/epoch-NNN.keras the HUM3DILTask (network, optimizer state) after epoch
                                  NNN (1-based)
  RUN/best.keras                  a copy of the checkpoint with the lowest validation MPJPE
  RUN/history.csv                 one row per epoch (hum3dil_tf.training.RunRecorder)
  RUN/logs/                       TensorBoard (train/ and validation/)
  RUN/learning_curve.png          loss and validation MPJPE per epoch
  RUN/.lock                       locked (fcntl.flock) by the process training here; holds
                                  its pid

Every file but logs/ is written whole or not at all (`atomic_write`: a temporary file in the
same folder, fsync, rename), so a process killed at any point leaves each file under its
final name either as it was or complete. A temporary is named `.<stem>.tmp-<pid><suffix>`;
the next training in the folder removes those whose process is gone.
"""

import contextlib
import csv
import dataclasses
import fcntl
import glob
import json
import os
import re
import shutil
import zipfile

import keras

from hum3dil_tf import atomic_file
from hum3dil_tf.config import DataConfig
from hum3dil_tf.data.pipeline import folders
from hum3dil_tf.losses import HUM3DILLoss
from hum3dil_tf.model import HUM3DIL
from hum3dil_tf.task import HUM3DILTask

DEFAULT_RUNS_DIR = "runs"
MONITOR = "val_mpjpe_3d_cm"  # best.keras has the lowest value of this history column
# TrainConfig fields that --resume may raise: more epochs continue a finished run (but one
# with a cosine schedule, which spans the run's epochs: its checkpoints' optimizer would
# train the epochs added at a rate of 0). Fewer would leave checkpoints past the run's end.
RESUMABLE_FIELDS = ("epochs",)
# Fields added after runs were written, with the value those runs trained with.
ADDED_TRAIN_FIELDS = {"lr_schedule": "exponential", "warmup_steps": 0}
ADDED_DATA_FIELDS = {"cache_examples": False, "data_weights": []}
# The DataConfig fields, which runs written before DataConfig hold in their "train" section.
DATA_FIELDS = tuple(field.name for field in dataclasses.fields(DataConfig))
SECTIONS = ("model", "train", "data_config")  # config.json's sections of config fields
_EPOCH_FILE = re.compile(r"epoch-(\d+)\.keras")
_TEMPORARY = re.compile(r"\..+\.tmp-(\d+)(\.\w+)?")


class RunError(Exception):
    """A run folder or model file that cannot be used as asked (a changed setting on resume,
    an unreadable config.json or checkpoint). The CLIs print the message as one line."""


def atomic_write(path, write):
    """hum3dil_tf.atomic_file.atomic_write, with its FileWriteError as a RunError naming path."""
    try:
        atomic_file.atomic_write(path, write)
    except atomic_file.FileWriteError as error:
        raise RunError(str(error)) from error


def with_current_sections(stored):
    """stored (a config.json or an experiment record, as JSON reads it) as this version writes
    it: a file written before DataConfig gets its "data_config" from the DataConfig fields of
    its "train" section, and each section the fields added since, with the value it trained
    with (ADDED_TRAIN_FIELDS, ADDED_DATA_FIELDS). Anything that is not such a file is
    returned as it is."""
    train = stored.get("train")
    if not isinstance(train, dict):
        return stored
    data = stored.get("data_config")
    if "data_config" not in stored:
        data = {name: train[name] for name in DATA_FIELDS if name in train}
        train = {name: value for name, value in train.items() if name not in DATA_FIELDS}
    if isinstance(data, dict):
        data = {**ADDED_DATA_FIELDS, **data}
    return {**stored, "train": {**ADDED_TRAIN_FIELDS, **train}, "data_config": data}


def load_model(path):
    """The HUM3DIL network saved at path (a .keras file): a training checkpoint's (a
    HUM3DILTask) or a network's own file (the shipped model; checkpoints of earlier versions,
    which held the network compiled with its loss).

    Raises FileNotFoundError when there is no such file, RunError naming it when it is not a
    whole .keras archive (truncated, another format) or holds another kind of model."""
    model = _load(path, compile=False)
    return model.network if isinstance(model, HUM3DILTask) else model


def load_task(path):
    """The HUM3DILTask saved at path with its optimizer state, to train on. A checkpoint of an
    earlier version (the network compiled with a losses.HUM3DILLoss) comes back as the task of
    its network, its λ and its optimizer, which holds its state. Raises as load_model."""
    model = _load(path, compile=True)
    if isinstance(model, HUM3DILTask):
        return model
    task = HUM3DILTask(model, lambda_2d=model.loss.lambda_2d)
    task.compile(optimizer=model.optimizer)
    return task


def _load(path, compile):
    """keras.saving.load_model of a HUM3DILTask or HUM3DIL file (load_model's errors)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such Keras model file")
    try:
        with zipfile.ZipFile(path) as archive:  # Keras says "File not found" for a partial one
            archive.getinfo("config.json")
        model = keras.saving.load_model(path, compile=compile)
    except Exception as error:  # whatever keeps the file from loading
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise RunError(f"{path}: cannot load it as a .keras model saved by training "
                       f"({reason})") from error
    if not isinstance(model, (HUM3DILTask, HUM3DIL)):
        raise RunError(f"{path}: holds a {type(model).__name__}, not a HUM3DIL model")
    if compile and isinstance(model, HUM3DIL) and not isinstance(model.loss, HUM3DILLoss):
        raise RunError(f"{path}: holds a network without its training state (no optimizer); "
                       "it can start a run (--init-from) but not resume one")
    return model


class Run:
    """The run folder at path (module docstring); nothing is read or written until asked."""

    def __init__(self, path):
        self.path = path
        self.config_path = os.path.join(path, "config.json")
        self.history_path = os.path.join(path, "history.csv")
        self.best_path = os.path.join(path, "best.keras")
        self.checkpoint_dir = os.path.join(path, "checkpoints")
        self.logs_dir = os.path.join(path, "logs")
        self.learning_curve_path = os.path.join(path, "learning_curve.png")
        self.lock_path = os.path.join(path, ".lock")

    @classmethod
    def newest(cls, runs_dir=DEFAULT_RUNS_DIR):
        """The run under runs_dir whose best.keras was written last; FileNotFoundError if none."""
        runs = [cls(d) for d in glob.glob(os.path.join(runs_dir, "*"))]
        runs = [run for run in runs if os.path.isfile(run.best_path)]
        if not runs:
            raise FileNotFoundError(f"{runs_dir}: no run folder with a best.keras; train first "
                                    "(python train.py) or pass --checkpoint/--run")
        return max(runs, key=lambda run: os.path.getmtime(run.best_path))

    def exists(self):
        """Whether a training started here (config.json is written before the first step)."""
        return os.path.isfile(self.config_path)

    @contextlib.contextmanager
    def lock(self):
        """Holds the run's lock (RUN/.lock, made with the folder when absent) while the block
        runs: RunError naming the folder and the holder's pid when another process holds it,
        or naming the folder when it cannot be written. The kernel lets go of a lock when its
        process ends, however it ends, so a killed training does not block the next. A
        folder that this made and that holds nothing else when the block raises is removed.
        """
        made = not os.path.isdir(self.path)
        try:
            os.makedirs(self.path, exist_ok=True)
            file = open(self.lock_path, "a+", encoding="utf-8", errors="replace")
        except OSError as error:
            raise _unusable(self.path, error) from error
        with file:
            try:
                fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                file.truncate(0)
                file.write(f"{os.getpid()}\n")
                file.flush()
            except BlockingIOError:
                file.seek(0)
                holder = file.read().strip() or "unknown"
                raise RunError(f"{self.path}: a process (pid {holder}) is training in this run "
                               "folder; wait for it to end or train into another --out") from None
            except OSError as error:
                raise _unusable(self.path, error) from error
            try:
                yield
            except BaseException:
                if made and os.listdir(self.path) == [".lock"]:
                    os.remove(self.lock_path)
                    os.rmdir(self.path)
                raise

    def checkpoint_path(self, epoch):
        """RUN/checkpoints/epoch-NNN.keras, the model after `epoch` (1-based) epochs."""
        return os.path.join(self.checkpoint_dir, f"epoch-{epoch:03d}.keras")

    def checkpoints(self):
        """[(epoch, path)] of the epoch checkpoints, oldest first."""
        found = []
        for path in glob.glob(os.path.join(self.checkpoint_dir, "epoch-*.keras")):
            match = _EPOCH_FILE.fullmatch(os.path.basename(path))
            if match:
                found.append((int(match.group(1)), path))
        return sorted(found)

    # config.json

    def read_config(self):
        """config.json as a dict in this version's layout (module docstring: a data folder
        written as a string reads as the list of it); RunError naming the file when absent or
        unreadable."""
        if not self.exists():
            raise RunError(f"{self.config_path}: no such file; {self.path} is not a training "
                           "run folder")
        try:
            with open(self.config_path, encoding="utf-8") as f:
                stored = json.load(f)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RunError(f"{self.config_path}: not valid JSON ({error})") from error
        if isinstance(stored, dict):
            stored = with_current_sections(stored)
            if isinstance(stored.get("data"), str):  # one folder, written before several
                stored["data"] = [stored["data"]]
        data = stored.get("data") if isinstance(stored, dict) else None
        if not (isinstance(stored, dict) and all(isinstance(stored.get(section), dict)
                                                 for section in SECTIONS)
                and isinstance(data, list) and data
                and all(isinstance(folder, str) for folder in data)):
            raise RunError(f"{self.config_path}: expected an object with model, train and "
                           "data_config (objects) and data (a folder, or a list of them)")
        return stored

    def data_dirs(self):
        """The data folders this run was trained on, in --data's order (config.json)."""
        return self.read_config()["data"]

    @staticmethod
    def config(model_config, train_config, data_config, data_dir, strategy_name):
        """What config.json holds for these settings, as JSON reads it back; data_dir: a data
        folder, or a list of them."""
        return {"model": model_config.to_dict(), "train": train_config.to_dict(),
                "data_config": data_config.to_dict(),
                "data": [os.path.abspath(folder) for folder in folders(data_dir)],
                "strategy": strategy_name}

    def check_resume(self, config):
        """RunError naming every setting of config (Run.config) that differs from the run's
        config.json: a ModelConfig, TrainConfig or DataConfig field (but a RESUMABLE_FIELDS
        one that grows) or the list of data folders (--data: the same folders in the same
        order). The strategy may change (it decides where, not what, the run computes)."""
        stored = self.read_config()
        differences = []
        for section in SECTIONS:
            names = list(stored[section]) + [n for n in config[section]
                                             if n not in stored[section]]
            for name in names:
                old = stored[section].get(name, "absent")
                new = config[section].get(name, "absent")
                resumable = section == "train" and name in RESUMABLE_FIELDS
                shrinks = resumable and type(new) is type(old) and new < old
                grows = (resumable and type(new) is type(old) and new > old
                         and stored["train"].get("lr_schedule") != "cosine")
                if old != new and not grows:
                    note = "; --resume adds epochs, never removes them" if shrinks else ""
                    differences.append(f"{section}.{name} {new} (the run's: {old}{note})")
        if stored["data"] != config["data"]:
            differences.append(f"data (--data) {', '.join(config['data'])} (the run's: "
                               f"{', '.join(stored['data'])})")
        if differences:
            raise RunError(f"{self.path}: --resume with settings that differ from its "
                           f"config.json: {'; '.join(differences)}. Resume with the run's "
                           "settings, or train into another --out")

    def write_config(self, config):
        os.makedirs(self.path, exist_ok=True)
        atomic_write(self.config_path, lambda tmp: _write_json(tmp, config))

    # checkpoints and best.keras

    def save_checkpoint(self, model, epoch):
        """Writes the model after `epoch` (1-based) epochs, with its optimizer state."""
        os.makedirs(self.checkpoint_dir, exist_ok=True)
        atomic_write(self.checkpoint_path(epoch), model.save)

    def last_checkpoint(self, task=True):
        """(epoch, model) of the newest checkpoint that loads, or (0, None) when none does:
        model the HUM3DILTask with its optimizer state (load_task), or with task=False the
        network (load_model). Each newer one that does not load (partial, unreadable) is
        reported and passed over."""
        for epoch, path in reversed(self.checkpoints()):
            try:
                return epoch, (load_task(path) if task else load_model(path))
            except RunError as error:
                print(f"{error}; resuming from the checkpoint before it")
        return 0, None

    def set_best(self, epoch):
        """best.keras := the checkpoint of `epoch` (1-based); None removes best.keras."""
        if epoch is None:
            if os.path.exists(self.best_path):
                os.remove(self.best_path)
            return
        atomic_write(self.best_path,
                     lambda tmp: shutil.copyfile(self.checkpoint_path(epoch), tmp))

    # history.csv

    def read_history(self):
        """Rows of history.csv as dicts (an empty cell is left out), [] if absent: a cell
        written as an integer reads back as an int, any other number as a float.

        RunError naming the file and the line of a row that training does not write: a cell
        that is not a number, more or fewer cells than the header, an epoch that is not the
        row's index (epochs count 0, 1, ...)."""
        if not os.path.exists(self.history_path):
            return []
        rows = []
        try:
            with open(self.history_path, newline="", encoding="utf-8") as f:
                lines = csv.reader(f)
                header = next(lines, [])
                for cells in filter(None, lines):  # but blank lines
                    where = f"{self.history_path}: line {lines.line_num}"
                    rows.append(_history_row(header, cells, len(rows), where))
        except (UnicodeDecodeError, csv.Error) as error:
            raise RunError(f"{self.history_path}: not a CSV file ({error})") from error
        return rows

    def write_history(self, rows):
        """Replaces history.csv with rows (dicts); columns in the order they first appear."""
        columns = list(dict.fromkeys(key for row in rows for key in row))

        def write(path):
            with open(path, "w", newline="") as f:
                writer = csv.DictWriter(f, columns)
                writer.writeheader()
                writer.writerows(rows)
        atomic_write(self.history_path, write)

    def remove_temporaries(self):
        """Removes the temporaries that killed writes left: those whose writer is gone
        (module docstring)."""
        for folder in (self.path, self.checkpoint_dir):
            for name in os.listdir(folder) if os.path.isdir(folder) else ():
                match = _TEMPORARY.fullmatch(name)
                if match and not atomic_file.process_alive(int(match.group(1))):
                    os.remove(os.path.join(folder, name))


def _unusable(path, error):
    """The RunError of an OSError that keeps a process from locking the run folder path."""
    return RunError(f"{path}: cannot lock and write the run folder ({error.strerror or error})")


def _history_row(header, cells, index, where):
    """The row (Run.read_history) of the index-th line of history.csv, its csv cells; where
    names the line in a RunError."""
    if len(cells) != len(header):
        raise RunError(f"{where}: {len(cells)} cells, its header has {len(header)}")
    row = {}
    for name, text in zip(header, cells):
        if text == "":
            continue
        try:
            row[name] = int(text)
        except ValueError:
            try:
                row[name] = float(text)
            except ValueError:
                raise RunError(f"{where}: {name} {text!r} is not a number") from None
    if type(row.get("epoch")) is not int or row["epoch"] != index:
        raise RunError(f"{where}: epoch {row.get('epoch', '(none)')}, expected {index} "
                       "(epochs count 0, 1, ... a row each)")
    return row


def _write_json(path, value):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(value, f, indent=1)
