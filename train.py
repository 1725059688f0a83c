"""Train HUM3DIL: `python train.py --lambda 0.01`. Flags map one-to-one to config fields.

A bad flag, or data or a run folder that cannot be used, ends it with one line and status 2.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402

from hum3dil_tf import atomic_file, cli, training  # noqa: E402
from hum3dil_tf import config as configs  # noqa: E402
from hum3dil_tf.data import default_data, schema  # noqa: E402
from hum3dil_tf.data.synthetic.generator import GenerationError  # noqa: E402
from hum3dil_tf.run import DEFAULT_RUNS_DIR, RunError  # noqa: E402

USER_ERRORS = (FileNotFoundError, FileExistsError, schema.DatasetError, RunError,
               GenerationError, training.InitError, atomic_file.FileWriteError)


def make_parser():
    parser = argparse.ArgumentParser(prog="train.py", description=__doc__)
    cli.add_config_flags(parser, configs.TrainConfig, cli.TRAIN_FLAGS)
    cli.add_config_flags(parser, configs.DataConfig, cli.DATA_FLAGS)
    parser.add_argument("--preset", choices=sorted(configs.PRESETS), default="paper")
    parser.add_argument("--data", type=cli.existing_folder, action="append",
                        help=f"dataset folder (default: {default_data.DEFAULT_DATA_DIR}, "
                             "generated on first use); given more than once, every batch "
                             "draws from them all (--data-weights)")
    parser.add_argument("--out", type=cli.folder_to_write, help="run folder (default: runs/<time>)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its last checkpoint")
    parser.add_argument("--init-from", type=cli.existing_file, metavar="PATH",
                        help="start from the weights of this .keras file (e.g. the shipped "
                             "saved_models/hum3dil-synthetic/hum3dil-synthetic.keras); no "
                             "optimizer state; its network must be --preset's")
    parser.add_argument("--strict", action="store_true",
                        help="stop when a record of train or val is damaged or missing")
    parser.add_argument("--strategy", choices=training.STRATEGIES, default="default",
                        help="mirrored: the devices of this machine; multi_worker: the "
                             "cluster of TF_CONFIG (docs/multi_worker.md)")
    parser.add_argument("--synthetic-examples", type=cli.positive_int,
                        default=default_data.DEFAULT_SYNTHETIC_EXAMPLES,
                        help="size of the default synthetic dataset when it must be generated")
    add_verbose_flag(parser)
    return parser


def parse_args(parser, argv=None):
    """(args, ModelConfig, TrainConfig, DataConfig); a bad flag ends the CLI naming it."""
    args = parser.parse_args(argv)
    if args.resume and args.init_from:
        parser.error("argument --init-from: not with --resume (a resumed run continues from "
                     "its own checkpoint)")
    if args.resume and not args.out:
        parser.error("argument --resume: needs --out, the run folder to continue")
    if args.strategy == "multi_worker":
        if not os.environ.get("TF_CONFIG"):
            parser.error("argument --strategy: multi_worker reads its cluster from TF_CONFIG, "
                         "which is not set (docs/multi_worker.md)")
        if not (args.data and args.out):
            parser.error("argument --strategy: multi_worker needs --data and --out, folders "
                         "that every worker reads (docs/multi_worker.md)")
        try:
            training.check_tf_config(os.environ["TF_CONFIG"])
        except ValueError as error:
            parser.error(f"argument --strategy: {error}")
    flags = {**cli.TRAIN_FLAGS, **cli.DATA_FLAGS}
    train_config = cli.config_from_flags(parser, configs.TrainConfig, args, flags)
    data_config = cli.config_from_flags(parser, configs.DataConfig, args, flags)
    cli.check_distinct_folders(parser, "--data", args.data or [])
    with cli.flag_errors(parser, flags):
        configs.check_batch_mix(train_config, data_config)
        configs.check_data_weights(data_config, len(args.data or [None]))
    model_config = configs.get_preset(args.preset).seeded_from(train_config)
    if data_config.point_buckets > model_config.max_points:
        parser.error(f"argument --point-buckets: expected at most the {args.preset} preset's "
                     f"max_points ({model_config.max_points}), got {data_config.point_buckets}")
    return args, model_config, train_config, data_config


def main(argv=None):
    parser = make_parser()
    args, model_config, train_config, data_config = parse_args(parser, argv)
    out = args.out or os.path.join(DEFAULT_RUNS_DIR, time.strftime("%Y%m%d-%H%M%S"))
    try:
        atomic_file.check_folder_writable(out, "--out")  # before the data is made or read
        data_dir = args.data or default_data.ensure_default_data(
            num_examples=args.synthetic_examples, seed=args.seed)
        training.train(model_config, train_config, data_dir, out, data_config=data_config,
                       resume=args.resume, strategy_name=args.strategy, strict=args.strict,
                       init_from=args.init_from)
    except USER_ERRORS as error:
        cli.exit_with_error(parser, error)
    print(f"run folder: {out}")


if __name__ == "__main__":
    main()
