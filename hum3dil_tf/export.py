"""Export a trained HUM3DIL model: a SavedModel that TF Serving loads, and ONNX.

Layout (TF Serving's): `EXPORT_ROOT/<name>/<version>/` holds one SavedModel whose
`serving_default` signature is hum3dil_tf.serve.signature's INPUT_SPECS -> OUTPUT_SPECS
(keypoints_3d, keypoints_2d, keypoints_2d_valid); `EXPORT_ROOT/<name>/<version>.onnx` is its
ONNX conversion. A version is written into a temporary folder beside the target
(`.tmp-<pid>-*`, a name TF Serving ignores) and renamed into place, so a server watching
`EXPORT_ROOT/<name>/` never sees half of one; the temporaries of a killed export (its process
gone) go at the next export.

The serving function (its request checks and the preprocessing the graph does) is
hum3dil_tf.serve.signature's; this module writes the artefacts and checks the ONNX one.

ONNX: tf2onnx at opset ONNX_OPSET, with two handlers of our own (ONNX_HANDLERS: Erfc, which
ONNX lacks, and tf.where as ONNX Where). The ONNX graph keeps the preprocessing but not the
input checks (tf2onnx drops assertions), so an ONNX Runtime caller must send valid inputs.

Reduced precision, each checked against float32 on the same requests
(precision_change, precision_failures): a SavedModel computed in bfloat16 (precision
"mixed_bfloat16": hum3dil_tf.model.HUM3DIL's policy, the geometry and outputs float32), and
an int8 ONNX file `<version>.int8.onnx` beside the float32 one (quantize_onnx: ONNX Runtime's
dynamic quantisation of the backbone's weight products).
"""

import functools
import os
import re
import shutil
import tempfile

import keras
import numpy as np
import onnx
import onnxruntime
import tensorflow as tf
import tf2onnx

from hum3dil_tf import atomic_file
from hum3dil_tf import run as runs
from hum3dil_tf.config import PRECISIONS
from hum3dil_tf.model import with_precision
from hum3dil_tf.serve import client, rows, signature, testing

ONNX_OPSET = 18  # the first with ScatterND(reduction=min), the depth map's scatter
# Largest |ONNX Runtime - TensorFlow| accepted, per output (keypoints_2d_valid: joints of a
# batch whose validity differs). Pixels get 1e-3: near 1000 px one float32 step is 1.2e-4 px,
# so a few rounding differences already exceed 1e-4 there.
ONNX_TOLERANCE = {"keypoints_3d": 1e-4, "keypoints_2d": 1e-3, "keypoints_2d_valid": 0}
# A reduced-precision variant may move the MPJPE of labelled check examples by at most this
# from float32's, and its joints by at most SHIFT_TOLERANCE on average (labelled or
# not). On a trained small preset bfloat16 moved them 0.36 cm and 0.54 px on average, int8
# 0.27 cm and 0.40 px (docs/benchmarks.md, "Reduced precision"); int8 in the tests' networks
# of 4 to 16 channels 1.5 cm; a broken variant (int8 with 8-bit ranges on a CPU without
# VNNI) 3.5 cm and 5 px.
PRECISION_TOLERANCE = {"mpjpe_3d_cm": 0.1, "mpjpe_2d_px": 0.5}
SHIFT_TOLERANCE = {"mean_shift_3d_cm": 2.0, "mean_shift_2d_px": 4.0}
QUANTIZATIONS = ("int8",)
# Scopes of the ONNX nodes that quantize_onnx may quantise: those of HUM3DIL's layers that
# compute under its dtype policy; the geometry, the point tokens and the joint head stay
# float32 as in a bfloat16 model.
QUANTIZED_SCOPES = ("/unet/", "/backbone/")
# The ops quantised there: MatMul, not Conv (the U-Net's): with its convolutions in int8 too,
# ONNX Runtime ran the small preset 0.65x as fast as in float32 on this AVX2 machine (its
# ConvInteger is slow; docs/benchmarks.md).
QUANTIZED_OPS = ("MatMul",)
DEFAULT_EXPORT_ROOT = "saved_models"
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # no path separator, no leading dot
TEMPORARY = re.compile(r"\.tmp-(\d+)-")  # .tmp-<pid>-...: what an export writes before renaming
MAX_VERSION = 2**63 - 1  # TF Serving reads a version folder's name as an int64


