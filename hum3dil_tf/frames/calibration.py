"""One camera of any rig: OpenCV's pinhole + Brown-Conrady model and its place on the rig.

Frames: the points' frame is whatever frame the point cloud and the 3D boxes are in (m; a
driving rig's LiDAR frame has z up). OpenCV's camera frame: x right, y down, z forward (m).
WOD's camera frame: x forward, y left, z up, so p_opencv = [-y, -z, x] of p_wod. Image: u
right, v down, full-image pixels from the top-left corner.

A calibration file is JSON in one of two forms:

1. OpenCV: `camera_matrix` [3, 3] (fx, 0, cx; 0, fy, cy; 0, 0, 1; px), `dist_coeffs`
   [4 or 5] (k1, k2, p1, p2[, k3]; absent: no distortion; OpenCV's 8, 12 and 14 coefficient
   models are not supported), `image_size` [width, height] (px) and `T_camera_from_points`
   [4, 4] (points' frame -> OpenCV camera frame).
2. WOD: one camera of a WOD rig (e.g. `cameras.FRONT` of hum3dil_tf/wod_rig.json):
   `intrinsic` [9] (f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3), `extrinsic` [4, 4] or [16]
   (row-major; WOD camera frame -> vehicle frame), `width`, `height` (px) and an optional
   `rolling_shutter_direction`. The points' frame is then WOD's vehicle frame. A rolling
   shutter is not modelled: every frame is taken as a global-shutter image.

Pixel coordinates: OpenCV puts the centre of the top-left pixel at (0, 0); WOD and this
project (hum3dil_tf.camera, the crops, the renderer) put the image's top-left corner there,
so that pixel i spans [i, i + 1). The same camera therefore has c_u = cx + 0.5 and
c_v = cy + 0.5 (WOD_FROM_OPENCV_PX); both forms are converted so, and project_opencv gives
OpenCV's coordinates.

Other keys are ignored. Every error is a one-line FrameInputError `SOURCE: FIELD: expected
..., got ...`.
"""

import dataclasses

import numpy as np

from hum3dil_tf import geometry_np
from hum3dil_tf.frames import FrameInputError, _load_json, _numbers, _shown
from hum3dil_tf.json_file import write_json

WOD_FROM_OPENCV_PX = 0.5  # WOD's pixel coordinates minus OpenCV's (module docstring)
ORTHONORMAL_TOLERANCE = 1e-3  # max |R^T R - I| accepted for the rotation part of a transform
GLOBAL_SHUTTER = 5  # WOD's rolling_shutter_direction of a global shutter
ROLLING_SHUTTER_DIRECTIONS = (1, 2, 3, 4, 5)
# p_opencv = R_OPENCV_FROM_WODCAMERA @ p_wod = [-y, -z, x].
R_OPENCV_FROM_WODCAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_OPENCV_FROM_WODCAMERA = np.eye(4)
T_OPENCV_FROM_WODCAMERA[:3, :3] = R_OPENCV_FROM_WODCAMERA
OPENCV_KEYS = ("camera_matrix", "dist_coeffs", "image_size", "T_camera_from_points")
WOD_KEYS = ("intrinsic", "extrinsic", "width", "height")


def _error(where, expected, got):
    return FrameInputError(f"{where}: expected {expected}, got {got}")


def _shaped(value, where, shapes, expected):
    """value as finite float64 numbers of one of shapes (tuples), else FrameInputError."""
    array = _numbers(value, where, expected)
    if array.shape not in shapes:
        raise _error(where, expected, _shown(value))
    return array


def _camera_matrix(value, where):
    expected = "a 3x3 matrix of finite numbers [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"
    matrix = _numbers(value, where, expected)
    if matrix.ndim != 2 or matrix.shape[1:] != (3,) or len(matrix) != 3:
        got = (f"{len(matrix)} rows" if matrix.ndim == 2 and matrix.shape[1:] == (3,)
               else f"shape {list(matrix.shape)}")
        raise _error(where, expected, got)
    if matrix[0, 1] != 0 or matrix[1, 0] != 0 or not np.array_equal(matrix[2], [0, 0, 1]):
        raise _error(where, expected, _shown(matrix))
    if matrix[0, 0] <= 0 or matrix[1, 1] <= 0:
        raise _error(where, "fx, fy > 0", f"fx = {matrix[0, 0]:g}, fy = {matrix[1, 1]:g}")
    return matrix


