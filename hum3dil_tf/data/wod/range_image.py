"""WOD range images -> LiDAR points in the frame's vehicle frame (NumPy).

Conventions, as in Waymo's range_image_utils and frame_utils:
  * Row 0 is the highest beam. Calibrations list beam inclinations lowest first, so row r takes
    the (H - 1 - r)-th; a laser without a list has H inclinations spread uniformly between
    beam_inclination_min and beam_inclination_max at the centres of H equal steps.
  * Column c looks at azimuth pi * (1 - (2c + 1) / W) in the vehicle frame: column 0 just
    left of straight behind, then the left (W/4), straight ahead (W/2), the right (3W/4). In
    the laser frame that is the same angle minus the laser's yaw
    atan2(extrinsic[1, 0], extrinsic[0, 0]).
  * A pixel of range r at inclination i and laser-frame azimuth a is the point
    r * (cos a cos i, sin a cos i, sin i) in the laser frame; `extrinsic` (laser -> vehicle)
    takes it to the vehicle frame. Pixels with range <= 0 hold no return.
  * The TOP laser also has a per-pixel pose: [H, W, 6] roll, pitch, yaw, x, y, z, vehicle ->
    global at the time the pixel was fired (rotation Rz(yaw) Ry(pitch) Rx(roll)). A point goes
    through it to the global frame and back through the inverse frame pose into the frame's
    vehicle frame, which undoes the vehicle's motion during the sweep.
"""

import zlib

import numpy as np

from hum3dil_tf.data.wod import proto


def decode_matrix(compressed):
    """zlib-compressed serialized MatrixFloat -> float32 array shaped by its dims.

    Raises zlib.error for bytes that are not zlib data and ValueError when the number of values
    does not match the dims."""
    matrix = proto.MatrixFloat.FromString(zlib.decompress(compressed))
    values = np.fromiter(matrix.data, np.float32, len(matrix.data))
    dims = tuple(matrix.shape.dims)
    if values.size != int(np.prod(dims)):
        raise ValueError(f"MatrixFloat: {values.size} values do not fill its shape {dims}")
    return values.reshape(dims)


def row_inclinations(height, values=(), inclination_min=None, inclination_max=None):
    """[height] beam inclination (rad) of each range image row, row 0 the highest.

    values: the calibration's beam inclinations (lowest first) or empty, in which case
    inclination_min and inclination_max give a uniform spread."""
    values = np.asarray(values, np.float64)
    if values.size == 0:
        if inclination_min is None or inclination_max is None:
            raise ValueError("beam inclinations: need the values or both min and max")
        steps = (np.arange(height) + 0.5) / height
        values = inclination_min + steps * (inclination_max - inclination_min)
    elif values.size != height:
        raise ValueError(
            f"beam inclinations: {values.size} values for a range image of {height} rows")
    return values[::-1]


def column_azimuths(width):
    """[width] azimuth (rad) in the vehicle frame of each range image column."""
    return np.pi * (1.0 - (2.0 * np.arange(width) + 1.0) / width)


def pose_matrices(pose_image):
    """[H, W, 6] roll, pitch, yaw, x, y, z -> [H, W, 4, 4] vehicle -> global transforms."""
    pose_image = np.asarray(pose_image, np.float64)
    if pose_image.ndim != 3 or pose_image.shape[-1] != 6:
        raise ValueError(f"range image pose: expected shape [H, W, 6], got {pose_image.shape}")
    roll, pitch, yaw = (pose_image[..., k] for k in range(3))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), \
        np.cos(yaw), np.sin(yaw)
    matrices = np.zeros(pose_image.shape[:2] + (4, 4))
    matrices[..., 0, :3] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    matrices[..., 1, :3] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    matrices[..., 2, :3] = np.stack([-sp, cp * sr, cp * cr], -1)
    matrices[..., :3, 3] = pose_image[..., 3:]
    matrices[..., 3, 3] = 1.0
    return matrices


def range_image_points(range_m, extrinsic, inclinations, pixel_pose=None, frame_pose=None):
    """Points [N, 3] (m, the frame's vehicle frame) of the pixels with a return, row-major.

    range_m: [H, W] ranges (channel 0 of a range image); extrinsic: [4, 4] laser -> vehicle;
    inclinations: [H] row inclinations (`row_inclinations`); pixel_pose: [H, W, 4, 4]
    vehicle -> global per pixel (`pose_matrices`) with frame_pose [4, 4] vehicle -> global at
    the frame time, or both None."""
    range_m = np.asarray(range_m, np.float64)
    if range_m.ndim != 2:
        raise ValueError(f"range image: expected [H, W] ranges, got shape {range_m.shape}")
    height, width = range_m.shape
    extrinsic = np.asarray(extrinsic, np.float64).reshape(4, 4)
    inclinations = np.asarray(inclinations, np.float64)
    if inclinations.shape != (height,):
        raise ValueError(f"inclinations: expected shape ({height},), got {inclinations.shape}")
    rows, cols = np.nonzero(range_m > 0)
    distance = range_m[rows, cols]
    azimuth = column_azimuths(width)[cols] - np.arctan2(extrinsic[1, 0], extrinsic[0, 0])
    inclination = inclinations[rows]
    laser = distance[:, None] * np.stack([
        np.cos(azimuth) * np.cos(inclination), np.sin(azimuth) * np.cos(inclination),
        np.sin(inclination)], -1)
    vehicle = laser @ extrinsic[:3, :3].T + extrinsic[:3, 3]
    if pixel_pose is None:
        return vehicle
    if frame_pose is None:
        raise ValueError("frame_pose: needed with pixel_pose, to return to the frame's vehicle "
                         "frame")
    pixel_pose = np.asarray(pixel_pose, np.float64)
    if pixel_pose.shape != (height, width, 4, 4):
        raise ValueError(
            f"pixel_pose: expected shape ({height}, {width}, 4, 4), got {pixel_pose.shape}")
    pose = pixel_pose[rows, cols]
    world = np.einsum("nij,nj->ni", pose[:, :3, :3], vehicle) + pose[:, :3, 3]
    frame_pose = np.asarray(frame_pose, np.float64).reshape(4, 4)
    # vehicle = R^T (world - t) for the frame pose [R | t].
    return (world - frame_pose[:3, 3]) @ frame_pose[:3, :3]
