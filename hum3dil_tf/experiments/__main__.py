"""The paper's experiments on our data (Table 3 and Figure 4, left) under one training budget.

  python -m hum3dil_tf.experiments ablations --preset small --data DIR --steps 100 --lr 1e-3
  python -m hum3dil_tf.experiments sweep --preset small --data DIR --steps 100 --lr 1e-3 \\
      --lambdas 0 0.01 0.1 --fracs-3d 0.25 0.5

The budget is a number of steps (--steps, deterministic) or minutes per variant or grid cell
(--minutes-per-variant: converted once into steps by timing the full model, then the same
steps for every variant). Results go to --out (Markdown, JSON, PNG); run folders to --runs.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

from hum3dil_tf import cli  # noqa: E402
from hum3dil_tf import config as configs  # noqa: E402
from hum3dil_tf.data import default_data, schema  # noqa: E402
from hum3dil_tf.evaluation import EvaluationError  # noqa: E402
from hum3dil_tf.run import DEFAULT_RUNS_DIR, RunError  # noqa: E402
from hum3dil_tf.experiments import ablations, experiment, sweep  # noqa: E402

DEFAULT_OUT = os.path.join("docs", "experiments")
DEFAULT_RUNS = os.path.join(DEFAULT_RUNS_DIR, "experiments")
DEFAULT_STEPS = 500
# The training flags the experiments take (cli.TRAIN_FLAGS, cli.DATA_FLAGS); the others keep
# their defaults.
COMMON_FLAGS = cli.train_flags(
    "epochs", "batch_size", "learning_rate", "lr_decay_rate", "lr_schedule", "warmup_steps",
    "seed", "augment", "cache_examples",
    epochs="the steps are split into this many epochs (a val pass and a checkpoint after "
           "each, the learning rate decayed once per epoch; default 1)")
ABLATION_FLAGS = cli.train_flags("lambda_2d", "frac_3d", lambda_2d="λ of every variant but λ = 0")


def _names(text):
    names = [name for name in text.split(",") if name]
    unknown = [name for name in names if name not in ablations.VARIANTS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {','.join(ablations.VARIANTS)}, got {text!r}")
    return names


def _fraction(text):
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text}")
    return value


def _non_negative(text):
    value = float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a value >= 0, got {text}")
    return value


def _override(text):
    """FIELD=VALUE of a ModelConfig field -> (field, value of the field's type).

    Not seed: a run's Fourier features follow its --seed (ModelConfig.seeded_from)."""
    field, _, value = text.partition("=")
    if field == "seed":
        raise argparse.ArgumentTypeError("seed: the model's seed is the run's, set it with --seed")
    fields = {f.name: f for f in dataclasses.fields(configs.ModelConfig) if f.name != "seed"}
    if field not in fields or not value:
        raise argparse.ArgumentTypeError(
            f"expected FIELD=VALUE with FIELD one of {', '.join(fields)}, got {text!r}")
    default = getattr(configs.ModelConfig(), field)
    if isinstance(default, bool):
        if value not in ("true", "false"):
            raise argparse.ArgumentTypeError(f"{field}: expected true or false, got {value!r}")
        return field, value == "true"
    if isinstance(default, tuple):
        return field, tuple(int(v) for v in value.split(","))
    try:
        return field, type(default)(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{field}: expected a {type(default).__name__}, got {value!r}") from None


def parse_args(argv=None):
    """(args, TrainConfig of the flags (its steps_per_epoch is set from the budget later),
    DataConfig of the flags)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--preset", choices=sorted(configs.PRESETS), default="small")
    common.add_argument("--data", help=f"dataset folder (default: {default_data.DEFAULT_DATA_DIR}, "
                                       "generated on first use)")
    budget = common.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, help=f"training steps of each variant or grid "
                                                  f"cell (default {DEFAULT_STEPS})")
    budget.add_argument("--minutes-per-variant", type=float,
                        help="training minutes of each variant or grid cell, converted into "
                             "steps by timing the full model")
    for config_class in (configs.TrainConfig, configs.DataConfig):
        cli.add_config_flags(common, config_class, COMMON_FLAGS)
    common.set_defaults(epochs=1)  # an experiment's budget is its steps (--steps)
    common.add_argument("--set", dest="overrides", type=_override, action="append", default=[],
                        metavar="FIELD=VALUE",
                        help="override a ModelConfig field of the preset, e.g. "
                             "--set fourier_sigma=10 (repeatable)")
    common.add_argument("--jobs", type=cli.positive_int, default=1,
                        help="train this many variants or grid cells at once, each in its "
                             "own process pinned to its share of the CPUs (Linux; default 1)")
    common.add_argument("--out", default=DEFAULT_OUT, help="folder for the result files")
    common.add_argument("--runs", help=f"folder for the run folders "
                                       f"(default {DEFAULT_RUNS}/<command>)")
    add_verbose_flag(common)

    parser = argparse.ArgumentParser(prog="python -m hum3dil_tf.experiments",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_verbose_flag(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    ablation = commands.add_parser("ablations", parents=[common],
                                   help="the Table 3 variants beside the paper's numbers")
    ablation.add_argument("--variants", type=_names, default=list(ablations.VARIANTS),
                          help=f"comma-separated subset of {','.join(ablations.VARIANTS)}")
    for config_class in (configs.TrainConfig, configs.DataConfig):
        cli.add_config_flags(ablation, config_class, ABLATION_FLAGS)
    grid = commands.add_parser("sweep", parents=[common],
                               help="val error over λ x the 3D fraction of each batch")
    grid.add_argument("--lambdas", type=_non_negative, nargs="+", default=[0.0, 0.01, 0.1])
    grid.add_argument("--fracs-3d", type=_fraction, nargs="+", default=[0.25, 0.5])
    grid.set_defaults(lambda_2d=configs.TrainConfig.lambda_2d,  # for timing the full model
                      frac_3d=configs.DataConfig.frac_3d)
    args = parser.parse_args(argv)
    flags = {**COMMON_FLAGS, **ABLATION_FLAGS}
    train_config = cli.config_from_flags(parser, configs.TrainConfig, args, flags)
    data_config = cli.config_from_flags(parser, configs.DataConfig, args, flags)
    _check_mixes(parser, args, train_config, data_config, flags)
    if args.steps is None and args.minutes_per_variant is None:
        args.steps = DEFAULT_STEPS
    if args.steps is not None and (args.steps < args.epochs or args.steps % args.epochs):
        parser.error(f"--steps: expected a positive multiple of --epochs ({args.epochs}), "
                     f"got {args.steps}")
    if args.jobs > experiment.max_jobs():
        parser.error(f"--jobs: expected 1 to {experiment.max_jobs()} (one per CPU this process "
                     f"may use; more than 1 only on Linux), got {args.jobs}")
    if args.minutes_per_variant is not None and args.minutes_per_variant <= 0:
        parser.error(f"--minutes-per-variant: expected > 0, got {args.minutes_per_variant}")
    return args, train_config, data_config


def _check_mixes(parser, args, train_config, data_config, flags):
    """Ends the CLI naming the flags of the settings, or of a variant or grid cell, whose λ,
    batch size and 3D fraction cannot train together (config.check_batch_mix), before any
    trains."""
    if args.command == "sweep":
        mixes = [(f"--lambdas {lambda_2d:g} with --fracs-3d {frac_3d:g}",
                  dataclasses.replace(train_config, lambda_2d=lambda_2d),
                  dataclasses.replace(data_config, frac_3d=frac_3d))
                 for lambda_2d in args.lambdas for frac_3d in args.fracs_3d]
    else:
        with cli.flag_errors(parser, flags):
            configs.check_batch_mix(train_config, data_config)
        mixes = [(f"--variants {name} with --frac-3d {data_config.frac_3d:g}",
                  dataclasses.replace(train_config, **ablations.VARIANTS[name].train_changes),
                  data_config) for name in args.variants]
    for named, mix_train_config, mix_data_config in mixes:
        try:
            configs.check_batch_mix(mix_train_config, mix_data_config)
        except ValueError as error:
            parser.error(f"argument {named}: {error}")


def _steps(args, model_config, train_config, data_config, data_dir):
    """Training steps per variant: --steps, or --minutes-per-variant of the full model."""
    if args.minutes_per_variant is None:
        return args.steps
    seconds = experiment.seconds_per_step(model_config, train_config, data_config, data_dir)
    steps = int(args.minutes_per_variant * 60 / seconds) // args.epochs * args.epochs
    steps = max(steps, args.epochs)
    print(f"{args.minutes_per_variant:g} min per variant: {steps} steps of the full model "
          f"({seconds:.3f} s per step, validation and evaluation not included)")
    return steps


def main(argv=None):
    args, train_config, data_config = parse_args(argv)
    try:
        model_config = dataclasses.replace(configs.get_preset(args.preset),
                                           **dict(args.overrides)).seeded_from(train_config)
    except ValueError as error:
        sys.exit(f"experiments: --set: {error}")
    runs = args.runs or os.path.join(DEFAULT_RUNS, args.command)
    try:
        data_dir = args.data or default_data.ensure_default_data(seed=args.seed)
        schema.read_dataset_info(data_dir)
        steps = _steps(args, model_config, train_config, data_config, data_dir)
        train_config = dataclasses.replace(train_config, steps_per_epoch=steps // args.epochs)
        if args.command == "ablations":
            results = ablations.run_ablations(model_config, train_config, data_config, data_dir,
                                              runs, args.variants, args.jobs)
            paths = ablations.write_ablations(args.out, results, data_dir, args.preset)
            print(ablations.ablation_table(results))
        else:
            results = sweep.run_sweep(model_config, train_config, data_config, data_dir, runs,
                                      args.lambdas, args.fracs_3d, args.jobs)
            paths = sweep.write_sweep(args.out, results, data_dir, args.preset)
    except (EvaluationError, schema.DatasetError, RunError, FileNotFoundError,
            FileExistsError) as error:
        sys.exit(f"experiments: {error}")
    print("wrote " + ", ".join(str(p) for p in paths))


if __name__ == "__main__":
    main()
