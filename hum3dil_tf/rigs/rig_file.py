"""A rig file: the cameras and LiDARs of one vehicle or robot, as the synthetic generator renders
through them (docs/own_rig.md has the format with an example).

Rig frame: x forward, y left, z up (m), origin on the ground under the rig (people stand on
z = 0); the frame of a rig's points, boxes and 3D keypoints (for a WOD rig: the vehicle frame).

A file is one JSON object:
  `cameras`: {name: camera} (at least one), in either of calibration.json's two forms:
    OpenCV: `camera_matrix` 3x3 [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (px, first pixel's centre
      at 0), `dist_coeffs` 4 or 5 (k1, k2, p1, p2[, k3]; absent: none), `image_size` [width,
      height], `T_camera_from_rig` 4x4 (rig -> OpenCV camera frame: x right, y down, z forward);
    WOD: `intrinsic` [9] (WOD's pixels: a pixel's corner at 0), `extrinsic` 4x4 (WOD camera frame
      -> rig), `width`, `height`; its values are used as given, bit for bit.
    Optional: `weight` (> 0, default 1: each example draws its camera by weight),
    `rolling_shutter` (absent or null: a global shutter; else `direction` (top_to_bottom,
    left_to_right, bottom_to_top or right_to_left) with either `readout_s` (> 0) and `shutter_s`
    (>= 0, default 0), exposure centred on the frame time, or WOD's own times `pose_timestamp`,
    `shutter`, `camera_trigger_time` and `camera_readout_done_time` (s, any clock shared by the
    rig's cameras: the frame's time is the first camera's pose_timestamp)).
  `lidars`: {name: lidar} (at least one; all their points are merged in the rig frame):
    `T_lidar_from_rig` 4x4, or WOD's `extrinsic` 4x4 (LiDAR -> rig), used as given;
    the beams: `beam_inclinations_deg` (a list, lowest first, any spacing), or `beams` with
      `inclination_min_deg` and `inclination_max_deg` (evenly spaced as WOD computes them:
      row k at min + (k + 0.5) / beams x (max - min));
    `azimuth_steps` (columns a revolution), `max_range_m`;
    optional: `azimuth_fov_deg` (default 360, centred on the LiDAR's x axis), `range_noise_m`
    (default 0.02), `dropout` (the share of returns lost, default 0.03), `min_range_m`
    (default 0).
    Every angle may be given in radians instead, with `_rad` for `_deg`.
  optional: `reference_lidar` (default the first: the distance of a person and the 3D keypoint
    visibility are taken from it), `ego_keep_out_m` {`x`: [min, max], `y`: [min, max]} (no
    person stands in this footprint of the ego vehicle; default none) and `ego_discs_m`
    [[x, y, radius], ...] (no background object is placed in them; default: the disc around the
    keep-out box, or none).

A bad file raises RigFileError, one line naming the file, the field and what was expected.
"""

import dataclasses
import importlib.resources
import json
import os
from typing import Optional

import numpy as np

from hum3dil_tf import geometry_np
from hum3dil_tf.frames import FrameInputError, _load_json, calibration as calibration_lib
from hum3dil_tf.rig import CAMERA_IDS

SHIPPED_RIGS = ("waymo", "kitti", "nuscenes")
DIRECTIONS = {"top_to_bottom": 1, "left_to_right": 2, "bottom_to_top": 3, "right_to_left": 4}
GLOBAL_SHUTTER = calibration_lib.GLOBAL_SHUTTER
TIMING_KEYS = ("pose_timestamp", "shutter", "camera_trigger_time", "camera_readout_done_time")
TOP_KEYS = ("cameras", "lidars", "reference_lidar", "ego_keep_out_m", "ego_discs_m", "source")
CAMERA_KEYS = ("camera_matrix", "dist_coeffs", "image_size", "T_camera_from_rig", "intrinsic",
               "extrinsic", "width", "height", "weight", "rolling_shutter")
SHUTTER_KEYS = ("direction", "readout_s", "shutter_s", *TIMING_KEYS)
LIDAR_KEYS = ("T_lidar_from_rig", "extrinsic", "beam_inclinations_deg", "beam_inclinations_rad",
              "beams", "inclination_min_deg", "inclination_min_rad", "inclination_max_deg",
              "inclination_max_rad", "azimuth_steps", "max_range_m", "azimuth_fov_deg",
              "azimuth_fov_rad", "range_noise_m", "dropout", "min_range_m")


class RigFileError(ValueError):
    """A bad rig file: the message is one line naming the file, the field and what was
    expected."""


