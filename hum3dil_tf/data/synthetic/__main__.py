"""CLI: python -m hum3dil_tf.data.synthetic --out DIR --num N --seed S [--rig RIG] [--camera
NAME] [--workers 2] ..."""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import os  # noqa: E402

from hum3dil_tf import cli, rigs  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402
from hum3dil_tf.data.synthetic import generator  # noqa: E402

FRACTION = cli.finite_number(0.0, 1.0, high_open=True)
DISTANCE_M = cli.finite_number(0.0, low_open=True)
WEIGHT = cli.finite_number(0.0)


def dataset_folder_to_write(text):
    """The path of a folder that holds no dataset: not a file, no dataset.json, no shards."""
    cli.folder_to_write(text)
    if os.path.exists(os.path.join(text, "dataset.json")):
        raise argparse.ArgumentTypeError(f"{text} already holds a dataset (dataset.json); "
                                         "write to a new or empty folder")
    if any(schema.split_files(text, split) for split in schema.SPLITS):
        raise argparse.ArgumentTypeError(f"{text} already holds shards; write to a new or "
                                         "empty folder")
    return text


def _parser(defaults):
    parser = argparse.ArgumentParser(
        prog="python -m hum3dil_tf.data.synthetic",
        description="Writes a synthetic Waymo-like dataset of pedestrians and cyclists seen "
                    "through a rig: DIR/train, DIR/val, DIR/test (sharded TFRecords) and "
                    "DIR/dataset.json.")
    parser.add_argument("--out", type=dataset_folder_to_write, required=True,
                        help="dataset folder to write (new or empty)")
    parser.add_argument("--num", type=cli.positive_int, required=True,
                        help="number of examples in all")
    parser.add_argument("--seed", type=cli.integer_at_least(0), default=0)
    parser.add_argument("--rig", default=defaults.rig,
                        help=f"a shipped rig ({', '.join(rigs.SHIPPED_RIGS)}) or a rig file "
                             "(docs/own_rig.md; default %(default)s)")
    parser.add_argument("--camera", default=defaults.camera, metavar="NAME",
                        help="the one rig camera to render (default: each example draws one "
                             "by the rig's camera weights)")
    parser.add_argument("--workers", type=cli.positive_int, default=2,
                        help="processes (default 2)")
    parser.add_argument("--val-frac", type=FRACTION, default=defaults.val_frac,
                        help="in [0, 1), with --test-frac: val + test < 1")
    parser.add_argument("--test-frac", type=FRACTION, default=defaults.test_frac)
    parser.add_argument("--examples-per-subject", type=cli.positive_int,
                        default=defaults.examples_per_subject)
    parser.add_argument("--examples-per-shard", type=cli.positive_int,
                        default=defaults.examples_per_shard)
    parser.add_argument("--max-crop-side-px", type=cli.integer_at_least(16),
                        default=defaults.max_crop_side_px)
    parser.add_argument("--min-distance-m", type=DISTANCE_M, default=defaults.min_distance_m,
                        help="nearest person, m from the rig's reference LiDAR (default "
                             "%(default)s)")
    parser.add_argument("--mean-distance-m", type=DISTANCE_M, default=defaults.mean_distance_m,
                        help="mean distance, m (default %(default)s)")
    parser.add_argument("--max-distance-m", type=DISTANCE_M, default=defaults.max_distance_m,
                        help="farthest pedestrian, m (default %(default)s)")
    parser.add_argument("--train-mix", type=WEIGHT, nargs=3, default=defaults.train_mix,
                        metavar=("2D", "3D", "BOTH"),
                        help="relative counts (>= 0) of train examples with 2D only, 3D only "
                             "and both label sets (default: WHKP's 140211 4817 4655)")
    parser.add_argument("--label-noise", type=WEIGHT, default=defaults.label_noise,
                        metavar="SCALE",
                        help="annotation error of the labels, times the documented model "
                             "(default %(default)s; 0: exact labels; docs/paper_choices.md)")
    parser.add_argument("--cyclist-frac", type=cli.finite_number(0.0, 1.0),
                        default=defaults.cyclist_frac,
                        help="share of the examples that are cyclists, in [0, 1] (default "
                             "%(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose_flag(parser)
    return parser


def _check_together(parser, args):
    """The checks that involve more than one flag."""
    if args.val_frac + args.test_frac >= 1.0:
        parser.error(f"argument --test-frac: expected --val-frac + --test-frac < 1, got "
                     f"{args.val_frac + args.test_frac}")
    distances = (args.min_distance_m, args.mean_distance_m, args.max_distance_m)
    if not distances[0] < distances[1] < distances[2]:
        parser.error("argument --min-distance-m: expected --min-distance-m < --mean-distance-m "
                     f"< --max-distance-m, got {', '.join(map(str, distances))}")
    if not sum(args.train_mix) > 0:
        parser.error(f"argument --train-mix: expected a positive total, got {args.train_mix}")
    try:  # a bad rig file in one line, without the usage
        rig = rigs.read_rig(args.rig)
    except rigs.RigFileError as error:
        cli.exit_with_error(parser, f"argument --rig: {error}")
    if args.camera:
        try:
            rig.camera(args.camera)
        except rigs.RigFileError as error:
            cli.exit_with_error(parser, f"argument --camera: {error}")


def main(argv=None):
    defaults = generator.SyntheticConfig()
    parser = _parser(defaults)
    args = parser.parse_args(argv)
    _check_together(parser, args)
    config = dataclasses.replace(
        defaults, val_frac=args.val_frac, test_frac=args.test_frac,
        examples_per_subject=args.examples_per_subject,
        examples_per_shard=args.examples_per_shard, max_crop_side_px=args.max_crop_side_px,
        train_mix=tuple(args.train_mix), min_distance_m=args.min_distance_m,
        mean_distance_m=args.mean_distance_m, max_distance_m=args.max_distance_m,
        label_noise=args.label_noise, cyclist_frac=args.cyclist_frac, rig=args.rig,
        camera=args.camera)
    try:
        info = generator.generate_dataset(args.out, args.num, args.seed, args.workers, config,
                                          progress=not args.no_progress)
    except (generator.GenerationError, OSError) as error:
        cli.exit_with_error(parser, error)
    for split, counts in info["counts"].items():
        print(f"{split}: {counts}")


if __name__ == "__main__":
    main()
