"""Train HUM3DIL: `python train.py --lambda 0.01`. Flags map one-to-one to config fields.

A bad flag, or data or a run folder that cannot be used, ends it with one line and status 2.
"""

import argparse
import dataclasses
import os
import time

from hum3dil_tf import cli, training
from hum3dil_tf import config as configs
from hum3dil_tf.data import schema
from hum3dil_tf.data.synthetic.generator import GenerationError
from hum3dil_tf.run import RunError

# TrainConfig field -> its flag (the argparse dest is the field name).
TRAIN_FLAGS = {"lambda_2d": "--lambda", "batch_size": "--batch-size", "frac_3d": "--frac-3d",
               "epochs": "--epochs", "steps_per_epoch": "--steps-per-epoch",
               "learning_rate": "--lr", "lr_decay_rate": "--lr-decay", "seed": "--seed",
               "augment": "--augment"}
USER_ERRORS = (FileNotFoundError, FileExistsError, schema.DatasetError, RunError,
               GenerationError)


def make_parser():
    parser = argparse.ArgumentParser(prog="train.py", description=__doc__)
    parser.add_argument("--lambda", dest="lambda_2d", type=float, default=0.01,
                        help="weight of the 2D reprojection loss (px) against L3D (m), >= 0")
    parser.add_argument("--preset", choices=sorted(configs.PRESETS), default="paper")
    parser.add_argument("--data", type=cli.existing_folder,
                        help=f"dataset folder (default: {training.DEFAULT_DATA_DIR}, "
                             "generated on first use)")
    parser.add_argument("--out", type=cli.folder_to_write, help="run folder (default: runs/<time>)")
    parser.add_argument("--epochs", type=int, default=configs.TrainConfig.epochs)
    parser.add_argument("--steps-per-epoch", type=int, default=0,
                        help="0: one pass over the train split")
    parser.add_argument("--batch-size", type=int, default=configs.TrainConfig.batch_size)
    parser.add_argument("--frac-3d", type=float, default=configs.TrainConfig.frac_3d,
                        help="fraction of each batch with 3D labels (exact)")
    parser.add_argument("--lr", dest="learning_rate", type=float,
                        default=configs.TrainConfig.learning_rate)
    parser.add_argument("--lr-decay", dest="lr_decay_rate", type=float,
                        default=configs.TrainConfig.lr_decay_rate,
                        help="learning-rate factor applied once per epoch, in (0, 1]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--augment", action="store_true",
                        help="flip / point jitter / colour jitter (not in the paper; off by "
                             "default)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its last checkpoint")
    parser.add_argument("--strict", action="store_true",
                        help="stop when a record of train or val is damaged or missing")
    parser.add_argument("--strategy", choices=("default", "mirrored"), default="default")
    parser.add_argument("--synthetic-examples", type=cli.positive_int,
                        default=training.DEFAULT_SYNTHETIC_EXAMPLES,
                        help="size of the default synthetic dataset when it must be generated")
    return parser


def parse_args(parser, argv=None):
    """(args, ModelConfig, TrainConfig); a bad flag ends the CLI naming it."""
    args = parser.parse_args(argv)
    if args.resume and not args.out:
        parser.error("argument --resume: needs --out, the run folder to continue")
    try:
        train_config = configs.TrainConfig(**{field: getattr(args, field) for field in TRAIN_FLAGS})
        model_config = dataclasses.replace(configs.get_preset(args.preset), seed=args.seed)
    except ValueError as error:
        field = str(error).split(":")[0]
        parser.error(f"argument {TRAIN_FLAGS.get(field, '--preset')}: {error}")
    return args, model_config, train_config


def main(argv=None):
    parser = make_parser()
    args, model_config, train_config = parse_args(parser, argv)
    out = args.out or os.path.join(training.DEFAULT_RUNS_DIR, time.strftime("%Y%m%d-%H%M%S"))
    try:
        data_dir = args.data or training.ensure_default_data(
            num_examples=args.synthetic_examples, seed=args.seed)
        training.train(model_config, train_config, data_dir, out, resume=args.resume,
                       strategy_name=args.strategy, strict=args.strict)
    except USER_ERRORS as error:
        cli.exit_with_error(parser, error)
    print(f"run folder: {out}")


if __name__ == "__main__":
    main()
