"""Inference benchmark of the HUM3DIL network: latency, throughput, FLOPs and efficiency.

python -m benchmarks.inference [--preset paper] [--batch 32] [--repeats 20] [--json PATH]
                               [--points 384] [--batch-repeats 5] [--scaling-repeats 30]
                               [--bf16 auto|on|off]

Runtimes (RUNTIMES), all on the same randomly initialised model:
  keras        model.predict_on_batch (Keras' compiled tf.function, no XLA)
  xla          tf.function(model, jit_compile=True)
  saved_model  the exported `serving_default` signature (hum3dil_tf.export), preprocessing in
               the graph
  onnxruntime  its tf2onnx conversion on ONNX Runtime's CPU execution provider
and PADDED, xla with the point tokens padded to max_points (the fixed-size computation).
Reduced precision, the same weights: INT8 (onnxruntime on the int8 file of
hum3dil_tf.export.quantize_onnx) and, where the machine computes bfloat16 natively (a GPU, or a
CPU with AMX or AVX512-BF16: benchmarks.common.cpu_bf16_support; --bf16 on forces it), BF16_RUNTIMES
(keras, xla and saved_model under the mixed_bfloat16 policy). Elsewhere bfloat16 runs
emulated, slower than float32, and is not timed: `bf16_skipped` says why and
`matmul_gflops_bf16` is null. Every row has its `precision`.
keras and xla take the model's input dict (docs/CONTRACTS.md), made beforehand by the serving
graph's own preprocessing (hum3dil_tf.serve.signature.preprocess, which keeps as many point
tokens as the request's largest point count, up to max_points); saved_model and onnxruntime
take the raw serving inputs. The inputs are pedestrians from the packaged rig
(hum3dil_tf.serve.testing.rig_rows) with --points LiDAR points each.

Latency: batch 1, --repeats calls, median and 90th percentile. Throughput: batch --batch,
examples/s over the median of --batch-repeats calls.

FLOPs are counted on the model's TensorFlow graph at the benchmarked shapes: 2 per
multiply-add of every matrix product, einsum and convolution op (CONTRACTION_OPS: plain,
depthwise and transposed convolutions). Elementwise
work (activations, normalisation, softmax, masking, the camera model) is not counted, so
efficiency = counted FLOPs x examples/s / the dense matmul rate of the row's precision
measured in the same run (benchmarks.common.matmul_gflops in float32, the best of a
measurement at the start and at the end; in bfloat16; int8_matmul_gops for int8) is the share
of the machine's matmul speed that the network turns into useful products;
efficiency_vs_peak divides by the best of those rates instead (`peak_gflops`).

Cost that follows the points (`points_scaling`): batch-1 latency of every runtime for
pedestrians with POINT_COUNTS points (--scaling-repeats calls each, the counts called in turn so
that load changes hit them alike), and the largest |difference| of its outputs from the padded
computation (keras with the point tokens padded to max_points); keras and xla are also timed
padded. `speedup_384_vs_1024` is the serving path's (saved_model).
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402

import numpy as np  # noqa: E402
import onnxruntime  # noqa: E402
import tensorflow as tf  # noqa: E402

from benchmarks import common  # noqa: E402
from hum3dil_tf import export  # noqa: E402
from hum3dil_tf.model import with_precision  # noqa: E402
from hum3dil_tf.serve import signature  # noqa: E402
from hum3dil_tf.serve.rows import stack_rows  # noqa: E402
from hum3dil_tf.serve.testing import rig_rows  # noqa: E402
from hum3dil_tf.config import get_preset  # noqa: E402
from hum3dil_tf.model import build_model  # noqa: E402

RUNTIMES = ("keras", "xla", "saved_model", "onnxruntime")
PADDED = "xla_padded"  # xla with max_points point tokens, whatever the point count
INT8 = "onnxruntime_int8"
BF16 = "mixed_bfloat16"
BF16_RUNTIMES = ("keras_bf16", "xla_bf16", "saved_model_bf16")
SERVING_PATH = "saved_model"
POINT_COUNTS = (64, 384, 1024)
MEAN_WOD_POINTS = 384
CONTRACTION_OPS = ("MatMul", "BatchMatMul", "BatchMatMulV2", "BatchMatMulV3", "Einsum", "Conv2D",
                   "DepthwiseConv2dNative", "Conv2DBackpropInput")
OUTPUT_M, OUTPUT_PX = "keypoints_3d", "keypoints_2d"  # (m), (px)


def serving_inputs(config, batch_size, num_points, seed=0):
    """Serving inputs (NumPy, hum3dil_tf.serve.signature.INPUT_SPECS) of batch_size rig
    pedestrians with num_points points each and crops of twice the model's crop size."""
    rows = rig_rows(batch_size, num_points,
                    image_size_px=(2 * config.crop_height_px, 2 * config.crop_width_px), seed=seed)
    return stack_rows(rows)


