"""One sensor frame from any camera + LiDAR rig, as files: points, calibration, 3D boxes.

points.py reads and writes point clouds (m, in the points' frame), calibration.py the camera
(OpenCV's pinhole + Brown-Conrady model, or one camera of a WOD rig), boxes.py the 3D boxes of
the people to estimate (m, rad, in the points' frame, z up). NumPy only, no TensorFlow.
Every bad input file raises FrameInputError with a one-line message:
`SOURCE: FIELD: expected WHAT, got WHAT`.
"""

import json
import os

import numpy as np


class FrameInputError(ValueError):
    """A bad input file (points, calibration or boxes): the message is one line naming the
    file, the field and what was expected."""


def _shown(value):
    """value, short, for an error message: its JSON when that is short, else its shape."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = type(value).__name__
    if len(text) <= 60:
        return text
    return f"an array of shape {list(np.shape(np.asarray(value, dtype=object)))}"


def _numbers(value, where, expected):
    """value (a number, nested lists of numbers or an array) as a finite float64 array.

    Raises FrameInputError `where: expected EXPECTED, got ...` for anything else: strings,
    booleans, ragged lists, NaN or infinity.
    """
    try:
        leaves = np.asarray(value, dtype=object)
    except ValueError:  # ragged nested lists
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}") from None
    numeric = all(isinstance(leaf, (int, float, np.integer, np.floating))
                  and not isinstance(leaf, (bool, np.bool_)) for leaf in leaves.flat)
    if not numeric:
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}")
    array = leaves.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise FrameInputError(f"{where}: expected {expected}, got "
                              f"{np.count_nonzero(~np.isfinite(array))} non-finite values")
    return array


def _load_json(path, expected):
    """The JSON value in the file at path (expected: what it should hold, for messages).

    Raises FrameInputError when the file is missing or not UTF-8 JSON (with line and column).
    """
    if not os.path.isfile(path):
        raise FrameInputError(f"{path}: expected an existing file ({expected}), got no such file")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as error:
        raise FrameInputError(f"{path}: expected JSON ({expected}), got {error.msg} at line "
                              f"{error.lineno} column {error.colno}") from None
    except UnicodeDecodeError as error:
        raise FrameInputError(f"{path}: expected UTF-8 JSON ({expected}), got undecodable "
                              f"bytes at byte {error.start}") from None