class ExportError(ValueError):
    """A request export cannot carry out (bad name, version or checkpoint, an export root that
    cannot be written); the CLI prints its message as one line."""


def load_model(checkpoint=None, run=None):
    """The Keras model saved at checkpoint (a .keras file) or as run/best.keras; ExportError
    naming the file when it cannot be loaded (not a .keras archive, unreadable, another model)."""
    if (checkpoint is None) == (run is None):
        raise ValueError("give exactly one of checkpoint (a .keras file) and run (a run folder)")
    try:
        return runs.load_model(checkpoint if checkpoint is not None else runs.Run(run).best_path)
    except runs.RunError as error:
        raise ExportError(str(error)) from error


def check_name(name):
    """ExportError unless name is a plain model name (MODEL_NAME: one folder under the export
    root, no path separator, no '..')."""
    if not MODEL_NAME.fullmatch(name):
        raise ExportError(f"name: expected letters, digits, '.', '_' or '-', not starting with "
                          f"'.' (one folder under the export root), got {name!r}")


def check_version(version):
    """ExportError unless version is None (the next free one) or an integer in
    1..MAX_VERSION."""
    if version is not None and not (isinstance(version, int) and 1 <= version <= MAX_VERSION):
        raise ExportError(f"version: expected an integer in 1..{MAX_VERSION} (TF Serving's "
                          f"int64 versions), got {version!r}")


def check_export_root(model_dir):
    """ExportError unless model_dir (EXPORT_ROOT/<name>) is, or can be made, a folder that
    takes new files; nothing is left there."""
    try:
        atomic_file.check_folder_writable(model_dir, "export_root (--export-root):")
    except atomic_file.FileWriteError as error:
        raise ExportError(str(error)) from error


def _write_error(path, error):
    """The ExportError of an OSError or TensorFlow error met writing path."""
    reason = getattr(error, "message", None) or getattr(error, "strerror", None) or error
    return ExportError(f"export_root (--export-root): cannot write {path} ({reason}); "
                       "nothing was left under its name")


def check_precision(precision, onnx=False, quantize=None):
    """ExportError unless precision is one of config.PRECISIONS and quantize None or one of
    QUANTIZATIONS, with onnx; ONNX is converted from float32 only (ONNX Runtime's CPU
    kernels lack bfloat16)."""
    if precision not in PRECISIONS:
        raise ExportError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    if quantize is not None and quantize not in QUANTIZATIONS:
        raise ExportError(f"quantize: expected one of {QUANTIZATIONS}, got {quantize!r}")
    if quantize and not onnx:
        raise ExportError(f"quantize: {quantize} applies to the ONNX export; add onnx (--onnx)")
    if onnx and precision != "float32":
        raise ExportError(f"precision: ONNX is exported from float32 (int8 with quantize); "
                          f"{precision} is a SavedModel option, export it without onnx")


def next_version(model_dir):
    """1 + the largest numeric version folder in model_dir (1 when there is none)."""
    if not os.path.isdir(model_dir):
        return 1
    versions = [int(entry) for entry in os.listdir(model_dir)
                if re.fullmatch(r"\d+", entry) and os.path.isdir(os.path.join(model_dir, entry))]
    return max(versions, default=0) + 1


def _temporary_prefix(name):
    """The prefix of this process's temporaries in a model folder (TEMPORARY)."""
    return f".tmp-{os.getpid()}-{name}"