def model_inputs(config, serving, pad_to=None):
    """The model's input dict made by the serving graph's preprocessing (as many point tokens
    as the largest point count, up to max_points); with pad_to, the point tokens padded with
    masked rows to pad_to."""
    inputs = signature.preprocess({k: tf.constant(v) for k, v in serving.items()}, config)
    if pad_to is not None:
        extra = [[0, 0], [0, pad_to - inputs["points_vehicle"].shape[1]]]
        inputs.update(points_vehicle=tf.pad(inputs["points_vehicle"], extra + [[0, 0]]),
                      points_mask=tf.pad(inputs["points_mask"], extra))
    return tf.nest.map_structure(tf.identity, inputs)


def _contraction_flops(op):
    """FLOPs (2 per multiply-add) of one contraction op with static shapes."""
    output = op.outputs[0].shape
    if op.type == "Einsum":
        inputs_spec = op.get_attr("equation").decode().split("->")[0].split(",")
        sizes = {}
        for spec, tensor in zip(inputs_spec, op.inputs):
            sizes.update(zip(spec, tensor.shape.as_list()))
        return 2 * int(np.prod(list(sizes.values()), dtype=np.int64))
    if op.type == "Conv2D":
        kernel_h, kernel_w, channels_in, _ = op.inputs[1].shape.as_list()
        return 2 * output.num_elements() * kernel_h * kernel_w * channels_in
    if op.type == "DepthwiseConv2dNative":  # one kernel_h x kernel_w filter per output channel
        kernel_h, kernel_w, _, _ = op.inputs[1].shape.as_list()
        return 2 * output.num_elements() * kernel_h * kernel_w
    if op.type == "Conv2DBackpropInput":  # a transposed convolution (Keras' Conv2DTranspose)
        kernel_h, kernel_w, channels_out, _ = op.inputs[1].shape.as_list()
        return 2 * op.inputs[2].shape.num_elements() * kernel_h * kernel_w * channels_out
    a = op.inputs[0].shape
    transposed = op.get_attr("transpose_a" if op.type == "MatMul" else "adj_x")
    inner = a[-2] if transposed else a[-1]
    return 2 * output.num_elements() * inner


def _part(op_name):
    """Which part of the network an op belongs to, from its name scope. The attention
    products (QK^T, weights x V) are the einsums of an encoder layer's own scope
    (keras.ops.dot_product_attention); its dense layers have scopes of their own."""
    scopes = op_name.split("/")
    if "unet" in scopes:
        return "unet"
    if "backbone" in scopes:
        attention = scopes[-3].startswith("layer_") and scopes[-2].startswith("einsum")
        return "backbone_attention" if attention else "backbone_dense"
    return "other"


def count_flops(model, inputs):
    """{part: FLOPs} of model(inputs) over the whole batch, counted on its traced graph
    (CONTRACTION_OPS, module docstring), and "total"."""
    specs = tf.nest.map_structure(lambda value: tf.TensorSpec(value.shape, value.dtype), inputs)
    graph = tf.function(lambda x: model(x, training=False)).get_concrete_function(specs).graph
    flops = dict.fromkeys(("unet", "backbone_dense", "backbone_attention", "other"), 0)
    for op in graph.get_operations():
        if op.type in CONTRACTION_OPS:
            if not op.outputs[0].shape.is_fully_defined():
                raise ValueError(f"{op.name}: shape {op.outputs[0].shape} is not static")
            flops[_part(op.name)] += _contraction_flops(op)
    flops["total"] = sum(flops.values())
    return flops


def keras_runner(model):
    """inputs -> outputs (NumPy) through model.predict_on_batch."""
    return model.predict_on_batch


def xla_runner(model):
    """inputs -> outputs (NumPy) through a jit-compiled tf.function (one compile per shape)."""
    compiled = tf.function(lambda x: model(x, training=False), jit_compile=True)
    return lambda inputs: {k: v.numpy() for k, v in compiled(inputs).items()}


