"""Train HUM3DIL: `python train.py --lambda 0.01`. Flags map one-to-one to config fields."""

import argparse
import dataclasses
import os
import time

from hum3dil_tf import config as configs
from hum3dil_tf import training


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--lambda", dest="lambda_2d", type=float, default=0.01,
                        help="weight of the 2D reprojection loss (px) against L3D (m)")
    parser.add_argument("--preset", choices=sorted(configs.PRESETS), default="paper")
    parser.add_argument("--data", default=None,
                        help=f"dataset folder (default: {training.DEFAULT_DATA_DIR}, "
                             "generated on first use)")
    parser.add_argument("--out", default=None, help="run folder (default: runs/<time>)")
    parser.add_argument("--epochs", type=int, default=configs.TrainConfig.epochs)
    parser.add_argument("--steps-per-epoch", type=int, default=0,
                        help="0: one pass over the 2D-only examples")
    parser.add_argument("--batch-size", type=int, default=configs.TrainConfig.batch_size)
    parser.add_argument("--frac-3d", type=float, default=configs.TrainConfig.frac_3d,
                        help="fraction of each batch with 3D labels (exact)")
    parser.add_argument("--lr", type=float, default=configs.TrainConfig.learning_rate)
    parser.add_argument("--lr-decay", type=float, default=configs.TrainConfig.lr_decay_rate,
                        help="learning-rate factor applied once per epoch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--augment", action="store_true",
                        help="flip / point jitter / colour jitter (not in the paper; off by default)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its last checkpoint")
    parser.add_argument("--strategy", choices=("default", "mirrored"), default="default")
    parser.add_argument("--synthetic-examples", type=int,
                        default=training.DEFAULT_SYNTHETIC_EXAMPLES,
                        help="size of the default synthetic dataset when it must be generated")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    model_config = dataclasses.replace(configs.get_preset(args.preset), seed=args.seed)
    train_config = configs.TrainConfig(
        lambda_2d=args.lambda_2d, batch_size=args.batch_size, frac_3d=args.frac_3d,
        epochs=args.epochs, steps_per_epoch=args.steps_per_epoch, learning_rate=args.lr,
        lr_decay_rate=args.lr_decay, seed=args.seed, augment=args.augment)
    data_dir = args.data or training.ensure_default_data(
        num_examples=args.synthetic_examples, seed=args.seed)
    out = args.out or os.path.join(training.DEFAULT_RUNS_DIR, time.strftime("%Y%m%d-%H%M%S"))
    training.train(model_config, train_config, data_dir, out, resume=args.resume,
                   strategy_name=args.strategy)
    print(f"run folder: {out}")


if __name__ == "__main__":
    main()
