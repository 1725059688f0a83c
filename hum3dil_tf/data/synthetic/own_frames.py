"""CLI: python -m hum3dil_tf.data.synthetic.own_frames --rig RIG --out DIR --num N --seed S

Writes N generated whole frames seen through a rig as a folder of one's own frames
(DIR/frame-00000/, ...: frame.write_own_frame's files, with COCO 2D keypoints as a 2D pose
detector writes them, annotation error included), for `python -m hum3dil_tf.data.own`: a
stand-in for the frames of one's own rig, with labels known exactly. Frame k is make_frame's
frame of seed S * 1_000_000 + k, so a folder's frames do not depend on how many workers made
them.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import concurrent.futures  # noqa: E402
import multiprocessing  # noqa: E402
import os  # noqa: E402

import tqdm  # noqa: E402

from hum3dil_tf import cli, rigs  # noqa: E402
from hum3dil_tf.data.synthetic import frame as frame_lib, generator  # noqa: E402

SEED_STRIDE = 1_000_000  # frame k of seed S is make_frame's seed S * SEED_STRIDE + k


def write_frame_folder(job):
    """Writes frame k (job: out_dir, rig name or file, k, seed, camera, pedestrians, label
    noise, with_3d) as DIR/frame-<k>; returns its folder."""
    out_dir, rig, k, seed, camera, pedestrians, label_noise, with_3d = job
    frame = frame_lib.make_frame(seed * SEED_STRIDE + k, pedestrians, rig=generator.load_rig(rig),
                                 camera=camera, label_noise=label_noise)
    return frame_lib.write_own_frame(os.path.join(out_dir, f"frame-{k:05d}"), frame,
                                     with_3d=with_3d)


def _parser():
    parser = argparse.ArgumentParser(prog="python -m hum3dil_tf.data.synthetic.own_frames",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", default="waymo",
                        help=f"a shipped rig ({', '.join(rigs.SHIPPED_RIGS)}) or a rig file")
    parser.add_argument("--camera", metavar="NAME", help="the rig camera (default: its first)")
    parser.add_argument("--out", type=cli.folder_to_write, required=True,
                        help="folder of frame folders to write (new or empty)")
    parser.add_argument("--num", type=cli.positive_int, required=True, help="frames")
    parser.add_argument("--seed", type=cli.integer_at_least(0), default=0)
    parser.add_argument("--pedestrians", type=cli.positive_int, default=5,
                        help="people a frame (default %(default)s)")
    parser.add_argument("--label-noise", type=cli.finite_number(0.0), default=1.0,
                        metavar="SCALE", help="annotation error of the 2D keypoints, times the "
                                              "generator's model (default %(default)s)")
    parser.add_argument("--with-3d", action="store_true",
                        help="also write keypoints_3d.json (the exact joints)")
    parser.add_argument("--workers", type=cli.positive_int, default=2)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose_flag(parser)
    return parser


def main(argv=None):
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        rig = rigs.read_rig(args.rig)
        if args.camera:
            rig.camera(args.camera)
    except rigs.RigFileError as error:
        cli.exit_with_error(parser, f"argument --rig: {error}")
    if os.path.isdir(args.out) and os.listdir(args.out):
        cli.exit_with_error(parser, f"argument --out: {args.out} is not empty")
    jobs = [(args.out, args.rig, k, args.seed, args.camera, args.pedestrians, args.label_noise,
             args.with_3d) for k in range(args.num)]
    progress = tqdm.tqdm(total=args.num, desc="frames", unit="frame", disable=args.no_progress)
    if args.workers == 1:
        for job in jobs:
            write_frame_folder(job)
            progress.update()
    else:
        # Workers from a fork server, not forks of this process, whose TensorFlow has started.
        context = multiprocessing.get_context("forkserver")
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            for _ in pool.map(write_frame_folder, jobs):
                progress.update()
    progress.close()
    print(f"{args.num} frames: {args.out}")


if __name__ == "__main__":
    main()