def saved_model_runner(saved_model_dir):
    """serving inputs -> outputs (NumPy) through the SavedModel's serving_default."""
    served = tf.saved_model.load(saved_model_dir).signatures[signature.SIGNATURE_NAME]
    return lambda inputs: {k: v.numpy() for k, v in served(
        **{name: tf.constant(value) for name, value in inputs.items()}).items()}


def onnx_runner(onnx_path):
    """serving inputs -> outputs (NumPy) through ONNX Runtime (CPU, one thread per core)."""
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = len(os.sched_getaffinity(0))
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = onnxruntime.InferenceSession(onnx_path, options,
                                           providers=["CPUExecutionProvider"])
    return lambda inputs: dict(zip(signature.OUTPUT_NAMES,
                                   session.run(list(signature.OUTPUT_NAMES), inputs)))


def _latency_ms(run, inputs, repeats):
    """{"p50", "p90"} in ms of `repeats` calls run(inputs)."""
    return common.percentiles_ms(common.time_calls(lambda: run(inputs), repeats))


def measure_runtime(run, latency_inputs, batch_inputs, batch_size, repeats, batch_repeats):
    """{latency_ms_p50, latency_ms_p90 (batch 1), throughput_per_s (batch batch_size)}."""
    latency = _latency_ms(run, latency_inputs, repeats)
    batch_s = np.median(common.time_calls(lambda: run(batch_inputs), batch_repeats))
    return {"latency_ms_p50": latency["p50"], "latency_ms_p90": latency["p90"],
            "throughput_per_s": float(batch_size / batch_s)}


def _max_abs_diff(outputs, reference):
    return {key: float(np.max(np.abs(outputs[key] - reference[key])))
            for key in (OUTPUT_M, OUTPUT_PX)}


def points_scaling(model, config, runners, repeats):
    """Batch-1 latency by point count (POINT_COUNTS up to max_points) of every runtime as
    served, with the largest |difference| of its outputs from the padded computation; keras
    and xla also padded to max_points."""
    counts = [n for n in POINT_COUNTS if n <= config.max_points]
    results = {"counts": counts, "max_points": config.max_points,
               "reference": "keras, point tokens padded to max_points"}
    cases = []
    for num_points in counts:
        serving = serving_inputs(config, 1, num_points, seed=1)
        served, padded = model_inputs(config, serving), model_inputs(config, serving,
                                                                     config.max_points)
        cases.append((num_points, serving, served, padded, runners["keras"](padded)))
    for name in RUNTIMES:
        run, rows = runners[name], []
        calls = [(served if name in ("keras", "xla") else serving, padded)
                 for _, serving, served, padded, _ in cases]
        timed = [inputs for inputs, _ in calls]
        if name in ("keras", "xla"):
            timed += [padded for _, padded in calls]
        seconds = common.time_interleaved([lambda x=x, run=run: run(x) for x in timed], repeats)
        for i, (num_points, _, served, _, reference) in enumerate(cases):
            latency = common.percentiles_ms(seconds[i])
            row = {"num_points": num_points, "point_tokens": int(served["points_vehicle"].shape[1]),
                   "latency_ms_p50": latency["p50"], "latency_ms_p90": latency["p90"],
                   "gflops_per_example": count_flops(model, served)["total"] / 1e9,
                   "max_abs_diff_vs_padded": _max_abs_diff(run(calls[i][0]), reference)}
            if name in ("keras", "xla"):
                row["latency_ms_p50_padded"] = common.percentiles_ms(
                    seconds[len(cases) + i])["p50"]
            rows.append(row)
        by_count = {row["num_points"]: row["latency_ms_p50"] for row in rows}
        speedup = (by_count[1024] / by_count[MEAN_WOD_POINTS]
                   if {1024, MEAN_WOD_POINTS} <= by_count.keys() else None)
        results[name] = {"by_count": rows, "speedup_384_vs_1024": speedup}
    results["speedup_384_vs_1024"] = results[SERVING_PATH]["speedup_384_vs_1024"]
    tensorflow = [row["max_abs_diff_vs_padded"] for name in ("keras", "xla", "saved_model")
                  for row in results[name]["by_count"]]
    results["max_abs_diff_vs_padded"] = max(diff[OUTPUT_M] for diff in tensorflow)
    results["max_abs_diff_vs_padded_2d_px"] = max(diff[OUTPUT_PX] for diff in tensorflow)
    return results


