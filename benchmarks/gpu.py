"""GPU figures: inference latency and throughput per runtime and precision,
and training examples/s, for the paper and small presets, in one run that writes its JSON.

python -m benchmarks.gpu [--json PATH] [--presets paper small] [--repeats 30]
                         [--batch-repeats 10] [--train-steps 10] [--allow-cpu]

Where TensorFlow sees no GPU it says "no GPU", measures nothing and writes a JSON with
"gpu": null (exit status 0); --allow-cpu measures anyway (to try the script on a CPU, at
--presets small).

Per preset, on one randomly initialised model (the timings do not depend on the weights):
  inference  batch-1 and batch-32 latency (p50, p90 of --repeats calls) and batch-256
             throughput (examples/s over the median of --batch-repeats calls) of keras
             (predict_on_batch), xla (tf.function, jit_compile) and saved_model (the exported
             serving_default, preprocessing included) in float32 and mixed_bfloat16, and
             onnxruntime float32 on ONNX Runtime's CUDA execution provider where the installed
             onnxruntime has it (`onnx_skipped` says why not). keras and xla take the model's
             input dict made by the serving preprocessing; pedestrians of MEAN_WOD_POINTS points
             from the packaged rig (benchmarks.inference.serving_inputs).
  training   examples/s of the training step (task.compile_for_training, as train.py) at
             --train-batch, batches padded to max_points as today's input pipeline pads
             them, per precision, over --train-steps steps after 2 untimed ones.
GOALS: the paper preset's batch-1 latency against 2 ms (the paper: 8 ms per pedestrian on an
RTX 2080), its batch-256 throughput against 2,000 pedestrians/s; `goals` holds the best
runtime's figures and whether each goal is met.
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402

import numpy as np  # noqa: E402
import onnxruntime  # noqa: E402
import tensorflow as tf  # noqa: E402

from benchmarks import common, inference  # noqa: E402
from hum3dil_tf import export  # noqa: E402
from hum3dil_tf.config import PRECISIONS, TrainConfig, get_preset  # noqa: E402
from hum3dil_tf.keypoints import NUM_JOINTS  # noqa: E402
from hum3dil_tf.model import build_model, with_precision  # noqa: E402
from hum3dil_tf.serve import signature  # noqa: E402
from hum3dil_tf.task import compile_for_training  # noqa: E402

LATENCY_BATCHES = (1, 32)
THROUGHPUT_BATCH = 256
GOALS = {"latency_ms_batch_1": 2.0, "throughput_per_s_batch_256": 2000.0}
PAPER_LATENCY_MS = 8.0  # RTX 2080, the paper
TENSORFLOW_RUNTIMES = ("keras", "xla", "saved_model")


def onnx_cuda_runner(onnx_path):
    """serving inputs -> outputs (NumPy) on ONNX Runtime's CUDA execution provider, or None
    where the installed onnxruntime lacks it."""
    if "CUDAExecutionProvider" not in onnxruntime.get_available_providers():
        return None
    session = onnxruntime.InferenceSession(onnx_path, providers=["CUDAExecutionProvider"])
    names = list(signature.OUTPUT_NAMES)
    return lambda inputs: dict(zip(names, session.run(names, inputs)))


def measure_inference(run, inputs, repeats, batch_repeats):
    """{latency_ms_batch_<b>: {p50, p90}} for LATENCY_BATCHES and throughput_per_s_batch_256
    of run over inputs ({batch size: inputs})."""
    figures = {f"latency_ms_batch_{b}": common.percentiles_ms(
        common.time_calls(lambda b=b: run(inputs[b]), repeats, warmup=3))
        for b in LATENCY_BATCHES}
    seconds = common.time_calls(lambda: run(inputs[THROUGHPUT_BATCH]), batch_repeats, warmup=2)
    figures[f"throughput_per_s_batch_{THROUGHPUT_BATCH}"] = float(
        THROUGHPUT_BATCH / np.median(seconds))
    return figures


def training_labels(batch_size):
    """Labels of the shapes the loss reads (values do not change the step's cost)."""
    rng = np.random.default_rng(0)
    return {"keypoints_3d": tf.constant(rng.normal(0, 0.3, (batch_size, NUM_JOINTS, 3)),
                                        tf.float32),
            "keypoints_3d_visibility": tf.ones([batch_size, NUM_JOINTS]),
            "keypoints_2d": tf.constant(rng.uniform(0, 1000, (batch_size, NUM_JOINTS, 2)),
                                        tf.float32),
            "keypoints_2d_visibility": tf.ones([batch_size, NUM_JOINTS])}


def training_examples_per_s(config, precision, batch_size, steps):
    """Examples/s of train_on_batch (train.py's compile) on one batch padded to max_points."""
    task = compile_for_training(build_model(config, dtype=precision), TrainConfig(),
                                steps_per_epoch=100)
    serving = inference.serving_inputs(config, batch_size, inference.MEAN_WOD_POINTS)
    x = inference.model_inputs(config, serving, config.max_points)
    y = training_labels(batch_size)
    seconds = common.time_calls(lambda: task.train_on_batch(x, y), steps, warmup=2)
    return float(batch_size / np.median(seconds))


def measure_preset(preset, work_dir, repeats, batch_repeats, train_batch, train_steps):
    """The figures of one preset (module docstring)."""
    config = get_preset(preset)
    sizes = (*LATENCY_BATCHES, THROUGHPUT_BATCH)
    serving = {b: inference.serving_inputs(config, b, inference.MEAN_WOD_POINTS) for b in sizes}
    served = {b: inference.model_inputs(config, serving[b]) for b in sizes}
    model = build_model(config)
    figures = {"inference": {}, "training_examples_per_s": {}, "train_batch": train_batch}
    onnx_path = None
    for precision in PRECISIONS:
        variant = with_precision(model, precision)
        saved_model_dir = export.save_serving_model(
            variant, os.path.join(work_dir, f"{preset}_{precision}"))
        runners = {"keras": inference.keras_runner(variant),
                   "xla": inference.xla_runner(variant),
                   "saved_model": inference.saved_model_runner(saved_model_dir)}
        for name in TENSORFLOW_RUNTIMES:
            print(f"{preset}: {name} {precision} ...", flush=True)
            inputs = served if name in ("keras", "xla") else serving
            figures["inference"][f"{name}_{precision}"] = dict(
                runtime=name, precision=precision,
                **measure_inference(runners[name], inputs, repeats, batch_repeats))
        if precision == "float32":
            onnx_path = export.save_onnx(saved_model_dir, f"{saved_model_dir}.onnx")
    run = onnx_cuda_runner(onnx_path)
    figures["onnx_skipped"] = None if run else (
        f"onnxruntime {onnxruntime.__version__} has no CUDAExecutionProvider "
        f"({onnxruntime.get_available_providers()})")
    if run:
        print(f"{preset}: onnxruntime float32 (CUDA) ...", flush=True)
        figures["inference"]["onnxruntime_float32"] = dict(
            runtime="onnxruntime", precision="float32",
            **measure_inference(run, serving, repeats, batch_repeats))
    for precision in PRECISIONS:
        print(f"{preset}: training {precision} ...", flush=True)
        figures["training_examples_per_s"][precision] = training_examples_per_s(
            config, precision, train_batch, train_steps)
    return figures


def goals(preset_figures):
    """The best runtime's batch-1 p50 and batch-256 throughput against GOALS."""
    rows = preset_figures["inference"]
    fastest = min(rows, key=lambda name: rows[name]["latency_ms_batch_1"]["p50"])
    busiest = max(rows, key=lambda name: rows[name][f"throughput_per_s_batch_{THROUGHPUT_BATCH}"])
    latency = rows[fastest]["latency_ms_batch_1"]["p50"]
    throughput = rows[busiest][f"throughput_per_s_batch_{THROUGHPUT_BATCH}"]
    return {"latency_ms_batch_1": latency, "latency_runtime": fastest,
            "latency_goal_met": latency <= GOALS["latency_ms_batch_1"],
            "paper_latency_ms": PAPER_LATENCY_MS,
            "throughput_per_s_batch_256": throughput, "throughput_runtime": busiest,
            "throughput_goal_met": throughput >= GOALS["throughput_per_s_batch_256"]}


def print_report(figures):
    for preset, result in figures["presets"].items():
        print(f"\n{preset} preset on {figures['gpu'] or 'the CPU (--allow-cpu)'}")
        rows = [dict(name=name, p1=row["latency_ms_batch_1"]["p50"],
                     p32=row["latency_ms_batch_32"]["p50"],
                     t256=row[f"throughput_per_s_batch_{THROUGHPUT_BATCH}"], **row)
                for name, row in result["inference"].items()]
        common.print_table(rows, [
            ("runtime", "runtime", "s"), ("precision", "precision", "s"),
            ("p1", "batch 1 p50 ms", ".2f"), ("p32", "batch 32 p50 ms", ".2f"),
            ("t256", f"batch {THROUGHPUT_BATCH} examples/s", ".0f")])
        if result["onnx_skipped"]:
            print(f"onnxruntime not timed: {result['onnx_skipped']}")
        print("training examples/s (batch {}): {}".format(result["train_batch"], ", ".join(
            f"{p} {v:.1f}" for p, v in result["training_examples_per_s"].items())))
    if "paper" in figures["goals"]:
        g = figures["goals"]["paper"]
        print(f"\npaper preset: batch 1 {g['latency_ms_batch_1']:.2f} ms ({g['latency_runtime']}; "
              f"goal <= {GOALS['latency_ms_batch_1']} ms, paper {PAPER_LATENCY_MS} ms on an "
              f"RTX 2080), batch {THROUGHPUT_BATCH} {g['throughput_per_s_batch_256']:.0f}/s "
              f"({g['throughput_runtime']}; goal >= {GOALS['throughput_per_s_batch_256']:.0f})")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.gpu")
    parser.add_argument("--presets", nargs="+", default=["paper", "small"])
    parser.add_argument("--repeats", type=int, default=30, help="timed latency calls")
    parser.add_argument("--batch-repeats", type=int, default=10,
                        help=f"timed batch-{THROUGHPUT_BATCH} calls")
    parser.add_argument("--train-batch", type=int, default=16)
    parser.add_argument("--train-steps", type=int, default=10, help="timed training steps")
    parser.add_argument("--allow-cpu", action="store_true",
                        help="measure even without a GPU (to try the script)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    gpus = tf.config.list_physical_devices("GPU")
    gpu = (tf.config.experimental.get_device_details(gpus[0]).get("device_name", gpus[0].name)
           if gpus else None)
    figures = {"machine": common.machine(), "gpu": gpu, "goals": {}, "presets": {},
               "onnxruntime_version": onnxruntime.__version__}
    if gpu is None and not args.allow_cpu:
        print("no GPU visible to TensorFlow: nothing measured (--allow-cpu measures anyway)")
    else:
        with tempfile.TemporaryDirectory(prefix="hum3dil-gpu-") as work_dir:
            for preset in args.presets:
                figures["presets"][preset] = measure_preset(
                    preset, work_dir, args.repeats, args.batch_repeats, args.train_batch,
                    args.train_steps)
                figures["goals"][preset] = goals(figures["presets"][preset])
        print_report(figures)
    if args.json:
        common.write_json(args.json, figures)


if __name__ == "__main__":
    main()