@dataclasses.dataclass(frozen=True, eq=False)
class RigCamera:
    """One camera in WOD's terms (hum3dil_tf.camera's calibration dict).

    intrinsic [9] (f_u, f_v, c_u, c_v in WOD's pixels, k1, k2, p1, p2, k3); extrinsic [4, 4]
    (WOD camera frame -> rig frame); width, height (px); rolling_shutter_direction (1..5);
    timing: pose_timestamp, shutter, camera_trigger_time, camera_readout_done_time (s, from the
    frame time); weight (> 0); camera_id: the schema's camera/name (WOD's for a WOD camera,
    else its 1-based place in the file).
    """

    name: str
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    width: int
    height: int
    rolling_shutter_direction: int
    timing: dict
    weight: float
    camera_id: int

    def calibration(self):
        """hum3dil_tf.camera's calibration dict of this camera (NumPy, rig frame)."""
        return {"intrinsic": self.intrinsic, "extrinsic": self.extrinsic,
                "width": float(self.width), "height": float(self.height),
                "rolling_shutter_direction": self.rolling_shutter_direction}


@dataclasses.dataclass(frozen=True, eq=False)
class RigLidar:
    """One LiDAR. extrinsic [4, 4] (LiDAR frame -> rig frame); beam_inclinations_rad [b]
    (lowest first); azimuth_steps (columns a revolution); max_range_m, min_range_m;
    azimuth_half_window_rad (the columns seen: |azimuth| <= it, LiDAR frame); range_noise_m
    (Gaussian sd); dropout (share of returns lost before the grazing and dark-surface losses)."""

    name: str
    extrinsic: np.ndarray
    beam_inclinations_rad: np.ndarray
    azimuth_steps: int
    max_range_m: float
    min_range_m: float
    azimuth_half_window_rad: float
    range_noise_m: float
    dropout: float


@dataclasses.dataclass(frozen=True, eq=False)
class Rig:
    """cameras and lidars: {name: RigCamera / RigLidar} in the file's order; reference_lidar: a
    key of lidars; ego_keep_out_m: (x_min, x_max, y_min, y_max) or None; ego_discs_m: ((x, y,
    radius), ...); source: the file or shipped name, for messages; values: the file's JSON
    value (what a dataset records of its rig)."""

    cameras: dict
    lidars: dict
    reference_lidar: str
    ego_keep_out_m: Optional[tuple]
    ego_discs_m: tuple
    source: str
    values: dict

    @property
    def reference(self):
        """The reference RigLidar."""
        return self.lidars[self.reference_lidar]

    def camera(self, name):
        """The RigCamera called name; RigFileError naming the cameras there are."""
        if name not in self.cameras:
            raise RigFileError(f"{self.source}: cameras: expected a camera called {name!r}, got "
                               f"only {', '.join(self.cameras)}")
        return self.cameras[name]


def _error(where, expected, got):
    return RigFileError(f"{where}: expected {expected}, got {got}")


def _shown(value):
    text = json.dumps(value) if not isinstance(value, np.ndarray) else str(value.tolist())
    return text if len(text) <= 60 else text[:57] + "..."


def _check_keys(values, known, where):
    if not isinstance(values, dict):
        raise _error(where, "a JSON object", type(values).__name__)
    unknown = [key for key in values if key not in known]
    if unknown:
        raise _error(where, f"only the keys {', '.join(known)}", f"unknown key {unknown[0]!r}")


def _number(values, key, where, low=None, low_open=False, default=None, integer=False):
    """values[key] as a finite float (or int), checked against low; default when absent."""
    if key not in values:
        if default is None:
            raise _error(f"{where}: {key}", "a value", "no such key")
        return default
    value = values[key]
    kind = "an integer" if integer else "a finite number"
    bound = "" if low is None else f" {'>' if low_open else '>='} {low:g}"
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not np.isfinite(value) or (integer and value != int(value))
            or (low is not None and (value <= low if low_open else value < low))):
        raise _error(f"{where}: {key}", kind + bound, _shown(value))
    return int(value) if integer else float(value)


def _angle_rad(values, stem, where, default=None):
    """values[stem_deg] or values[stem_rad] in radians (one of them), or default."""
    keys = [key for key in (f"{stem}_deg", f"{stem}_rad") if key in values]
    if len(keys) == 2:
        raise _error(f"{where}: {stem}_deg", f"one of {stem}_deg and {stem}_rad", "both")
    if not keys:
        if default is None:
            raise _error(f"{where}: {stem}_deg", "a value", "no such key")
        return default
    value = values[keys[0]]
    expected = "a finite number" if not stem.endswith("inclinations") else \
        "a list of finite numbers, lowest first"
    try:
        array = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise _error(f"{where}: {keys[0]}", expected, _shown(value)) from None
    if (array.dtype != np.float64 or not np.all(np.isfinite(array))
            or any(isinstance(v, bool) for v in np.ravel(np.asarray(value, object)))):
        raise _error(f"{where}: {keys[0]}", expected, _shown(value))
    return array if keys[0].endswith("_rad") else np.deg2rad(array)


