"""CLI: python -m hum3dil_tf.data.own --frames DIR --out DATA [--split-by sequence]
[--val 0.1 --test 0.1] [--seed 0] [--match-iou 0.3] [--strict]"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402

from hum3dil_tf import cli  # noqa: E402
from hum3dil_tf.atomic_file import FileWriteError  # noqa: E402
from hum3dil_tf.data.own import convert  # noqa: E402

FRACTION = cli.finite_number(0.0, 1.0, high_open=True)


def dataset_folder_to_write(text):
    """The path of a new or empty folder (convert.check_out_dir)."""
    cli.folder_to_write(text)
    try:
        convert.check_out_dir(text)
    except convert.ConversionError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _parser(defaults):
    parser = argparse.ArgumentParser(
        prog="python -m hum3dil_tf.data.own",
        description="Turns a folder of one's own frames (one sub-folder per frame: image.*, "
                    "points.*, calibration.json, boxes.json, keypoints_2d.json, optional "
                    "keypoints_3d.json and frame.json) into a dataset: DATA/train, DATA/val, "
                    "DATA/test (sharded TFRecords) and DATA/dataset.json. Formats: "
                    "docs/conventions.md, docs/predict.md.")
    parser.add_argument("--frames", type=cli.existing_folder, required=True,
                        help="folder of frame folders")
    parser.add_argument("--out", type=dataset_folder_to_write, required=True,
                        help="dataset folder to write (new or empty)")
    parser.add_argument("--split-by", choices=convert.SPLIT_BY, default=convert.SPLIT_BY[0],
                        help="splits never cut a sequence (frame.json; a frame without one is "
                             "a sequence of its own)")
    parser.add_argument("--val", type=FRACTION, default=defaults.val_frac,
                        help="share of the frames for val, in [0, 1) (default %(default)s)")
    parser.add_argument("--test", type=FRACTION, default=defaults.test_frac,
                        help="share of the frames for test, in [0, 1) (default %(default)s)")
    parser.add_argument("--seed", type=cli.integer_at_least(0), default=defaults.seed,
                        help="of the split (default %(default)s)")
    parser.add_argument("--match-iou", type=cli.finite_number(0.0, 1.0, low_open=True),
                        default=defaults.match_iou,
                        help="least IoU of a COCO annotation's bbox with a box's projected "
                             "outline to match them (default %(default)s)")
    parser.add_argument("--strict", action="store_true",
                        help="a bad frame is an error (nothing is written) instead of skipped")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose_flag(parser)
    return parser


def main(argv=None):
    defaults = convert.ConvertOptions()
    parser = _parser(defaults)
    args = parser.parse_args(argv)
    if args.val + args.test >= 1.0:
        parser.error(f"argument --test: expected --val + --test < 1, got {args.val + args.test}")
    options = convert.ConvertOptions(val_frac=args.val, test_frac=args.test, seed=args.seed,
                                     match_iou=args.match_iou, strict=args.strict)
    try:
        summary = convert.convert_frames(args.frames, args.out, options,
                                         progress=not args.no_progress)
    except (convert.ConversionError, FileWriteError, OSError) as error:
        cli.exit_with_error(parser, error)
    for line in summary.lines():
        print(line)


if __name__ == "__main__":
    main()