def bf16_skip_reason(mode="auto"):
    """None when bfloat16 is timed (mode "on", or "auto" on a GPU or a CPU with bfloat16
    instructions), else why not."""
    if mode == "on":
        return None
    if mode == "off":
        return "--bf16 off"
    if tf.config.list_physical_devices("GPU") or common.cpu_bf16_support():
        return None
    return ("this CPU has neither AMX nor AVX512-BF16: bfloat16 runs emulated, slower than "
            "float32, which stays the default")


def run_benchmark(preset, batch_size, num_points, repeats, batch_repeats, scaling_repeats,
                  work_dir, bf16="auto"):
    """All figures (the JSON written by --json); bf16: "auto", "on" or "off" (bf16_skip_reason)."""
    config = get_preset(preset)
    load_start = os.getloadavg()[0]
    matmul_start = common.matmul_gflops()
    bf16_skipped = bf16_skip_reason(bf16)
    matmul_bf16 = None if bf16_skipped else common.matmul_gflops(dtype=tf.bfloat16)
    int8_gops = common.int8_matmul_gops()
    model = build_model(config)
    sizes = (1, batch_size)
    serving = {b: serving_inputs(config, b, num_points) for b in sizes}
    served = {b: model_inputs(config, serving[b]) for b in sizes}
    padded = {b: model_inputs(config, serving[b], config.max_points) for b in sizes}
    flops = count_flops(model, served[batch_size])
    flops_padded = count_flops(model, padded[batch_size])

    print("exporting the SavedModel and ONNX ...", flush=True)
    saved_model_dir = export.save_serving_model(model, os.path.join(work_dir, "hum3dil"))
    onnx_path = export.save_onnx(saved_model_dir, f"{saved_model_dir}.onnx")
    int8_path = export.quantize_onnx(onnx_path, f"{saved_model_dir}.int8.onnx")
    runners = {"keras": keras_runner(model), "xla": xla_runner(model),
               "saved_model": saved_model_runner(saved_model_dir),
               "onnxruntime": onnx_runner(onnx_path)}
    runs = {name: (runners[name], served if name in ("keras", "xla") else serving,
                   flops["total"]) for name in RUNTIMES}
    runs[PADDED] = (runners["xla"], padded, flops_padded["total"])
    runs[INT8] = (onnx_runner(int8_path), serving, flops["total"])
    precisions = dict.fromkeys(runs, "float32")
    precisions[INT8] = "int8"
    if not bf16_skipped:
        bf16_model = with_precision(model, BF16)
        bf16_dir = export.save_serving_model(bf16_model, os.path.join(work_dir, "hum3dil_bf16"))
        for name, run, inputs in (("keras_bf16", keras_runner(bf16_model), served),
                                  ("xla_bf16", xla_runner(bf16_model), served),
                                  ("saved_model_bf16", saved_model_runner(bf16_dir), serving)):
            runs[name], precisions[name] = (run, inputs, flops["total"]), BF16
    figures = {}
    for name, (run, inputs, _) in runs.items():
        print(f"measuring {name} ...", flush=True)
        figures[name] = measure_runtime(run, inputs[1], inputs[batch_size], batch_size,
                                        repeats, batch_repeats)
        figures[name]["point_tokens"] = int(
            (padded if name == PADDED else served)[1]["points_vehicle"].shape[1])
    print("measuring the cost per point count ...", flush=True)
    scaling = points_scaling(model, config, runners, scaling_repeats)
    matmul_end = common.matmul_gflops()
    matmul = max(matmul_start, matmul_end)
    rates = {"float32": matmul, BF16: matmul_bf16, "int8": int8_gops}
    peak = max(rate for rate in rates.values() if rate is not None)
    for name, (_, _, batch_flops) in runs.items():
        figures[name]["precision"] = precisions[name]
        figures[name]["gflops_per_example"] = batch_flops / batch_size / 1e9
        useful = batch_flops / batch_size * figures[name]["throughput_per_s"] / 1e9
        figures[name]["efficiency"] = useful / rates[precisions[name]]
        figures[name]["efficiency_vs_peak"] = useful / peak
    return {
        "machine": common.machine(), "onnxruntime_version": onnxruntime.__version__,
        "onnx_opset": export.ONNX_OPSET, "preset": preset, "batch_size": batch_size,
        "num_points": num_points, "max_points": config.max_points,
        "load_average_start_end": [load_start, os.getloadavg()[0]],
        "matmul_gflops": matmul, "matmul_gflops_start_end": [matmul_start, matmul_end],
        "matmul_gflops_bf16": matmul_bf16, "bf16_skipped": bf16_skipped,
        "int8_matmul_gops": int8_gops, "peak_gflops": peak, "runtimes": list(runs),
        "model_gflops_per_example": flops["total"] / batch_size / 1e9,
        "model_gflops_per_example_by_part": {k: v / batch_size / 1e9 for k, v in flops.items()},
        "model_gflops_per_example_padded": flops_padded["total"] / batch_size / 1e9,
        "model_gflops_per_example_padded_by_part": {
            k: v / batch_size / 1e9 for k, v in flops_padded.items()},
        "best_runtime": max(RUNTIMES, key=lambda name: figures[name]["efficiency"]),
        "best_runtime_vs_peak": max(runs, key=lambda name: figures[name]["efficiency_vs_peak"]),
        **figures, "points_scaling": scaling,
    }


