"""Training benchmark: examples/s of a training step per precision x point bucketing (presets
small and paper) and of the input pipeline alone, with the peak memory of each.

python -m benchmarks.training [--presets small paper] [--data DIR] [--batch 16] [--steps 16]
                              [--point-buckets 8] [--json PATH]

Training step: Keras `fit` on the task's train_step, compiled as train.py compiles it (Adam:
hum3dil_tf.task.compile_for_training; Keras decides on XLA, and "auto" means none on a
CPU-only machine), fed the first --steps batches of the pipeline held in memory, so that it
measures the model alone: one untimed step (tracing), then the --steps batches timed.
Tracing: Keras traces the step for the first batch's shape, then once more for any shape
(tf.function's reduce_retracing), so the untimed warm-up runs two batches of different point
counts where there are. Configurations: each precision of PRECISIONS (TrainConfig.precision,
the model's Keras dtype policy) x "padded" (every batch padded to max_points, point_buckets
0) and "bucketed" (DataConfig.point_buckets = --point-buckets). Both draw their batches
with the same seed, so with --steps a multiple of batching.BUCKET_WINDOW_BATCHES they train
on the same examples with the same points, the bucketed batches only cut to fewer padding
rows.
`speedup_vs_float32_padded` is the best configuration's examples/s over float32 padded, from
the same run and data. Where the CPU has no bfloat16 matrix instructions (AMX or AVX512-BF16:
benchmarks.common.cpu_bf16_support), bfloat16 would run emulated, slower than float32: its
configurations are not timed and the figures say why (`skipped`). On a GPU they are timed.

Input pipeline: the training batches (hum3dil_tf.training.train_batches, augment on) as
training builds them, padded and bucketed, iterated without a model: --warmup-batches
untimed batches (fill the shuffle and prefetch buffers), then --pipeline-batches timed ones.
Its rate over the training step's is the headroom (goal: at least 3); during training the two
share the same cores, so the headroom there is smaller.

Peak memory: each measurement runs in a fresh spawned process and reports that process's peak
resident set size (resource.getrusage ru_maxrss), which counts TensorFlow's native buffers
(tracemalloc would see only Python's allocations). Each measurement also records the load
average before and after it and the CPU time per step: on a shared machine wall time grows
with the other jobs, CPU time hardly (cpu_time_speedup_vs_float32_padded, the best
configuration's speedup in CPU time per step).

Data: --data, by default DEFAULT_DATA when it holds a dataset (dataset.json), else
GENERATED_EXAMPLES synthetic examples generated into a temporary folder. The figures of
docs/benchmarks.md ran on `python -m hum3dil_tf.data.synthetic --out data/bench --num 2000
--seed 0`.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import functools  # noqa: E402
import multiprocessing  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from benchmarks import common  # noqa: E402

DEFAULT_DATA = os.path.join("data", "bench")  # relative to the working folder
GENERATED_EXAMPLES = 200
PRESETS = ("small", "paper")
PRECISIONS = ("float32", "mixed_bfloat16")  # TrainConfig.precision values
POINT_BUCKETS = 8  # the bucketed configurations' DataConfig.point_buckets


def _peak_rss_mib():
    """This process's peak resident set size, MiB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_seconds():
    """CPU time (user + system) this process has used, s: unlike wall time, it hardly grows
    when other jobs share the cores."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _load_average():
    """The 1-minute load average (the machine's other work during a measurement)."""
    return os.getloadavg()[0]


def pipeline_rate(data_dir, preset, batch_size, warmup_batches, batches, point_buckets=0):
    """{examples_per_s, peak_rss_mib} of the training input pipeline alone."""
    import tensorflow as tf

    from hum3dil_tf.config import DataConfig, get_preset
    from hum3dil_tf.training import train_batches

    dataset = train_batches(data_dir, get_preset(preset), batch_size,
                            DataConfig(point_buckets=point_buckets, augment=True), seed=0)
    iterator = iter(dataset)
    for _ in range(warmup_batches):
        next(iterator)
    start = time.perf_counter()
    for _ in range(batches):
        tf.nest.map_structure(lambda t: t.numpy(), next(iterator))
    seconds = time.perf_counter() - start
    return {"examples_per_s": batches * batch_size / seconds, "peak_rss_mib": _peak_rss_mib()}


def _held(batches):
    """A dataset of the batches held in memory (a point axis of several sizes is unknown in
    its spec)."""
    import tensorflow as tf

    return functools.reduce(lambda a, b: a.concatenate(b),
                            [tf.data.Dataset.from_tensors(batch) for batch in batches])


def training_step_rate(data_dir, preset, batch_size, steps, precision="float32",
                       point_buckets=0):
    """{examples_per_s, seconds_per_step, cpu_seconds_per_step, mean_points_per_batch (the
    padded point count),
    precision, point_buckets, jit_compile, load_average (before, after), peak_rss_mib} of fit
    on the first `steps` training batches, held in memory."""
    from hum3dil_tf.config import DataConfig, TrainConfig, get_preset
    from hum3dil_tf.model import build_model
    from hum3dil_tf.task import compile_for_training
    from hum3dil_tf.training import train_batches

    load_before = _load_average()
    config = get_preset(preset)
    train_config = TrainConfig(batch_size=batch_size, precision=precision)
    data_config = DataConfig(point_buckets=point_buckets, augment=True)
    batches = list(train_batches(data_dir, config, batch_size, data_config, seed=0).take(steps))
    task = compile_for_training(build_model(config, dtype=precision), train_config,
                                steps_per_epoch=1000)
    # Untimed: the first batch, and the first of another point count if there is one: Keras
    # traces the step at the first shape, then once more for any (reduce_retracing).
    points = [int(x["points_mask"].shape[1]) for x, _ in batches]
    warmup = [0] + [i for i, count in enumerate(points) if count != points[0]][:1]
    task.fit(_held([batches[i] for i in warmup]), epochs=1, steps_per_epoch=len(warmup),
              shuffle=False, verbose=0)
    start, start_cpu = time.perf_counter(), _cpu_seconds()
    task.fit(_held(batches), epochs=1, steps_per_epoch=steps, shuffle=False, verbose=0)
    seconds, cpu_seconds = time.perf_counter() - start, _cpu_seconds() - start_cpu
    return {"examples_per_s": steps * batch_size / seconds, "seconds_per_step": seconds / steps,
            "cpu_seconds_per_step": cpu_seconds / steps,
            "mean_points_per_batch": sum(points) / steps, "precision": precision,
            "point_buckets": point_buckets, "jit_compile": bool(task.jit_compile),
            "load_average": [load_before, _load_average()], "peak_rss_mib": _peak_rss_mib()}


def precision_skipped(precision):
    """Why a precision is not timed on this machine, or None: bfloat16 on a CPU-only machine
    without bfloat16 matrix instructions (common.cpu_bf16_support) would time an emulated
    path, slower than float32."""
    import tensorflow as tf

    if "bfloat16" not in precision or tf.config.list_physical_devices("GPU"):
        return None
    if common.cpu_bf16_support():
        return None
    return ("the CPU has neither AMX nor AVX512-BF16 (no amx_bf16 or avx512_bf16 in "
            "/proc/cpuinfo): bfloat16 would run emulated, slower than float32, so float32 "
            "stays the default and this configuration is not timed")


def in_fresh_process(function, *args):
    """function(*args) run in a new spawned Python process (its own peak memory)."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(function, args)


def default_data(work_dir):
    """DEFAULT_DATA when it holds a dataset, else a small synthetic one made in work_dir."""
    if os.path.exists(os.path.join(DEFAULT_DATA, "dataset.json")):
        return DEFAULT_DATA
    from hum3dil_tf.data import synthetic

    data_dir = os.path.join(work_dir, "synthetic")
    print(f"no dataset at {DEFAULT_DATA}: generating {GENERATED_EXAMPLES} synthetic examples "
          f"into {data_dir}", flush=True)
    synthetic.generate_dataset(data_dir, GENERATED_EXAMPLES, seed=0, progress=False)
    return data_dir


def run_benchmark(data_dir, presets, batch_size, steps, warmup_batches, pipeline_batches,
                  point_buckets=POINT_BUCKETS):
    figures = {"machine": common.machine(), "data": data_dir, "batch_size": batch_size,
               "steps": steps, "pipeline_batches": pipeline_batches,
               "point_buckets": point_buckets,
               "memory": "peak RSS of a fresh process per measurement (getrusage ru_maxrss)"}
    bucketings = {"padded": 0, "bucketed": point_buckets}
    for preset in presets:
        pipelines = {}
        for bucketing, buckets in bucketings.items():
            print(f"measuring the {preset} input pipeline, {bucketing} ...", flush=True)
            pipelines[bucketing] = in_fresh_process(pipeline_rate, data_dir, preset, batch_size,
                                                    warmup_batches, pipeline_batches, buckets)
        steps_figures, rates, skipped = {}, {}, {}
        for precision in PRECISIONS:
            reason = precision_skipped(precision)
            if reason:
                print(f"not timing {precision}: {reason}", flush=True)
                skipped[precision] = reason
                rates[precision] = {bucketing: None for bucketing in bucketings}
                continue
            steps_figures[precision], rates[precision] = {}, {}
            for bucketing, buckets in bucketings.items():
                print(f"measuring the {preset} training step, {precision}, {bucketing} ...",
                      flush=True)
                rate = in_fresh_process(training_step_rate, data_dir, preset, batch_size, steps,
                                        precision, buckets)
                steps_figures[precision][bucketing] = rate
                rates[precision][bucketing] = rate["examples_per_s"]
        baseline = steps_figures["float32"]["padded"]
        best = max(((precision, bucketing) for precision in steps_figures
                    for bucketing in steps_figures[precision]),
                   key=lambda key: rates[key[0]][key[1]])
        figures[preset] = {
            "training_step": baseline, "pipeline": pipelines["padded"],
            "pipeline_headroom": pipelines["padded"]["examples_per_s"]
            / baseline["examples_per_s"],
            "training_steps": steps_figures, "pipelines": pipelines,
            "examples_per_s": rates, "skipped": skipped, "best": " ".join(best),
            "speedup_vs_float32_padded": rates[best[0]][best[1]] / baseline["examples_per_s"],
            "cpu_time_speedup_vs_float32_padded": baseline["cpu_seconds_per_step"]
            / steps_figures[best[0]][best[1]]["cpu_seconds_per_step"]}
    return figures


def print_report(figures, presets):
    print(f"\nbatch {figures['batch_size']}, {figures['machine']['cpu_cores']} cores "
          f"({figures['machine']['cpu_model']}), data {figures['data']}")
    rows = []
    for preset in presets:
        for precision, by_bucketing in figures[preset]["training_steps"].items():
            for bucketing, step in by_bucketing.items():
                data = figures[preset]["pipelines"][bucketing]
                rows.append({"preset": preset, "precision": precision, "bucketing": bucketing,
                             "step": step["examples_per_s"], "step_s": step["seconds_per_step"],
                             "cpu_s": step["cpu_seconds_per_step"],
                             "points": step["mean_points_per_batch"],
                             "step_mib": step["peak_rss_mib"], "data": data["examples_per_s"],
                             "headroom": data["examples_per_s"] / step["examples_per_s"]})
    common.print_table(rows, [
        ("preset", "preset", "s"), ("precision", "precision", "s"),
        ("bucketing", "points", "s"), ("step", "train step examples/s", ".1f"),
        ("step_s", "s/step", ".2f"), ("cpu_s", "CPU s/step", ".2f"),
        ("points", "mean padded points", ".0f"),
        ("step_mib", "peak MiB", ".0f"), ("data", "pipeline examples/s", ".1f"),
        ("headroom", "pipeline / step", ".1f")])
    for preset in presets:
        print(f"{preset}: best {figures[preset]['best']}, "
              f"{figures[preset]['speedup_vs_float32_padded']:.2f}x float32 padded "
              f"({figures[preset]['cpu_time_speedup_vs_float32_padded']:.2f}x in CPU time)")
        for precision, reason in figures[preset]["skipped"].items():
            print(f"{preset}: {precision} not timed: {reason}")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.training")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--data", help=f"dataset folder (default {DEFAULT_DATA} if it holds "
                        "one, else a small generated one)")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=16,
                        help="timed training steps (a multiple of 16, the batches grouped by "
                             "point count at a time, compares the same examples)")
    parser.add_argument("--point-buckets", type=int, default=POINT_BUCKETS,
                        help="DataConfig.point_buckets of the bucketed configurations")
    parser.add_argument("--warmup-batches", type=int, default=16)
    parser.add_argument("--pipeline-batches", type=int, default=48,
                        help="timed pipeline batches (bucketed: whole windows of 16 are made "
                             "at once, so a multiple of 16)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hum3dil-bench-") as work_dir:
        data_dir = args.data or default_data(work_dir)
        figures = run_benchmark(data_dir, args.presets, args.batch, args.steps,
                                args.warmup_batches, args.pipeline_batches, args.point_buckets)
    print_report(figures, args.presets)
    if args.json:
        common.write_json(args.json, figures)


if __name__ == "__main__":
    main()
