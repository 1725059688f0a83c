"""Helpers shared by the benchmarks: the machine, wall-clock timing, the dense matmul rate,
tables and JSON files."""

import datetime
import os
import platform
import time

import numpy as np
import tensorflow as tf

from hum3dil_tf import json_file

MATMUL_SIZE = 2048
# /proc/cpuinfo flags of the CPUs' bfloat16 matrix instructions, the fastest first: AMX tiles
# (Sapphire Rapids and later), AVX512-BF16 dot products (Cooper Lake, Zen 4 and later).
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def machine():
    """The machine and software the figures come from: CPU model, cores usable, date (UTC),
    library versions, the CPU's bfloat16 instructions (cpu_bf16_support) and GPUs seen by
    TensorFlow."""
    cpu_model = platform.processor() or "unknown"
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu_model = names[0] if names else cpu_model
    import keras  # imported here: only for its version
    return {"cpu_model": cpu_model, "cpu_cores": len(os.sched_getaffinity(0)),
            "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "python": platform.python_version(), "tensorflow": tf.__version__,
            "keras": keras.__version__, "cpu_bf16": cpu_bf16_support(),
            "gpus": [device.name for device in tf.config.list_physical_devices("GPU")]}


def cpu_flags(path="/proc/cpuinfo"):
    """The CPU's feature flags (the first "flags" line of /proc/cpuinfo); empty where there
    is none (not Linux)."""
    if not os.path.exists(path):
        return set()
    with open(path) as f:
        for line in f:
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    return set()


def cpu_bf16_support(flags=None):
    """The CPU's bfloat16 matrix instructions ("amx_bf16", "avx512_bf16"), the best first:
    [] where it has neither (e.g. AVX2 only), so that bfloat16 runs emulated and slower than
    float32. flags: a set of CPU flags (default: cpu_flags())."""
    flags = cpu_flags() if flags is None else flags
    return [name for name in BF16_CPU_FLAGS if name in flags]


def time_calls(function, repeats, warmup=1):
    """Wall-clock seconds [repeats] of function() after `warmup` untimed calls. function must
    return only when its work is done (e.g. by fetching its result as NumPy)."""
    for _ in range(warmup):
        function()
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        seconds.append(time.perf_counter() - start)
    return np.array(seconds)


def time_interleaved(functions, repeats, warmup=1):
    """Wall-clock seconds [len(functions), repeats] of the functions called in turn, one
    round after another, so that a change in the machine's load affects them all alike."""
    for _ in range(warmup):
        for function in functions:
            function()
    seconds = np.zeros([len(functions), repeats])
    for r in range(repeats):
        for i, function in enumerate(functions):
            start = time.perf_counter()
            function()
            seconds[i, r] = time.perf_counter() - start
    return seconds


def percentiles_ms(seconds):
    """{"p50", "p90"} of a sample of durations (s), in ms."""
    return {"p50": float(np.percentile(seconds, 50) * 1e3),
            "p90": float(np.percentile(seconds, 90) * 1e3)}


def matmul_gflops(size=MATMUL_SIZE, repeats=10, dtype=tf.float32):
    """The machine's dense matmul rate (GFLOP/s) in dtype (float32 or bfloat16): the best of
    `repeats` timed tf.linalg.matmul of two size x size matrices (2 size^3 FLOPs each)."""
    rng = np.random.default_rng(0)
    a, b = (tf.constant(rng.standard_normal((size, size)), dtype) for _ in range(2))
    product = tf.function(tf.linalg.matmul)
    seconds = time_calls(lambda: product(a, b).numpy(), repeats, warmup=2)
    return 2 * size**3 / seconds.min() / 1e9


def int8_matmul_gops(size=MATMUL_SIZE, repeats=10):
    """ONNX Runtime's dense int8 matmul rate on the CPU (GOP/s, 2 per multiply-add): the best
    of `repeats` timed MatMulInteger of a uint8 size x size activation by an int8 weight (the
    op of an int8 ONNX model: hum3dil_tf.export.quantize_onnx)."""
    import onnx
    import onnxruntime
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    weight = numpy_helper.from_array(rng.integers(-128, 128, (size, size), np.int8), "b")
    graph = helper.make_graph(
        [helper.make_node("MatMulInteger", ["a", "b"], ["y"])], "int8_matmul",
        [helper.make_tensor_value_info("a", TensorProto.UINT8, [size, size])],
        [helper.make_tensor_value_info("y", TensorProto.INT32, [size, size])], [weight])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = len(os.sched_getaffinity(0))
    session = onnxruntime.InferenceSession(onnx.ModelProto.SerializeToString(model), options,
                                           providers=["CPUExecutionProvider"])
    a = rng.integers(0, 256, (size, size), np.uint8)
    seconds = time_calls(lambda: session.run(None, {"a": a}), repeats, warmup=2)
    return 2 * size**3 / seconds.min() / 1e9


def print_table(rows, columns):
    """Prints rows (dicts) as an aligned table; columns: (key, header, format) triples,
    format a str.format spec such as ".1f"; None values print as '-'."""
    cells = [[header for _, header, _ in columns]]
    for row in rows:
        cells.append(["-" if row.get(key) is None else format(row[key], spec)
                      for key, _, spec in columns])
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    for i, line in enumerate(cells):
        print("  ".join(cell.rjust(width) if i and j else cell.ljust(width)
                        for j, (cell, width) in enumerate(zip(line, widths))))


def write_json(path, figures):
    """Writes figures (a JSON-compatible dict) to path, creating its folder."""
    folder = os.path.dirname(path)
    if folder:
        os.makedirs(folder, exist_ok=True)
    json_file.write_json(path, figures)