def print_report(figures):
    print(f"\n{figures['preset']} preset, {figures['machine']['cpu_cores']} cores "
          f"({figures['machine']['cpu_model']}); dense float32 matmul "
          f"{figures['matmul_gflops']:.0f} GFLOP/s, bfloat16 "
          f"{figures['matmul_gflops_bf16'] or 0:.0f} GFLOP/s, int8 (ONNX Runtime) "
          f"{figures['int8_matmul_gops']:.0f} GOP/s; model "
          f"{figures['model_gflops_per_example']:.2f} GFLOP per example as served "
          f"({figures['num_points']} points), {figures['model_gflops_per_example_padded']:.2f} "
          f"padded to {figures['max_points']} point tokens")
    print("GFLOP per example by part, as served: " + ", ".join(
        f"{k} {v:.2f}" for k, v in figures["model_gflops_per_example_by_part"].items()))
    if figures["bf16_skipped"]:
        print(f"bfloat16 not timed: {figures['bf16_skipped']}")
    rows = [dict(runtime=name, **figures[name]) for name in figures["runtimes"]]
    common.print_table(rows, [
        ("runtime", "runtime", "s"), ("precision", "precision", "s"),
        ("point_tokens", "point tokens", "d"),
        ("latency_ms_p50", "batch 1 p50 ms", ".1f"), ("latency_ms_p90", "p90 ms", ".1f"),
        ("throughput_per_s", f"batch {figures['batch_size']} examples/s", ".2f"),
        ("gflops_per_example", "GFLOP", ".2f"), ("efficiency", "efficiency", ".2f"),
        ("efficiency_vs_peak", "vs peak", ".2f")])
    scaling = figures["points_scaling"]
    print(f"\nbatch-1 latency by point count, as served; max |diff| from {scaling['reference']}")
    rows = [dict(row, runtime=name, diff_m=row["max_abs_diff_vs_padded"][OUTPUT_M],
                 diff_px=row["max_abs_diff_vs_padded"][OUTPUT_PX])
            for name in RUNTIMES for row in scaling[name]["by_count"]]
    common.print_table(rows, [
        ("runtime", "runtime", "s"), ("num_points", "points", "d"),
        ("latency_ms_p50", "p50 ms", ".1f"), ("latency_ms_p90", "p90 ms", ".1f"),
        ("latency_ms_p50_padded", "padded p50 ms", ".1f"),
        ("gflops_per_example", "GFLOP", ".2f"), ("diff_m", "max |diff| 3D m", ".1e"),
        ("diff_px", "2D px", ".1e")])
    for name in RUNTIMES:
        if scaling[name]["speedup_384_vs_1024"] is not None:
            print(f"{name}: 384 points {scaling[name]['speedup_384_vs_1024']:.2f}x faster "
                  "than 1024")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.inference")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--batch", type=int, default=32, help="batch size for throughput")
    parser.add_argument("--points", type=int, default=MEAN_WOD_POINTS,
                        help="LiDAR points per pedestrian in the runtime comparison")
    parser.add_argument("--repeats", type=int, default=20, help="timed batch-1 calls")
    parser.add_argument("--batch-repeats", type=int, default=5, help="timed large-batch calls")
    parser.add_argument("--scaling-repeats", type=int, default=30,
                        help="timed batch-1 calls per point count")
    parser.add_argument("--bf16", choices=("auto", "on", "off"), default="auto",
                        help="time bfloat16: auto where the machine has it natively")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hum3dil-bench-") as work_dir:
        figures = run_benchmark(args.preset, args.batch, args.points, args.repeats,
                                args.batch_repeats, args.scaling_repeats, work_dir, args.bf16)
    print_report(figures)
    if args.json:
        common.write_json(args.json, figures)


if __name__ == "__main__":
    main()
