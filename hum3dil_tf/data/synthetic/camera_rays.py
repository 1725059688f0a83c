"""Rays through image pixels of a Waymo camera: the inverse of `hum3dil_tf.camera.project_points`.

Waymo's model (docs/conventions.md; Waymo's camera_model.cc): a pixel is undistorted
iteratively to a normalized direction (u_n, v_n); the camera frame direction is
(1, -u_n, -v_n). With a rolling shutter the pixel is exposed at a time t_h after
pose_timestamp set by its undistorted coordinate along the readout (`exposure_offset_s`), and
the camera pose at t_h is extrapolated to first order from `pose` and `velocity`: rotation
global -> camera (I - t_h [w_cam]x) R_cam0, position c0 + t_h v_cam, with w_cam the angular
velocity (vehicle frame, as Waymo) turned into the camera frame and v_cam the vehicle velocity
plus the lever arm w x (camera - vehicle origin).
Projecting a point solves for the t_h at which it lands on the line exposed at t_h; casting a
ray from a pixel needs no solve, because the pixel fixes t_h.
"""

import numpy as np

from hum3dil_tf.camera import (BOTTOM_TO_TOP, GLOBAL_SHUTTER, LEFT_TO_RIGHT, RIGHT_TO_LEFT,
                               TOP_TO_BOTTOM)

_MAX_UNDISTORT_ITERATIONS = 20
_UNDISTORT_TOLERANCE = 1e-10


def undistort(u_px, v_px, intrinsic):
    """Normalized undistorted coordinates (u_n, v_n) of pixels [...] (fixed-point iteration)."""
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = intrinsic
    u_d = (u_px - c_u) / f_u
    v_d = (v_px - c_v) / f_v
    u, v = u_d, v_d
    for _ in range(_MAX_UNDISTORT_ITERATIONS):
        r2 = u * u + v * v
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        u_next = (u_d - (2 * p1 * u * v + p2 * (r2 + 2 * u * u))) / radial
        v_next = (v_d - (p1 * (r2 + 2 * v * v) + 2 * p2 * u * v)) / radial
        change = max(np.max(np.abs(u_next - u), initial=0), np.max(np.abs(v_next - v), initial=0))
        u, v = u_next, v_next
        if change < _UNDISTORT_TOLERANCE:
            break
    return u, v


def exposure_offset_s(u_n, v_n, calibration, image_metadata):
    """t_h [...]: exposure time minus pose_timestamp (s) of pixels with undistorted normalized
    coordinates (u_n, v_n) [...]; 0 for a global shutter.

    As Waymo's (and `hum3dil_tf.camera`'s) forward model: the line time is linear in the
    undistorted coordinate along the readout, the readout spanning the undistorted coordinates
    of the two image edges, and the principal point's line exposed at trigger + shutter / 2 +
    readout * (its line / extent).
    """
    direction = int(calibration["rolling_shutter_direction"])
    if direction not in (TOP_TO_BOTTOM, LEFT_TO_RIGHT, BOTTOM_TO_TOP, RIGHT_TO_LEFT,
                         GLOBAL_SHUTTER):
        raise ValueError(f"rolling_shutter_direction: expected 1..5, got {direction}")
    if direction == GLOBAL_SHUTTER:
        return np.zeros(np.shape(u_n))
    horizontal = direction in (LEFT_TO_RIGHT, RIGHT_TO_LEFT)
    reverse = direction in (BOTTOM_TO_TOP, RIGHT_TO_LEFT)
    intrinsic = np.asarray(calibration["intrinsic"], np.float64)
    width, height = float(calibration["width"]), float(calibration["height"])
    shutter = image_metadata["shutter"]
    trigger = image_metadata["camera_trigger_time"]
    readout = image_metadata["camera_readout_done_time"] - trigger - shutter
    extent, principal = (width, intrinsic[2]) if horizontal else (height, intrinsic[3])
    principal_line = (extent - principal if reverse else principal) / extent
    pose_offset = image_metadata["pose_timestamp"] - trigger - (0.5 * shutter
                                                                 + readout * principal_line)
    if horizontal:
        first, end = undistort(np.array([0.0, width]), np.full(2, height / 2), intrinsic)[0]
    else:
        first, end = undistort(np.full(2, width / 2), np.array([0.0, height]), intrinsic)[1]
    per_unit = (-readout if reverse else readout) / (end - first)
    return per_unit * (u_n if horizontal else v_n) - pose_offset


def pixel_rays(u_px, v_px, calibration, image_metadata):
    """Rays through pixels, in the vehicle frame of image_metadata["frame_pose"].

    u_px, v_px: [...] full-image pixel coordinates. calibration, image_metadata: the dicts of
    `hum3dil_tf.camera.project_points` as float64 NumPy values.
    Returns origins [..., 3] (the camera centre when the pixel is exposed, m) and directions
    [..., 3] scaled so that camera depth grows by 1 m per unit: the point of the ray at depth
    d_m is origins + d_m * directions.
    """
    u_px, v_px = np.broadcast_arrays(np.asarray(u_px, np.float64), np.asarray(v_px, np.float64))
    u_n, v_n = undistort(u_px, v_px, np.asarray(calibration["intrinsic"], np.float64))
    direction_cam = np.stack([np.ones_like(u_n), -u_n, -v_n], axis=-1)

    extrinsic = np.asarray(calibration["extrinsic"], np.float64).reshape(4, 4)
    pose = np.asarray(image_metadata["pose"], np.float64).reshape(4, 4)
    frame_pose = np.asarray(image_metadata["frame_pose"], np.float64).reshape(4, 4)
    velocity = np.asarray(image_metadata["velocity"], np.float64)
    rotation_global_cam0 = pose[:3, :3] @ extrinsic[:3, :3]
    lever_arm = pose[:3, :3] @ extrinsic[:3, 3]
    centre0 = lever_arm + pose[:3, 3]
    omega_vehicle = velocity[3:]
    omega_cam = extrinsic[:3, :3].T @ omega_vehicle
    velocity_cam = velocity[:3] + np.cross(pose[:3, :3] @ omega_vehicle, lever_arm)

    t_h = exposure_offset_s(u_n, v_n, calibration, image_metadata)[..., None]
    # Camera -> global rotation at t_h: the exact inverse of (I - t_h W) R_cam0, using
    # (I - A)^-1 = I + (A + A^2) / (1 + |a|^2) for A = t_h W skew-symmetric.
    w_x_d = np.cross(omega_cam, direction_cam)
    w_w_d = np.cross(omega_cam, w_x_d)
    corrected = direction_cam + (t_h * w_x_d + t_h**2 * w_w_d) / (
        1 + t_h**2 * (omega_cam @ omega_cam))
    direction_global = corrected @ rotation_global_cam0.T
    origin_global = centre0 + t_h * velocity_cam

    rotation_frame = frame_pose[:3, :3]
    origins = (origin_global - frame_pose[:3, 3]) @ rotation_frame
    directions = direction_global @ rotation_frame
    return origins, directions