def _dist_coeffs(value, where):
    expected = "4 or 5 finite numbers (k1, k2, p1, p2[, k3])"
    coeffs = _numbers(value, where, expected)
    if coeffs.ndim != 1 or len(coeffs) not in (4, 5):
        got = _shown(value)
        if coeffs.ndim == 1 and len(coeffs) in (8, 12, 14):
            got += f" (OpenCV's {len(coeffs)}-coefficient model is not supported)"
        raise _error(where, expected, got)
    return np.concatenate([coeffs, np.zeros(5 - len(coeffs))])


def _size_px(value, where):
    expected = "a positive integer (px)"
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or not np.isfinite(value) or value <= 0 or value != int(value)):
        raise _error(where, expected, _shown(value))
    return int(value)


def _image_size(value, where):
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise _error(where, "[width, height], positive integers (px)", _shown(value))
    return (_size_px(value[0], f"{where}[0] (width)"), _size_px(value[1], f"{where}[1] (height)"))


def rigid_transform(value, where, allow_flat=False):
    """A proper rigid transform [4, 4] (float64), else FrameInputError.

    Its rotation part is replaced by the nearest rotation (SVD; OpenCV's Rodrigues does the
    same), a change within ORTHONORMAL_TOLERANCE, so that inverting it by transposition (as
    hum3dil_tf.camera does) is exact.
    """
    expected = ("a 4x4 rigid transform (last row [0, 0, 0, 1], rotation R with R^T R = I "
                f"within {ORTHONORMAL_TOLERANCE:g} and det(R) = +1)")
    shapes = ((4, 4), (16,)) if allow_flat else ((4, 4),)
    matrix = _shaped(value, where, shapes, expected + (", [4, 4] or [16] row-major"
                                                        if allow_flat else "")).reshape(4, 4)
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        raise _error(where, expected, f"last row {_shown(matrix[3])}")
    rotation = matrix[:3, :3]
    orthonormal_error = np.max(np.abs(rotation.T @ rotation - np.eye(3)))
    determinant = np.linalg.det(rotation)
    if determinant <= 0:
        what = "a mirror" if determinant < 0 else "not invertible"
        raise _error(where, expected, f"det(R) = {determinant:.4g} ({what})")
    if orthonormal_error > ORTHONORMAL_TOLERANCE:
        raise _error(where, expected, f"max |R^T R - I| = {orthonormal_error:.3g}")
    u, _, vt = np.linalg.svd(rotation)
    matrix[:3, :3] = u @ vt
    return matrix