def remove_stale_temporaries(model_dir):
    """Removes the temporaries (TEMPORARY) that exports killed before renaming left in
    model_dir: those whose process is gone. Returns their names."""
    stale = []
    for entry in sorted(os.listdir(model_dir)):
        match = TEMPORARY.match(entry)
        if match and not atomic_file.process_alive(int(match.group(1))):
            path = os.path.join(model_dir, entry)
            if os.path.isdir(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
            stale.append(entry)
    return stale


def _move_into_place(temporary, target, force):
    """Renames temporary to target; an existing target is replaced only when force."""
    if os.path.exists(target):
        if not force:
            raise FileExistsError(f"{target}: exists; pass force (--force) to overwrite it")
        parent = os.path.dirname(target)
        old = tempfile.mkdtemp(prefix=_temporary_prefix("old-"), dir=parent)
        os.rename(target, os.path.join(old, "version"))
        os.rename(temporary, target)
        shutil.rmtree(old)
    else:
        os.rename(temporary, target)


def save_serving_model(model, model_dir, version=None, force=False):
    """Writes the SavedModel of model as model_dir/<version>/ (next free version by default),
    atomically, after removing stale temporaries. Returns its path."""
    check_version(version)
    check_export_root(model_dir)
    version = next_version(model_dir) if version is None else version
    target = os.path.join(model_dir, str(version))
    if os.path.exists(target) and not force:
        raise FileExistsError(f"{target}: exists; pass force (--force) to overwrite it")
    try:
        os.makedirs(model_dir, exist_ok=True)
        remove_stale_temporaries(model_dir)
        temporary = tempfile.mkdtemp(prefix=_temporary_prefix(f"{version}-"), dir=model_dir)
        os.chmod(temporary, 0o755)  # mkdtemp makes it private; a server may run as another user
    except OSError as error:
        raise _write_error(target, error) from error
    try:
        archive = keras.export.ExportArchive()
        archive.track(model)
        archive.add_endpoint(signature.SIGNATURE_NAME,
                             functools.partial(signature.serving_outputs, model),
                             input_signature=[signature.INPUT_SPECS])
        archive.write_out(temporary, verbose=False)
        _move_into_place(temporary, target, force)
    except FileExistsError:
        raise
    except (OSError, tf.errors.OpError) as error:
        raise _write_error(target, error) from error
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
    return target


def _erfc_handler(ctx, node, name, args):
    """tf2onnx handler for Erfc (exact GELU), which ONNX lacks: erfc(x) = 1 - erf(x)."""
    node.type = "Erf"
    dtype = tf2onnx.utils.map_onnx_to_numpy_type(ctx.get_dtype(node.output[0]))
    one = ctx.make_const(tf2onnx.utils.make_name(f"{name}_one"), np.ones([], dtype))
    ctx.insert_new_node_on_output("Sub", node.output[0], inputs=[one.output[0], node.output[0]])


def _select_handler(ctx, node, name, args):
    """tf2onnx handler for SelectV2 (tf.where) as ONNX Where. tf2onnx's own rewrites a float
    select as cond * x + (1 - cond) * y, which turns an infinite unselected branch into NaN."""
    node.type = "Where"


ONNX_HANDLERS = {"Erfc": (_erfc_handler, []), "SelectV2": (_select_handler, [])}


def save_onnx(saved_model_dir, onnx_path, opset=ONNX_OPSET):
    """Converts the SavedModel's serving function with tf2onnx into onnx_path, atomically.
    Raises ValueError naming the ops when tf2onnx leaves some unconverted."""
    loaded = tf.saved_model.load(saved_model_dir)  # kept alive: it owns the variables
    model_proto, _ = tf2onnx.convert.from_function(
        getattr(loaded, signature.SIGNATURE_NAME), input_signature=[signature.INPUT_SPECS],
        opset=opset, custom_op_handlers=ONNX_HANDLERS)
    try:
        onnx.checker.check_model(model_proto)
    except onnx.checker.ValidationError as error:
        raise ValueError(f"{saved_model_dir}: tf2onnx could not convert it to ONNX: {error}") \
            from error
    _write_file(onnx_path, lambda temporary: onnx.save(model_proto, temporary))
    return onnx_path


def _write_file(path, write):
    """atomic_file.atomic_write of path through an export temporary (TEMPORARY); ExportError
    when it cannot be written."""
    temporary = os.path.join(os.path.dirname(path), _temporary_prefix(os.path.basename(path)))
    try:
        atomic_file.atomic_write(path, write, temporary)
    except atomic_file.FileWriteError as error:
        raise _write_error(path, error.__cause__) from error


def onnx_differences(saved_model_dir, onnx_path, batches):
    """{output name: largest |ONNX Runtime - TensorFlow|} over batches (serving input dicts,
    hum3dil_tf.serve.signature.check_dtypes); NaN when either gives a NaN. For
    keypoints_2d_valid, the number of joints whose validity differs."""
    served = tf.saved_model.load(saved_model_dir).signatures[signature.SIGNATURE_NAME]
    session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    largest = dict.fromkeys(signature.OUTPUT_NAMES, 0.0)
    for batch in batches:
        signature.check_dtypes(batch)
        expected = served(**{name: tf.constant(value) for name, value in batch.items()})
        actual = dict(zip(signature.OUTPUT_NAMES,
                          session.run(list(signature.OUTPUT_NAMES), batch)))
        for name in signature.OUTPUT_NAMES:
            if signature.OUTPUT_SPECS[name].dtype == tf.bool:
                difference = np.sum(actual[name] != expected[name].numpy())
            else:
                difference = np.max(np.abs(actual[name] - expected[name].numpy()))
            largest[name] = float(np.maximum(largest[name], difference))  # keeps a NaN
    return largest


def check_batches(config, data=None, num_examples=4):
    """Serving input batches to compare ONNX with TensorFlow on: the first num_examples of the
    dataset folder data's test split, one batch each (crops differ in size); without data,
    two batches from the packaged rig (hum3dil_tf.serve.testing.rig_rows), one of them with
    more points than config.max_points."""
    if data is not None:
        return [rows.stack_rows([rows.inputs_from_example(example)])
                for example in rows.read_examples(data, "test", num_examples)]
    return [rows.stack_rows(testing.rig_rows(1, config.max_points // 2, seed=0)),
            rows.stack_rows(testing.rig_rows(3, config.max_points + 100, seed=1))]


def quantize_onnx(onnx_path, int8_path):
    """Writes int8_path (atomically): onnx_path with the weight MatMuls of the backbone
    (QUANTIZED_OPS with a constant weight, in QUANTIZED_SCOPES) quantised to int8 by ONNX
    Runtime's dynamic quantisation (weights per tensor, activations per call). The geometry,
    the point tokens, the joint head and so the outputs stay float32.

    reduce_range: 7-bit values, so that the u8 x s8 products of CPUs without VNNI (AVX2,
    AVX-512 before VNNI) cannot saturate their int16 sums. On the trained small preset (100
    test examples, the U-Net's convolutions quantised too) full 8-bit ranges moved the joints
    3.5 cm on average (MPJPE +0.69 cm), 7-bit ones 0.60 cm (+0.015 cm); per-channel weights
    were worse (7.7 cm); the backbone alone with 7-bit ranges 0.26 cm (-0.003 cm)."""
    from onnxruntime import quantization  # its import is slow; only an int8 export needs it

    graph = onnx.load(onnx_path).graph
    weights = {initializer.name for initializer in graph.initializer}
    nodes = [node.name for node in graph.node
             if node.op_type in QUANTIZED_OPS and any(s in node.name for s in QUANTIZED_SCOPES)
             and any(name in weights for name in node.input)]
    _write_file(int8_path, lambda temporary: quantization.quantize_dynamic(
        onnx_path, temporary, weight_type=quantization.QuantType.QInt8,
        op_types_to_quantize=list(QUANTIZED_OPS), nodes_to_quantize=nodes, reduce_range=True))
    return int8_path


def saved_model_function(saved_model_dir):
    """serving batch (NumPy) -> {output name: NumPy} of a SavedModel's serving_default."""
    served = tf.saved_model.load(saved_model_dir).signatures[signature.SIGNATURE_NAME]
    return lambda batch: {name: value.numpy() for name, value in served(
        **{key: tf.constant(value) for key, value in batch.items()}).items()}


def onnx_function(onnx_path):
    """serving batch (NumPy) -> {output name: NumPy} of an ONNX file on ONNX Runtime's CPU."""
    session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    names = list(signature.OUTPUT_NAMES)
    return lambda batch: dict(zip(names, session.run(names, batch)))


def precision_change(reference, variant, batches, examples=None):
    """How far variant's outputs move from reference's (float32) over the serving batches:
    reference, variant: serving batch -> outputs (saved_model_function, onnx_function).

    Returns {"mean_shift_3d_cm", "max_shift_3d_cm", "mean_shift_2d_px", "max_shift_2d_px"}
    (joint displacement; 2D over the joints both project validly) and, with examples (the
    parsed examples of the batches' rows, in order, e.g. labelled test examples),
    "mpjpe_3d_cm" and "mpjpe_2d_px" as {"float32", "variant", "change"}."""
    outputs = [[function(batch) for batch in batches] for function in (reference, variant)]
    joined = [{name: np.concatenate([part[name] for part in parts])
               for name in signature.OUTPUT_NAMES} for parts in outputs]
    ref, var = joined
    shift_3d_cm = 100 * np.linalg.norm(var["keypoints_3d"] - ref["keypoints_3d"], axis=-1)
    valid = ref["keypoints_2d_valid"] & var["keypoints_2d_valid"]
    shift_2d_px = np.linalg.norm(var["keypoints_2d"] - ref["keypoints_2d"], axis=-1)[valid]
    change = {"mean_shift_3d_cm": float(np.mean(shift_3d_cm)),
              "max_shift_3d_cm": float(np.max(shift_3d_cm)),
              "mean_shift_2d_px": float(np.mean(shift_2d_px)) if valid.any() else 0.0,
              "max_shift_2d_px": float(np.max(shift_2d_px)) if valid.any() else 0.0}
    if examples is not None:
        before, after = client.mpjpe(examples, ref), client.mpjpe(examples, var)
        for key in PRECISION_TOLERANCE:
            if before[key] is not None:
                change[key] = {"float32": before[key], "variant": after[key],
                               "change": after[key] - before[key]}
    return change


def precision_failures(change):
    """{figure: value} of a precision_change beyond its bound: the mean joint displacements
    beyond SHIFT_TOLERANCE and, where there were labels, the MPJPE changes (absolute) beyond
    PRECISION_TOLERANCE."""
    figures = {name: change[name] for name in SHIFT_TOLERANCE}
    figures.update({name: abs(change[name]["change"]) for name in PRECISION_TOLERANCE
                    if name in change})
    bounds = {**SHIFT_TOLERANCE, **PRECISION_TOLERANCE}
    return {name: value for name, value in figures.items()
            if not value <= bounds[name]}  # NaN fails too


def _checked_variant(path, change, what):
    """change, after removing path (a file or folder) when it fails PRECISION_TOLERANCE."""
    failed = precision_failures(change)
    if failed:
        if os.path.isdir(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
        raise ValueError(f"{path}: the {what} variant moves {failed} from float32, more than "
                         f"{PRECISION_TOLERANCE} and {SHIFT_TOLERANCE}; it was removed")
    return change


def export(checkpoint=None, run=None, export_root=DEFAULT_EXPORT_ROOT, name="hum3dil",
           version=None, force=False, onnx=False, data=None, num_examples=4,
           precision="float32", quantize=None):
    """Exports a trained model (load_model's checkpoint or run; with neither, the newest run
    under runs/, hum3dil_tf.run.Run.newest) as
    export_root/name/<version>/ and, with onnx, export_root/name/<version>.onnx checked
    against TensorFlow on check_batches (data defaults to the run's first data folder).
    precision (config.PRECISIONS): the SavedModel's dtype policy, whatever the checkpoint's;
    a mixed_bfloat16 one is checked against float32 (precision_change). quantize "int8" (with
    onnx): also export_root/name/<version>.int8.onnx (quantize_onnx), checked against the
    float32 ONNX file. ONNX is converted from a float32 SavedModel only.
    Returns a report dict; exported from a run folder with a config.json, its "trained_on"
    lists the run's data folders. Raises ExportError for a bad name, version, precision or
    checkpoint or an export root that cannot be written, FileNotFoundError for a missing
    checkpoint, FileExistsError for an existing version without force, and ValueError,
    after removing the file, when ONNX Runtime differs from TensorFlow by more than
    ONNX_TOLERANCE or a variant from float32 by more than PRECISION_TOLERANCE or
    SHIFT_TOLERANCE (precision_failures)."""
    check_name(name)
    check_version(version)
    check_precision(precision, onnx, quantize)
    check_export_root(os.path.join(export_root, name))
    if checkpoint is None and run is None:
        run = runs.Run.newest().path
    model = load_model(checkpoint, run)
    model_dir = os.path.join(export_root, name)
    saved_model_dir = save_serving_model(with_precision(model, precision), model_dir, version,
                                         force)
    report = {"saved_model": saved_model_dir, "signature": signature.SIGNATURE_NAME,
              "precision": precision}
    if run is not None and runs.Run(run).exists():
        try:
            report["trained_on"] = runs.Run(run).data_dirs()
        except runs.RunError as error:
            raise ExportError(str(error)) from error
    if precision == "float32" and not onnx:
        return report
    if data is None and "trained_on" in report:
        data = report["trained_on"][0]
    batches = check_batches(model.config, data, num_examples)
    variant = precision != "float32" or quantize
    examples = rows.read_examples(data, "test", num_examples) if data and variant else None
    checked_on = data or "the packaged rig"
    if precision != "float32":
        float32 = with_precision(model, "float32")
        reference = tf.function(functools.partial(signature.serving_outputs, float32),
                                input_signature=[signature.INPUT_SPECS])
        change = precision_change(
            lambda batch: {key: value.numpy() for key, value in reference(batch).items()},
            saved_model_function(saved_model_dir), batches, examples)
        report.update(precision_vs_float32=_checked_variant(saved_model_dir, change, precision),
                      precision_tolerance={**PRECISION_TOLERANCE, **SHIFT_TOLERANCE},
                      precision_checked_on=checked_on)
    if not onnx:
        return report
    onnx_path = save_onnx(saved_model_dir, f"{saved_model_dir}.onnx")
    differences = onnx_differences(saved_model_dir, onnx_path, batches)
    report.update(onnx=onnx_path, onnx_opset=ONNX_OPSET, onnx_max_abs_diff=differences,
                  onnx_checked_on=checked_on)
    failed = {key: value for key, value in differences.items()
              if not value <= ONNX_TOLERANCE[key]}
    if failed:
        os.remove(onnx_path)
        raise ValueError(f"{onnx_path}: ONNX Runtime differs from TensorFlow by {failed}, more "
                         f"than {ONNX_TOLERANCE}; the ONNX file was removed")
    if quantize:
        int8_path = quantize_onnx(onnx_path, f"{saved_model_dir}.{quantize}.onnx")
        change = precision_change(onnx_function(onnx_path), onnx_function(int8_path), batches,
                                  examples)
        report.update(onnx_quantized=int8_path,
                      onnx_quantized_vs_float32=_checked_variant(int8_path, change, quantize),
                      precision_tolerance={**PRECISION_TOLERANCE, **SHIFT_TOLERANCE},
                      precision_checked_on=checked_on)
    return report
