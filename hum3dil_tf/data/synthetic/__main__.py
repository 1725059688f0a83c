"""CLI: python -m hum3dil_tf.data.synthetic --out DIR --num N --seed S [--workers 2] ..."""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402

from hum3dil_tf.data.synthetic import generator  # noqa: E402


def main(argv=None):
    defaults = generator.SyntheticConfig()
    parser = argparse.ArgumentParser(
        prog="python -m hum3dil_tf.data.synthetic",
        description="Writes a synthetic Waymo-like pedestrian dataset: DIR/train, DIR/val, "
                    "DIR/test (sharded TFRecords) and DIR/dataset.json.")
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--num", type=int, required=True, help="number of examples in all")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--val-frac", type=float, default=defaults.val_frac)
    parser.add_argument("--test-frac", type=float, default=defaults.test_frac)
    parser.add_argument("--examples-per-subject", type=int, default=defaults.examples_per_subject)
    parser.add_argument("--examples-per-shard", type=int, default=defaults.examples_per_shard)
    parser.add_argument("--max-crop-side-px", type=int, default=defaults.max_crop_side_px)
    parser.add_argument("--min-distance-m", type=float, default=defaults.min_distance_m,
                        help="nearest pedestrian, m from the TOP LiDAR (default %(default)s)")
    parser.add_argument("--mean-distance-m", type=float, default=defaults.mean_distance_m,
                        help="mean distance, m (default %(default)s)")
    parser.add_argument("--max-distance-m", type=float, default=defaults.max_distance_m,
                        help="farthest pedestrian, m (default %(default)s)")
    parser.add_argument("--train-mix", type=float, nargs=3, default=defaults.train_mix,
                        metavar=("2D", "3D", "BOTH"),
                        help="relative counts of train examples with 2D only, 3D only and both "
                             "label sets (default: WHKP's 140211 4817 4655)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    config = dataclasses.replace(
        defaults, val_frac=args.val_frac, test_frac=args.test_frac,
        examples_per_subject=args.examples_per_subject,
        examples_per_shard=args.examples_per_shard, max_crop_side_px=args.max_crop_side_px,
        train_mix=tuple(args.train_mix), min_distance_m=args.min_distance_m,
        mean_distance_m=args.mean_distance_m, max_distance_m=args.max_distance_m)
    info = generator.generate_dataset(args.out, args.num, args.seed, args.workers, config,
                                      progress=not args.no_progress)
    for split, counts in info["counts"].items():
        print(f"{split}: {counts}")


if __name__ == "__main__":
    main()
