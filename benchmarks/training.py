"""Training benchmark: examples/s of a training step (presets small and paper) and of the input
pipeline alone, with the peak memory of each.

python -m benchmarks.training [--presets small paper] [--data DIR] [--batch 16] [--steps 5]
                              [--json PATH]

Training step: Keras `fit` on the model's train_step, compiled as train.py compiles it (Adam
with hum3dil_tf.training.make_optimizer; Keras decides on XLA, and "auto" means none on a
CPU-only machine), fed one batch of the pipeline held in memory and repeated, so that it
measures the model alone: one untimed step (tracing), then --steps timed steps.

Input pipeline: hum3dil_tf.data.pipeline.build_dataset(DIR, "train", preset, batch,
training=True, augment=True) as training builds it, iterated without a model: --warmup-batches
untimed batches (fill the shuffle and prefetch buffers), then --pipeline-batches timed ones.
Its rate over the training step's is the headroom (goal: at least 3); during training the two
share the same cores, so the headroom there is smaller.

Peak memory: each measurement runs in a fresh spawned process and reports that process's peak
resident set size (resource.getrusage ru_maxrss), which counts TensorFlow's native buffers
(tracemalloc would see only Python's allocations).

Data: --data, by default DEFAULT_DATA when it holds a dataset (dataset.json), else
GENERATED_EXAMPLES synthetic examples generated into a temporary folder.
"""

import argparse
import multiprocessing
import os
import resource
import tempfile
import time

from benchmarks import common

DEFAULT_DATA = "/work/data_bench"
GENERATED_EXAMPLES = 200
PRESETS = ("small", "paper")


def _peak_rss_mib():
    """This process's peak resident set size, MiB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def pipeline_rate(data_dir, preset, batch_size, warmup_batches, batches):
    """{examples_per_s, peak_rss_mib} of the training input pipeline alone."""
    import tensorflow as tf

    from hum3dil_tf.config import get_preset
    from hum3dil_tf.data import pipeline

    dataset = pipeline.build_dataset(data_dir, "train", get_preset(preset), batch_size,
                                     training=True, augment=True, seed=0)
    iterator = iter(dataset)
    for _ in range(warmup_batches):
        next(iterator)
    start = time.perf_counter()
    for _ in range(batches):
        tf.nest.map_structure(lambda t: t.numpy(), next(iterator))
    seconds = time.perf_counter() - start
    return {"examples_per_s": batches * batch_size / seconds, "peak_rss_mib": _peak_rss_mib()}


def training_step_rate(data_dir, preset, batch_size, steps):
    """{examples_per_s, seconds_per_step, jit_compile, peak_rss_mib} of fit on one batch held
    in memory."""
    import tensorflow as tf

    from hum3dil_tf import losses
    from hum3dil_tf.config import TrainConfig, get_preset
    from hum3dil_tf.data import pipeline
    from hum3dil_tf.model import build_model
    from hum3dil_tf.training import make_optimizer

    config, train_config = get_preset(preset), TrainConfig(batch_size=batch_size)
    batch = next(iter(pipeline.build_dataset(data_dir, "train", config, batch_size,
                                             training=True, augment=True, seed=0)))
    batches = tf.data.Dataset.from_tensors(batch).repeat()
    model = build_model(config)
    model.compile(optimizer=make_optimizer(train_config, steps_per_epoch=1000),
                  loss=losses.HUM3DILLoss(train_config.lambda_2d))
    model.fit(batches, epochs=1, steps_per_epoch=1, shuffle=False, verbose=0)  # traces
    start = time.perf_counter()
    model.fit(batches, epochs=1, steps_per_epoch=steps, shuffle=False, verbose=0)
    seconds = time.perf_counter() - start
    return {"examples_per_s": steps * batch_size / seconds, "seconds_per_step": seconds / steps,
            "jit_compile": bool(model.jit_compile), "peak_rss_mib": _peak_rss_mib()}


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


def run_benchmark(data_dir, presets, batch_size, steps, warmup_batches, pipeline_batches):
    figures = {"machine": common.machine(), "data": data_dir, "batch_size": batch_size,
               "steps": steps, "pipeline_batches": pipeline_batches,
               "memory": "peak RSS of a fresh process per measurement (getrusage ru_maxrss)"}
    for preset in presets:
        print(f"measuring the {preset} input pipeline ...", flush=True)
        data_rate = in_fresh_process(pipeline_rate, data_dir, preset, batch_size,
                                     warmup_batches, pipeline_batches)
        print(f"measuring the {preset} training step ...", flush=True)
        step_rate = in_fresh_process(training_step_rate, data_dir, preset, batch_size, steps)
        figures[preset] = {"training_step": step_rate, "pipeline": data_rate,
                           "pipeline_headroom": data_rate["examples_per_s"]
                           / step_rate["examples_per_s"]}
    return figures


def print_report(figures, presets):
    print(f"\nbatch {figures['batch_size']}, {figures['machine']['cpu_cores']} cores "
          f"({figures['machine']['cpu_model']}), data {figures['data']}")
    rows = []
    for preset in presets:
        step, data = figures[preset]["training_step"], figures[preset]["pipeline"]
        rows.append({"preset": preset, "step": step["examples_per_s"],
                     "step_s": step["seconds_per_step"], "step_mib": step["peak_rss_mib"],
                     "data": data["examples_per_s"], "data_mib": data["peak_rss_mib"],
                     "headroom": figures[preset]["pipeline_headroom"]})
    common.print_table(rows, [
        ("preset", "preset", "s"), ("step", "train step examples/s", ".1f"),
        ("step_s", "s/step", ".2f"), ("step_mib", "peak MiB", ".0f"),
        ("data", "pipeline examples/s", ".1f"), ("data_mib", "peak MiB", ".0f"),
        ("headroom", "pipeline / step", ".1f")])


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.training")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--data", help=f"dataset folder (default {DEFAULT_DATA} if it holds "
                        "one, else a small generated one)")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=5, help="timed training steps")
    parser.add_argument("--warmup-batches", type=int, default=5)
    parser.add_argument("--pipeline-batches", type=int, default=30, help="timed pipeline batches")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hum3dil-bench-") as work_dir:
        data_dir = args.data or default_data(work_dir)
        figures = run_benchmark(data_dir, args.presets, args.batch, args.steps,
                                args.warmup_batches, args.pipeline_batches)
    print_report(figures, args.presets)
    if args.json:
        common.write_json(args.json, figures)


if __name__ == "__main__":
    main()