def _read_only(array):
    array.flags.writeable = False
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class Calibration:
    """One global-shutter camera, OpenCV's model (module docstring).

    camera_matrix: float64 [3, 3] K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (px).
    dist_coeffs: float64 [5] (k1, k2, p1, p2, k3), OpenCV's order; 4 given: k3 = 0.
    image_size: (width, height) ints (px).
    T_camera_from_points: float64 [4, 4], points' frame -> OpenCV camera frame (x right, y
      down, z forward; m); its rotation is made exactly orthonormal (within 1e-3 of it given).
    source: only names the input in error messages (a file, or "Calibration").
    Validated on construction: FrameInputError naming source and the field. Arrays are
    read-only.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple
    T_camera_from_points: np.ndarray
    source: dataclasses.InitVar[str] = "Calibration"

    def __post_init__(self, source):
        values = {
            "camera_matrix": _camera_matrix(self.camera_matrix, f"{source}: camera_matrix"),
            "dist_coeffs": _dist_coeffs(self.dist_coeffs, f"{source}: dist_coeffs"),
            "T_camera_from_points": rigid_transform(self.T_camera_from_points,
                                           f"{source}: T_camera_from_points"),
        }
        for name, value in values.items():
            object.__setattr__(self, name, _read_only(value))
        object.__setattr__(self, "image_size",
                           _image_size(self.image_size, f"{source}: image_size"))


def _from_opencv(values, source):
    missing = [key for key in ("camera_matrix", "image_size", "T_camera_from_points")
               if key not in values]
    if missing:
        raise _error(f"{source}: {missing[0]}", "a value (the OpenCV form needs "
                     "camera_matrix, image_size and T_camera_from_points)", "no such key")
    return Calibration(values["camera_matrix"], values.get("dist_coeffs", [0.0] * 5),
                       values["image_size"], values["T_camera_from_points"], source=source)


def _from_wod(values, source):
    missing = [key for key in WOD_KEYS if key not in values]
    if missing:
        raise _error(f"{source}: {missing[0]}", "a value (the WOD form needs intrinsic, "
                     "extrinsic, width and height)", "no such key")
    intrinsic = _shaped(values["intrinsic"], f"{source}: intrinsic", ((9,),),
                        "9 finite numbers (f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3)")
    if intrinsic[0] <= 0 or intrinsic[1] <= 0:
        raise _error(f"{source}: intrinsic", "f_u, f_v > 0",
                     f"f_u = {intrinsic[0]:g}, f_v = {intrinsic[1]:g}")
    extrinsic = rigid_transform(values["extrinsic"], f"{source}: extrinsic", allow_flat=True)
    width = _size_px(values["width"], f"{source}: width")
    height = _size_px(values["height"], f"{source}: height")
    direction = values.get("rolling_shutter_direction", GLOBAL_SHUTTER)
    if isinstance(direction, bool) or direction not in ROLLING_SHUTTER_DIRECTIONS:
        raise _error(f"{source}: rolling_shutter_direction", "1, 2, 3, 4 or 5",
                     _shown(direction))
    f_u, f_v, c_u, c_v = intrinsic[:4]
    cx, cy = c_u - WOD_FROM_OPENCV_PX, c_v - WOD_FROM_OPENCV_PX
    camera_matrix = np.array([[f_u, 0.0, cx], [0.0, f_v, cy], [0.0, 0.0, 1.0]])
    # extrinsic: WOD camera -> vehicle (= the points' frame); its rigid inverse, then the axes.
    return Calibration(camera_matrix, intrinsic[4:], (width, height),
                       T_OPENCV_FROM_WODCAMERA @ geometry_np.rigid_inverse(extrinsic),
                       source=source)


def calibration_from_dict(values, source="calibration"):
    """A Calibration from a dict in the OpenCV or the WOD form (module docstring).

    source names the input in error messages (the file). Raises FrameInputError for a missing
    or malformed key, or a dict in neither form or in both.
    """
    if not isinstance(values, dict):
        raise _error(source, "a JSON object (one camera's calibration)", type(values).__name__)
    is_opencv, is_wod = "camera_matrix" in values, "intrinsic" in values
    if is_opencv and is_wod:
        raise _error(source, "one form, OpenCV (camera_matrix, ...) or WOD (intrinsic, ...)",
                     "both camera_matrix and intrinsic")
    if is_opencv:
        return _from_opencv(values, source)
    if is_wod:
        return _from_wod(values, source)
    if isinstance(values.get("cameras"), dict):
        raise _error(source, "one camera's calibration",
                     f"a rig of cameras {list(values['cameras'])} (pass one of them)")
    raise _error(source, f"the OpenCV form ({', '.join(OPENCV_KEYS)}) or the WOD form "
                 f"({', '.join(WOD_KEYS)})", f"keys {list(values)}")


def read_calibration(path):
    """The Calibration in the JSON file at path (either form); FrameInputError when the file is
    missing, not JSON (with line and column) or not a valid calibration."""
    values = _load_json(path, "one camera's calibration")
    return calibration_from_dict(values, source=str(path))


def calibration_to_dict(cal):
    """cal in the OpenCV form, as JSON-compatible lists (calibration_from_dict's inverse)."""
    return {"camera_matrix": cal.camera_matrix.tolist(), "dist_coeffs": cal.dist_coeffs.tolist(),
            "image_size": list(cal.image_size),
            "T_camera_from_points": cal.T_camera_from_points.tolist()}


def write_calibration(path, cal):
    """Writes cal to path as JSON in the OpenCV form."""
    write_json(path, calibration_to_dict(cal))


def wod_calibration(cal):
    """cal in the names of hum3dil_tf.camera's calibration dict (docs/conventions.md).

    Returns `intrinsic` float64 [9] (f_u = fx, f_v = fy, c_u = cx + 0.5, c_v = cy + 0.5 in
    WOD's pixel coordinates (module docstring), k1, k2, p1, p2, k3), `extrinsic` float64
    [4, 4] (WOD camera frame -> points' frame, which then stands for the vehicle frame),
    `width`, `height` (float, px) and `rolling_shutter_direction` 5 (global shutter).
    """
    k = cal.camera_matrix
    points_from_opencv = geometry_np.rigid_inverse(cal.T_camera_from_points)
    return {
        "intrinsic": np.concatenate([[k[0, 0], k[1, 1], k[0, 2] + WOD_FROM_OPENCV_PX,
                                      k[1, 2] + WOD_FROM_OPENCV_PX], cal.dist_coeffs]),
        "extrinsic": points_from_opencv @ T_OPENCV_FROM_WODCAMERA,
        "width": float(cal.image_size[0]),
        "height": float(cal.image_size[1]),
        "rolling_shutter_direction": GLOBAL_SHUTTER,
    }


def _lens(points, cal):
    """OpenCV's normalized x', y' [N], the depth Z_c [N] (m), r² [N] and the radial factor
    1 + k1 r² + k2 r⁴ + k3 r⁶ [N] of points [N, >= 3] (points' frame) through cal."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points: expected shape [N, >= 3], got {list(points.shape)}")
    camera = geometry_np.transformed(points[:, :3], cal.T_camera_from_points)
    depth_m = camera[:, 2]
    inverse_depth = np.divide(1.0, depth_m, out=np.ones_like(depth_m), where=depth_m != 0)
    x, y = camera[:, 0] * inverse_depth, camera[:, 1] * inverse_depth
    k1, k2, _, _, k3 = cal.dist_coeffs
    r2 = x * x + y * y
    return x, y, depth_m, r2, 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))


def radial_factor(points, cal):
    """The lens' radial factor 1 + k1 r² + k2 r⁴ + k3 r⁶ [N] at points [N, >= 3] (points'
    frame): where it leaves Waymo's bounds (hum3dil_tf.camera) the polynomial no longer
    describes the lens."""
    return _lens(points, cal)[4]


def project_opencv(points, cal):
    """Pixels and depths of points [N, >= 3] (x, y, z first; m, points' frame) through cal.

    Exactly cv2.projectPoints with dist_coeffs (k1, k2, p1, p2, k3), OpenCV docs, calib3d,
    "Camera Calibration and 3D Reconstruction"
    (https://docs.opencv.org/4.x/d9/d0c/group__calib3d.html): X_c = R X + t; x' = X_c/Z_c,
    y' = Y_c/Z_c whatever the sign of Z_c (no clamping; Z_c = 0 divides by 1, as cv2 does);
    r² = x'² + y'²; x'' = x'(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x'y' + p2 (r² + 2x'²),
    y'' = y'(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y'²) + 2 p2 x'y'; u = fx x'' + cx,
    v = fy y'' + cy. Written here in NumPy: OpenCV is a 60 MB dependency for one formula.

    Returns uv_px float64 [N, 2] (full-image px) and depth_m float64 [N] (Z_c, OpenCV camera
    frame; <= 0 behind the camera, where uv_px is cv2's value but meaningless).
    """
    x, y, depth_m, r2, radial = _lens(points, cal)
    _, _, p1, p2, _ = cal.dist_coeffs
    x_distorted = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    y_distorted = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    k = cal.camera_matrix
    uv_px = np.stack([k[0, 0] * x_distorted + k[0, 2], k[1, 1] * y_distorted + k[1, 2]], axis=-1)
    return uv_px, depth_m