def _rigid(value, where):
    """A rigid 4x4 transform (float64, its rotation made exactly orthonormal), checked as
    calibration.json's are."""
    try:
        return calibration_lib.rigid_transform(value, where)
    except FrameInputError as error:
        raise RigFileError(str(error)) from None


def _timing(values, where):
    """(rolling_shutter_direction, timing dict) of a camera's `rolling_shutter` value."""
    if values is None:
        return GLOBAL_SHUTTER, {key: 0.0 for key in TIMING_KEYS}
    _check_keys(values, SHUTTER_KEYS, where)
    direction = values.get("direction")
    if direction not in DIRECTIONS:
        raise _error(f"{where}: direction", f"one of {', '.join(DIRECTIONS)}", _shown(direction))
    if any(key in values for key in TIMING_KEYS):
        timing = {key: _number(values, key, where) for key in TIMING_KEYS}
        if not (timing["camera_trigger_time"] + timing["shutter"]
                < timing["camera_readout_done_time"]):
            raise _error(f"{where}: camera_readout_done_time",
                         "a time after camera_trigger_time + shutter", _shown(
                             timing["camera_readout_done_time"]))
        return DIRECTIONS[direction], timing
    readout_s = _number(values, "readout_s", where, low=0.0, low_open=True)
    shutter_s = _number(values, "shutter_s", where, low=0.0, default=0.0)
    trigger = -(shutter_s + readout_s) / 2
    return DIRECTIONS[direction], {"pose_timestamp": 0.0, "shutter": shutter_s,
                                   "camera_trigger_time": trigger,
                                   "camera_readout_done_time": trigger + shutter_s + readout_s}


def _camera(name, values, index, where):
    """(RigCamera with its timing on the file's clock) of one `cameras` entry."""
    _check_keys(values, CAMERA_KEYS, where)
    is_wod = "intrinsic" in values
    form = dict(values)
    for key in ("weight", "rolling_shutter"):
        form.pop(key, None)
    if not is_wod:
        if "T_camera_from_rig" in form:
            form["T_camera_from_points"] = form.pop("T_camera_from_rig")
        elif "camera_matrix" in form:
            raise _error(f"{where}: T_camera_from_rig", "a value", "no such key")
    try:
        cal = calibration_lib.calibration_from_dict(form, source=where)
    except FrameInputError as error:
        # calibration.json's checks and messages, in the rig file's names.
        raise RigFileError(str(error).replace("T_camera_from_points", "T_camera_from_rig")) \
            from None
    if is_wod:
        intrinsic = np.array(values["intrinsic"], np.float64)
        extrinsic = np.array(values["extrinsic"], np.float64).reshape(4, 4)
    else:
        wod = calibration_lib.wod_calibration(cal)
        intrinsic, extrinsic = wod["intrinsic"], wod["extrinsic"]
    direction, timing = _timing(values.get("rolling_shutter"), f"{where}: rolling_shutter")
    return RigCamera(name, intrinsic, extrinsic, *cal.image_size, direction, timing,
                     _number(values, "weight", where, low=0.0, low_open=True, default=1.0),
                     CAMERA_IDS.get(name, index + 1) if is_wod else index + 1)


def _lidar(name, values, where):
    _check_keys(values, LIDAR_KEYS, where)
    if ("T_lidar_from_rig" in values) == ("extrinsic" in values):
        raise _error(f"{where}: T_lidar_from_rig", "one of T_lidar_from_rig and extrinsic",
                     "both" if "extrinsic" in values else "no such key")
    if "extrinsic" in values:
        _rigid(values["extrinsic"], f"{where}: extrinsic")
        extrinsic = np.array(values["extrinsic"], np.float64)  # WOD's, as given
    else:
        inverse = _rigid(values["T_lidar_from_rig"], f"{where}: T_lidar_from_rig")
        extrinsic = geometry_np.rigid_inverse(inverse)
    if any(key.startswith("beam_inclinations") for key in values):
        inclinations = _angle_rad(values, "beam_inclinations", where)
        field = "beam_inclinations_deg"
        if inclinations.ndim != 1 or not len(inclinations):
            raise _error(f"{where}: {field}", "a non-empty list of numbers", "no beams")
    else:
        beams = _number(values, "beams", where, low=1, integer=True)
        low = float(_angle_rad(values, "inclination_min", where))
        high = float(_angle_rad(values, "inclination_max", where))
        if not low < high:
            raise _error(f"{where}: inclination_max_deg", "more than inclination_min_deg",
                         f"{np.rad2deg(high):g} <= {np.rad2deg(low):g}")
        inclinations = low + (np.arange(beams) + 0.5) / beams * (high - low)
        field = "inclination_min_deg"
    if np.any(np.diff(inclinations) < 0):
        raise _error(f"{where}: {field}", "inclinations sorted lowest first", "unsorted values")
    if np.any(np.abs(inclinations) > np.pi / 2):
        raise _error(f"{where}: {field}", "inclinations within -90..90 deg",
                     f"{np.rad2deg(np.max(np.abs(inclinations))):g} deg")
    fov = float(_angle_rad(values, "azimuth_fov", where, default=2 * np.pi))
    if not 0 < fov <= 2 * np.pi + 1e-9:
        raise _error(f"{where}: azimuth_fov_deg", "in (0, 360]", f"{np.rad2deg(fov):g}")
    max_range_m = _number(values, "max_range_m", where, low=0.0, low_open=True)
    min_range_m = _number(values, "min_range_m", where, low=0.0, default=0.0)
    if not min_range_m < max_range_m:
        raise _error(f"{where}: min_range_m", f"less than max_range_m ({max_range_m:g})",
                     _shown(min_range_m))
    dropout = _number(values, "dropout", where, low=0.0, default=0.03)
    if dropout >= 1:
        raise _error(f"{where}: dropout", "a share in [0, 1)", _shown(dropout))
    return RigLidar(name, extrinsic, inclinations,
                    _number(values, "azimuth_steps", where, low=1, integer=True), max_range_m,
                    min_range_m, fov / 2,
                    _number(values, "range_noise_m", where, low=0.0, default=0.02), dropout)


