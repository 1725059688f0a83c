"""Predict 3D keypoints with a trained HUM3DIL model (default: the shipped one).

  python predict.py --demo --out demo [--rig RIG]
  python predict.py --image IMG --points PTS --calibration CAL.json --boxes BOXES.json --out OUT
  python predict.py --data DIR --split test --n 8 --out OUT

--demo writes a generated frame in the formats of one's own frame (OUT/frame/) and predicts on
it. File formats and frames: docs/predict.md. A file, flag or model that cannot be used ends it
with one line and status 2; a box that cannot be predicted is reported and the others are
still predicted.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import os  # noqa: E402

from hum3dil_tf import cli, rigs  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402
from hum3dil_tf.frames import FrameInputError  # noqa: E402
from hum3dil_tf.frames.points import POINT_FORMATS  # noqa: E402
from hum3dil_tf.predict import ModelFileError, Predictor, modes  # noqa: E402

USER_ERRORS = (FileNotFoundError, FrameInputError, ModelFileError, schema.DatasetError,
               rigs.RigFileError)
OWN_FRAME_FLAGS = ("image", "points", "calibration", "boxes")


def make_parser():
    parser = argparse.ArgumentParser(prog="predict.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", help="a SavedModel folder or a .keras file (default: the "
                                        "shipped saved_models/hum3dil-synthetic/1)")
    parser.add_argument("--out", type=cli.folder_to_write, required=True,
                        help="folder for predictions.json and the pictures")
    mode = parser.add_argument_group("one mode")
    mode.add_argument("--demo", action="store_true",
                      help="a generated frame (full image, all its points, several "
                           "pedestrians), written as own-frame files, then predicted")
    mode.add_argument("--seed", type=int, default=0, help="with --demo: the frame's seed")
    mode.add_argument("--rig", help="with --demo: the rig it is seen through, a shipped one "
                                    f"({', '.join(rigs.SHIPPED_RIGS)}) or a rig file "
                                    "(docs/own_rig.md; default waymo)")
    mode.add_argument("--camera", metavar="NAME",
                      help="with --demo: the rig camera of the image (default: its first)")
    mode.add_argument("--image", type=cli.existing_file, help="the full camera image (PNG, JPEG)")
    mode.add_argument("--points", type=cli.existing_file,
                      help=f"LiDAR points [N, >=3], x, y, z first, m ({', '.join(POINT_FORMATS)})")
    mode.add_argument("--calibration", type=cli.existing_file,
                      help="camera calibration JSON (OpenCV's conventions, or a WOD camera)")
    mode.add_argument("--boxes", type=cli.existing_file,
                      help="3D boxes JSON, in the points' frame (z up)")
    mode.add_argument("--data", type=cli.existing_folder, help="a dataset folder")
    mode.add_argument("--split", default="test", choices=schema.SPLITS)
    mode.add_argument("--n", type=cli.positive_int, default=8,
                      help="with --data: the first N examples")
    add_verbose_flag(parser)
    return parser


def parse_args(parser, argv=None):
    args = parser.parse_args(argv)
    own = [name for name in OWN_FRAME_FLAGS if getattr(args, name)]
    chosen = sum([args.demo, bool(own), bool(args.data)])
    if chosen != 1:
        parser.error("expected one mode: --demo, or --image --points --calibration --boxes, "
                     "or --data")
    for flag in ("rig", "camera"):
        if getattr(args, flag) and not args.demo:
            parser.error(f"argument --{flag}: only with --demo")
    if own and len(own) < len(OWN_FRAME_FLAGS):
        missing = [f"--{name}" for name in OWN_FRAME_FLAGS if name not in own]
        parser.error(f"one's own frame needs {', '.join(missing)} too")
    return args


def _print_boxes(predictions):
    for p in predictions:
        if p.skipped:
            print(f"  {p.skipped}: skipped")
        else:
            print(f"  box {p.id}: {p.num_points} points, "
                  f"{int(p.keypoints_2d_valid.sum())} of 14 joints in the image")


def main(argv=None):
    parser = make_parser()
    args = parse_args(parser, argv)
    try:
        if args.demo:  # a bad rig or camera is named before the model loads
            rig = rigs.read_rig(args.rig or "waymo")
            if args.camera:
                rig.camera(args.camera)
        predictor = Predictor(args.model)
        if args.demo:
            files, predictions, error_cm = modes.demo(predictor, args.out, args.seed, rig,
                                                      args.camera)
            print(f"demo frame: {os.path.dirname(files['image'])} "
                  f"({', '.join(os.path.basename(path) for path in files.values())})")
            _print_boxes(predictions)
            if error_cm is not None:
                print(f"MPJPE 3D against the generated joints: {error_cm:.1f} cm")
        elif args.data:
            error_cm = modes.dataset(predictor, args.data, args.split, args.n, args.out)
            if error_cm is not None:
                print(f"MPJPE 3D of these {args.n} examples: {error_cm:.1f} cm")
        else:
            _print_boxes(modes.own_frame(predictor, args.image, args.points, args.calibration,
                                         args.boxes, args.out))
    except USER_ERRORS as error:
        cli.exit_with_error(parser, error)
    print(f"predictions: {os.path.join(args.out, 'predictions.json')}")


if __name__ == "__main__":
    main()
