"""Benchmark of the synthetic generator: examples/s on both cores, and LiDAR points per
pedestrian by distance (WOD: about 384 on average, at a mean distance of about 14.5 m).

python -m benchmarks.synthetic [--num N] [--workers 2] [--seed S] [--rig RIG] [--json PATH]

The rate counts the examples made and serialized (not written to disk): "total" includes
starting the worker processes (TensorFlow import, tracing), "steady" starts at the first
example. On a machine shared with other work those rates fall short of the machine's, so the
CPU time of one example, made in this process, is measured too: `workers / cpu_s_per_example`
is the rate that many otherwise idle cores reach, and it is also given per megapixel of the
rig's images (their mean, weighted as the examples draw them) and per beam of its LiDARs.
Distance is the horizontal distance from the rig's reference LiDAR to the 3D box centre.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hum3dil_tf import rigs  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402
from hum3dil_tf.data.synthetic import generator  # noqa: E402
from hum3dil_tf.json_file import write_json  # noqa: E402

DISTANCE_BINS_M = (2, 5, 10, 15, 20, 30, 45)


def measure(num_examples, workers, seed, config):
    """Rates (examples/s) and the examples' (distance_m [n], points [n])."""
    specs = generator.plan(num_examples, seed, config)
    start = time.perf_counter()
    serialized, first = [], None
    for record in generator.serialized_examples(specs, seed, config, workers):
        serialized.append(record)
        first = first or time.perf_counter()
    end = time.perf_counter()
    laser_xy = rigs.read_rig(config.rig).reference.extrinsic[:2, 3]
    distances, points = [], []
    for record in serialized:
        example = schema.parse_example(record)
        distances.append(np.linalg.norm(example["box/3d"].numpy()[:2] - laser_xy))
        points.append(int(example["lidar/points"].shape[0]))
    rates = {"total": num_examples / (end - start),
             "steady": (num_examples - 1) / (end - first) if num_examples > 1 else float("nan")}
    return rates, np.array(distances), np.array(points)


def cpu_seconds_per_example(num_examples, seed, config):
    """CPU seconds to make and serialize one example in this process (after a warm-up)."""
    specs = generator.plan(num_examples + 2, seed + 1, config)
    list(generator.serialized_examples(specs[:2], seed + 1, config, workers=1))
    start = time.process_time()
    list(generator.serialized_examples(specs[2:], seed + 1, config, workers=1))
    return (time.process_time() - start) / num_examples


def rig_size(rig):
    """(megapixels of the rig's images, mean weighted by camera weight; beams of all its
    LiDARs)."""
    weights = np.array([cam.weight for cam in rig.cameras.values()])
    megapixels = np.array([cam.width * cam.height / 1e6 for cam in rig.cameras.values()])
    beams = sum(len(laser.beam_inclinations_rad) for laser in rig.lidars.values())
    return float(np.sum(weights * megapixels) / weights.sum()), int(beams)


def summarize(rates, distances, points, workers):
    bins = []
    for low, high in zip(DISTANCE_BINS_M[:-1], DISTANCE_BINS_M[1:]):
        inside = (distances >= low) & (distances < high)
        bins.append({"from_m": low, "to_m": high, "examples": int(inside.sum()),
                     "mean_points": float(points[inside].mean()) if inside.any() else None})
    return {"workers": workers, "examples": int(len(points)),
            "examples_per_s_total": rates["total"], "examples_per_s_steady": rates["steady"],
            "mean_points": float(points.mean()), "mean_distance_m": float(distances.mean()),
            "zero_point_fraction": float(np.mean(points == 0)), "by_distance": bins}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.synthetic")
    parser.add_argument("--num", type=int, default=1000, help="examples to make")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rig", default="waymo", help="a shipped rig or a rig file")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    config = dataclasses.replace(generator.SyntheticConfig(), rig=args.rig)
    summary = summarize(*measure(args.num, args.workers, args.seed, config), args.workers)
    cpu_s = cpu_seconds_per_example(min(args.num, 100), args.seed, config)
    megapixels, beams = rig_size(rigs.read_rig(args.rig))
    summary.update(rig=args.rig, cpu_s_per_example=cpu_s,
                   examples_per_s_idle_cores=args.workers / cpu_s, image_megapixels=megapixels,
                   beams=beams, cpu_s_per_example_per_megapixel=cpu_s / megapixels,
                   cpu_s_per_example_per_beam=cpu_s / beams)
    print(f"rig {args.rig}: {megapixels:.2f} megapixels an image, {beams} beams")
    print(f"{summary['examples']} examples, {args.workers} workers: "
          f"{summary['examples_per_s_total']:.1f} examples/s in all, "
          f"{summary['examples_per_s_steady']:.1f} examples/s after start-up")
    print(f"CPU time {1e3 * cpu_s:.1f} ms an example: {args.workers / cpu_s:.1f} examples/s on "
          f"{args.workers} idle cores; {1e3 * cpu_s / megapixels:.1f} ms per megapixel, "
          f"{1e3 * cpu_s / beams:.3f} ms per beam")
    print(f"mean points per pedestrian {summary['mean_points']:.0f} (WOD: ~384) at a mean "
          f"distance of {summary['mean_distance_m']:.1f} m (WOD: ~14.5 m); "
          f"{100 * summary['zero_point_fraction']:.1f}% with no point")
    print("distance (m)   examples   mean points")
    for b in summary["by_distance"]:
        mean = "-" if b["mean_points"] is None else f"{b['mean_points']:.0f}"
        print(f"{b['from_m']:>4}-{b['to_m']:<4}     {b['examples']:>8}   {mean:>11}")
    if args.json:
        write_json(args.json, summary)


if __name__ == "__main__":
    main()
