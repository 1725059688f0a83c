"""The model shipped in saved_models/hum3dil-synthetic: its recipe, and the one command that
makes it from a fresh clone.

  python -m hum3dil_tf.pretrained [--out saved_models/hum3dil-synthetic] [--work build/pretrained]

generates the synthetic dataset (DATA_NUM_EXAMPLES examples, seed DATA_SEED) into WORK/data,
trains the small preset on it into WORK/run (TRAIN_CONFIG and DATA_CONFIG, fixed seed),
evaluates its best checkpoint and the mean training pose on the test split, and writes into
OUT:

  1/                          the SavedModel with `serving_default` (TF Serving serves OUT)
  hum3dil-synthetic.keras     the same weights without optimizer state (eval.py --checkpoint,
                              train.py --init-from)
  metrics.json                the test metrics of the model and of the mean-pose baseline
  MODEL_CARD.md               data, commands, commit, machine, metrics, what it is not

A killed run is continued by the same command (the data is kept, training resumes from its
last checkpoint).

  python -m hum3dil_tf.pretrained --export-only [--out saved_models/hum3dil-synthetic]

writes OUT/1/ anew from OUT's .keras weights, with the serving signature of this checkout
(after a change to its checks or preprocessing), and records the export's commit and date in
metrics.json and the card; the weights and the metrics are unchanged.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import json  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402

import keras  # noqa: E402

from hum3dil_tf import cli, devices, evaluation, export, training  # noqa: E402
from hum3dil_tf.atomic_file import atomic_write  # noqa: E402
from hum3dil_tf.config import DataConfig, TrainConfig, get_preset  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402
from hum3dil_tf.json_file import write_json  # noqa: E402
from hum3dil_tf.model import build_model  # noqa: E402
from hum3dil_tf.run import Run, load_model  # noqa: E402

NAME = "hum3dil-synthetic"
DEFAULT_DIR = os.path.join("saved_models", NAME)
KERAS_FILE = f"{NAME}.keras"
VERSION = 1
DEFAULT_WORK_DIR = os.path.join("build", "pretrained")

PRESET = "small"
DATA_NUM_EXAMPLES = 20000
DATA_SEED = 0
# About an hour of a 2-core CPU: 12,000 steps of 16 examples (12 passes of 1,000 steps over
# the 16,000 training examples), the Table 3 learning rate decayed to 0 by the cosine.
TRAIN_CONFIG = TrainConfig(lambda_2d=0.01, batch_size=16, epochs=12, steps_per_epoch=1000,
                           learning_rate=3e-4, lr_schedule="cosine", seed=0)
DATA_CONFIG = DataConfig(frac_3d=0.25, cache_examples=True)


def shipped_keras_path(model_dir=DEFAULT_DIR):
    """The .keras file of the shipped model in model_dir."""
    return os.path.join(model_dir, KERAS_FILE)


def shipped_saved_model_path(model_dir=DEFAULT_DIR):
    """The SavedModel folder of the shipped model in model_dir."""
    return os.path.join(model_dir, str(VERSION))


def generator_command(data_dir):
    return (f"python -m hum3dil_tf.data.synthetic --out {data_dir} --num {DATA_NUM_EXAMPLES} "
            f"--seed {DATA_SEED}")


def train_command(data_dir, run_dir):
    """The train.py command line that trains TRAIN_CONFIG and DATA_CONFIG (its flags that
    differ from the defaults)."""
    words = ["python train.py", f"--preset {PRESET}", f"--data {data_dir}", f"--out {run_dir}"]
    for config, flags in ((TRAIN_CONFIG, cli.TRAIN_FLAGS), (DATA_CONFIG, cli.DATA_FLAGS)):
        defaults = type(config)()
        for field, (flag, _) in flags.items():
            value = getattr(config, field)
            if value == getattr(defaults, field) and field != "lambda_2d":
                continue
            words.append(flag if isinstance(value, bool) else f"{flag} {value}")
    return " ".join(words)


def weights_only_copy(model):
    """A new, uncompiled HUM3DIL with model's config and weights (no optimizer state)."""
    copy = build_model(model.config)
    copy.set_weights(model.get_weights())
    return copy


def _commit():
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return head + (" with uncommitted changes" if dirty else "")


def _machine():
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        model = names[0] if names else model
    except OSError:
        pass
    cores = len(devices.usable_cpus())
    return f"{model}, {cores} cores, {platform.system()} {platform.machine()}"