def _sensors(values, key, where):
    group = values.get(key)
    if not isinstance(group, dict) or not group:
        raise _error(f"{where}: {key}", "an object of at least one sensor by name",
                     "no such key" if group is None else _shown(group))
    return group


def _keep_out(values, where):
    if "ego_keep_out_m" not in values:
        return None
    box = values["ego_keep_out_m"]
    _check_keys(box, ("x", "y"), f"{where}: ego_keep_out_m")
    limits = []
    for axis in ("x", "y"):
        pair = box.get(axis)
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           and np.isfinite(v) for v in pair) or not pair[0] < pair[1]):
            raise _error(f"{where}: ego_keep_out_m.{axis}", "[min, max] (m), min < max",
                         _shown(pair))
        limits += [float(v) for v in pair]
    return tuple(limits)


def _discs(values, keep_out, where):
    if "ego_discs_m" not in values:
        if keep_out is None:
            return ()
        x0, x1, y0, y1 = keep_out
        return (((x0 + x1) / 2, (y0 + y1) / 2, float(np.hypot(x1 - x0, y1 - y0) / 2)),)
    discs = values["ego_discs_m"]
    if not isinstance(discs, list) or not all(
            isinstance(d, list) and len(d) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
                for v in d) and d[2] > 0 for d in discs):
        raise _error(f"{where}: ego_discs_m", "a list of [x, y, radius] (m, radius > 0)",
                     _shown(discs))
    return tuple(tuple(float(v) for v in d) for d in discs)


def rig_from_dict(values, source="rig"):
    """The Rig of a rig file's JSON value (module docstring); RigFileError naming source and
    the field."""
    _check_keys(values, TOP_KEYS, source)
    cameras = {}
    for index, (name, camera) in enumerate(_sensors(values, "cameras", source).items()):
        cameras[name] = _camera(name, camera, index, f"{source}: cameras.{name}")
    # Times from the frame time: the first camera's pose_timestamp.
    frame_time = next(iter(cameras.values())).timing["pose_timestamp"]
    cameras = {name: dataclasses.replace(camera, timing={
        key: value if key == "shutter" else value - frame_time
        for key, value in camera.timing.items()}) for name, camera in cameras.items()}
    lidars = {name: _lidar(name, lidar, f"{source}: lidars.{name}")
              for name, lidar in _sensors(values, "lidars", source).items()}
    reference = values.get("reference_lidar", next(iter(lidars)))
    if reference not in lidars:
        raise _error(f"{source}: reference_lidar", f"one of {', '.join(lidars)}",
                     _shown(reference))
    keep_out = _keep_out(values, source)
    return Rig(cameras, lidars, reference, keep_out, _discs(values, keep_out, source), source,
               values)


def read_rig(name_or_path):
    """The Rig of a shipped rig (a name of SHIPPED_RIGS) or of the rig file at a path."""
    if name_or_path in SHIPPED_RIGS:
        text = importlib.resources.files("hum3dil_tf.rigs").joinpath(
            f"{name_or_path}.json").read_text()
        return rig_from_dict(json.loads(text), source=f"rig {name_or_path}")
    path = str(name_or_path)
    if not os.path.isfile(path):
        raise RigFileError(f"{path}: expected a rig file or a shipped rig "
                           f"({', '.join(SHIPPED_RIGS)}), got no such file")
    try:
        values = _load_json(path, "a rig file")
    except FrameInputError as error:
        raise RigFileError(str(error)) from None
    return rig_from_dict(values, source=path)