def make(out_dir=DEFAULT_DIR, work_dir=DEFAULT_WORK_DIR):
    """Makes the shipped model (module docstring); returns its metrics.json dict."""
    data_dir, run_dir = os.path.join(work_dir, "data"), os.path.join(work_dir, "run")
    started = datetime.datetime.now(datetime.timezone.utc)
    if not os.path.exists(os.path.join(data_dir, "dataset.json")):
        from hum3dil_tf.data import synthetic
        print(f"generating the data: {generator_command(data_dir)}")
        synthetic.generate_dataset(data_dir, DATA_NUM_EXAMPLES, seed=DATA_SEED)
    model_config = get_preset(PRESET).seeded_from(TRAIN_CONFIG)
    run = Run(run_dir)
    finished = run.exists() and len(run.read_history()) >= TRAIN_CONFIG.epochs
    if not finished:
        print(f"training: {train_command(data_dir, run_dir)}")
        training.train(model_config, TRAIN_CONFIG, data_dir, run_dir, data_config=DATA_CONFIG,
                       resume=run.exists() or bool(run.checkpoints()))
    model = weights_only_copy(load_model(run.best_path))
    os.makedirs(out_dir, exist_ok=True)
    keras_path = shipped_keras_path(out_dir)
    atomic_write(keras_path, model.save)
    print(f"weights: {keras_path}")

    results = {}
    for name, predictions in (
            ("model", evaluation.predict_split(model, data_dir, "test")),
            ("mean_pose", evaluation.mean_pose_baseline(data_dir, "test", model.config))):
        results[name] = evaluation.summarize(predictions)
    saved_model = export.save_serving_model(model, out_dir, VERSION, force=True)
    print(f"SavedModel: {saved_model}")
    provenance = {
        "data": generator_command("DATA"),
        "train": train_command("DATA", "RUN"),
        "evaluate": f"python eval.py --split test --checkpoint {keras_path} --data DATA",
        "made_by": f"python -m hum3dil_tf.pretrained --out {out_dir}",
        "out": out_dir,
        "commit": _commit(), "machine": _machine(),
        "started_utc": started.strftime("%Y-%m-%d %H:%M"),
        "finished_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "keras": keras.__version__,
        "best_epoch": training.best_epoch(run.read_history()),
        "data_counts": schema.read_dataset_info(data_dir)["counts"],
        "parameters": model.count_params(),
        "model_config": dataclasses.asdict(model.config),
        "train_config": TRAIN_CONFIG.to_dict(),
        "data_config": DATA_CONFIG.to_dict(),
    }
    record = {"provenance": provenance, "test": results}
    write_json(os.path.join(out_dir, "metrics.json"), record)
    from hum3dil_tf import model_card  # matplotlib-free, but only needed here
    path = model_card.write(out_dir, record)
    print(f"model card: {path}")
    return record


def export_only(out_dir=DEFAULT_DIR):
    """Writes out_dir/1/ anew from out_dir's .keras file (module docstring); returns the
    metrics.json dict, its provenance's "exported" entry added."""
    commit = _commit()  # before the export rewrites the tracked files of out_dir
    model = load_model(shipped_keras_path(out_dir))
    saved_model = export.save_serving_model(model, out_dir, VERSION, force=True)
    print(f"SavedModel: {saved_model}")
    metrics_path = os.path.join(out_dir, "metrics.json")
    with open(metrics_path, encoding="utf-8") as f:
        record = json.load(f)
    record["provenance"]["exported"] = {
        "command": f"python -m hum3dil_tf.pretrained --export-only --out {out_dir}",
        "commit": commit, "machine": _machine(), "keras": keras.__version__,
        "utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")}
    write_json(metrics_path, record)
    from hum3dil_tf import model_card
    print(f"model card: {model_card.write(out_dir, record)}")
    return record


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m hum3dil_tf.pretrained",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=cli.folder_to_write, default=DEFAULT_DIR,
                        help="folder of the shipped model (default: %(default)s)")
    parser.add_argument("--work", type=cli.folder_to_write, default=DEFAULT_WORK_DIR,
                        help="folder for the data and the run (default: %(default)s)")
    parser.add_argument("--export-only", action="store_true",
                        help="write OUT/1/ anew from OUT's .keras file; train nothing")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    if args.export_only:
        export_only(args.out)
    else:
        make(args.out, args.work)


if __name__ == "__main__":
    main()
