"""One frame of any camera + LiDAR rig -> one serving row per 3D box, and the predictions back
in the frame's own terms.

The rig's points' frame (that of the point cloud and the boxes, z up) plays the part of WOD's
vehicle frame; the camera becomes a WOD camera of the same lens (frames.calibration.
wod_calibration), global shutter and still (identity poses, zero velocity, equal times).
Per box, as the WOD converter makes examples (data.wod.examples):
  * crop: the 3D box's 8 corners projected into the image, their bounding rectangle grown by
    ExampleOptions.crop_margin of its size on each side, rounded outwards and clipped to the
    image;
  * points: those inside the 3D box grown by ExampleOptions.box_margin_m on every side.
A box that cannot be predicted gets a Skipped reason instead of a row: a corner at or behind
the camera's plane (no crop of it can be cut), a corner beyond the field of view where the
lens model holds, a projection that misses the image, or no point.
"""

import dataclasses
from typing import Optional

import numpy as np

from hum3dil_tf import keypoints
from hum3dil_tf.camera import MAX_RADIAL_DISTORTION, MIN_RADIAL_DISTORTION
from hum3dil_tf.data.wod.examples import ExampleOptions, crop_box
from hum3dil_tf.frames import FrameInputError
from hum3dil_tf.frames.boxes import box_corners, box_to_vehicle_array, points_in_box
from hum3dil_tf.frames.calibration import (WOD_FROM_OPENCV_PX, project_opencv, radial_factor,
                                           wod_calibration)
from hum3dil_tf.serve import signature

CROP_MARGIN = ExampleOptions.crop_margin
BOX_MARGIN_M = ExampleOptions.box_margin_m
MIN_CORNER_DEPTH_M = 0.1  # a box corner nearer the camera's plane than this: no crop


@dataclasses.dataclass(frozen=True)
class Skipped:
    """Why a box gets no prediction, one line for a person."""

    reason: str


@dataclasses.dataclass(frozen=True)
class BoxPrediction:
    """The answer for one box. keypoints_3d [14, 3] (laser order, the points' frame, m),
    keypoints_2d [14, 2] (px: OpenCV's projection of keypoints_3d with the frame's
    calibration), keypoints_2d_valid [14] (in front of the camera and inside the image),
    crop_box [4] (px) and num_points (in the grown box; the model keeps at most its
    max_points of them); all None with `skipped` set when the box could not be predicted."""

    id: str
    keypoints_3d: Optional[np.ndarray] = None
    keypoints_2d: Optional[np.ndarray] = None
    keypoints_2d_valid: Optional[np.ndarray] = None
    crop_box: Optional[np.ndarray] = None
    num_points: Optional[int] = None
    skipped: Optional[str] = None

    @classmethod
    def skipped_box(cls, box, skipped, num_points=None):
        return cls(id=box.id, skipped=skipped.reason, num_points=num_points)

    @classmethod
    def from_answer(cls, box, row, keypoints_3d, calibration):
        keypoints_3d = np.asarray(keypoints_3d, np.float64)
        uv_px, depth_m = project_opencv(keypoints_3d, calibration)
        width, height = calibration.image_size
        valid = ((depth_m > 0) & (uv_px[:, 0] >= 0) & (uv_px[:, 0] < width)
                 & (uv_px[:, 1] >= 0) & (uv_px[:, 1] < height))
        return cls(id=box.id, keypoints_3d=keypoints_3d, keypoints_2d=uv_px,
                   keypoints_2d_valid=valid, crop_box=np.asarray(row["crop_box"], np.float64),
                   num_points=int(row["num_points"]))

    def as_json(self):
        """A JSON-ready dict (lists; the joint names in keypoints_3d's order)."""
        def listed(value):
            return None if value is None else np.asarray(value).tolist()

        return {"id": self.id, "joint_names": list(keypoints.LASER_NAMES),
                "keypoints_3d": listed(self.keypoints_3d),
                "keypoints_2d": listed(self.keypoints_2d),
                "keypoints_2d_valid": listed(self.keypoints_2d_valid),
                "crop_box": listed(self.crop_box), "num_points": self.num_points,
                "skipped": self.skipped}


def check_image(image, calibration):
    """image as uint8 [H, W, 3] of the calibration's size, else FrameInputError naming it."""
    image = np.asarray(image)
    width, height = calibration.image_size
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise FrameInputError(f"image: expected uint8 [H, W, 3] RGB, got {image.dtype} "
                              f"{list(image.shape)}")
    if image.shape[:2] != (height, width):
        raise FrameInputError(f"image: expected the calibration's image_size {width} x "
                              f"{height} px, got {image.shape[1]} x {image.shape[0]}")
    return image


def check_points(points):
    """points as float64 [N, >= 3] of finite numbers, else FrameInputError naming them."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3 or not np.issubdtype(points.dtype, np.number):
        raise FrameInputError(f"points: expected numbers [N, >= 3] (x, y, z first), got "
                              f"{points.dtype} {list(points.shape)}")
    points = points[:, :3].astype(np.float64)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise FrameInputError(f"points: expected finite x, y, z, got {int(bad.sum())} rows "
                              "with NaN or infinity")
    return points


def _still_camera(calibration):
    """The serving inputs of the camera (WOD names): its lens and place, global shutter,
    identity poses, zero velocity and times."""
    wod = wod_calibration(calibration)
    return {"intrinsic": wod["intrinsic"], "extrinsic": wod["extrinsic"],
            "width": int(wod["width"]), "height": int(wod["height"]),
            "rolling_shutter_direction": wod["rolling_shutter_direction"],
            "pose": np.eye(4), "frame_pose": np.eye(4), "velocity": np.zeros(6),
            "pose_timestamp": 0.0, "shutter": 0.0, "camera_trigger_time": 0.0,
            "camera_readout_done_time": 0.0}


def projected_corners(box, calibration):
    """The box's 8 corners in the image, uv_px [8, 2], or Skipped when they have no meaningful
    projection: a corner nearer the camera's plane than MIN_CORNER_DEPTH_M, or outside the
    field of view where the lens model holds (its radial factor outside Waymo's bounds,
    hum3dil_tf.camera, where the distortion polynomial no longer describes a lens)."""
    corners = box_corners(box)
    corners_uv_px, corners_depth_m = project_opencv(corners, calibration)
    if (corners_depth_m < MIN_CORNER_DEPTH_M).any():
        return Skipped(f"box {box.id}: behind the camera (a corner is "
                       f"{corners_depth_m.min():.2f} m from the camera's plane; at least "
                       f"{MIN_CORNER_DEPTH_M} m is needed to cut a crop)")
    radial = radial_factor(corners, calibration)
    if not np.all((radial >= MIN_RADIAL_DISTORTION) & (radial <= MAX_RADIAL_DISTORTION)):
        return Skipped(f"box {box.id}: outside the image (beyond the field of view where the "
                       "lens model holds)")
    return corners_uv_px


def crop_of_box(box, calibration):
    """The crop [4] (WOD's px, frames.calibration) of box from its projected corners (module
    docstring), or Skipped."""
    corners_uv_px = projected_corners(box, calibration)
    if isinstance(corners_uv_px, Skipped):
        return corners_uv_px
    # The crop in WOD's pixel coordinates, as the model and the image's array indices take it.
    corners_wod_px = corners_uv_px + WOD_FROM_OPENCV_PX
    box_2d = np.concatenate([corners_wod_px.min(axis=0), corners_wod_px.max(axis=0)])
    width, height = calibration.image_size
    crop = crop_box(box_2d, width, height, CROP_MARGIN)
    if crop is None:
        return Skipped(f"box {box.id}: outside the image (projected to u {box_2d[0]:.0f} to "
                       f"{box_2d[2]:.0f}, v {box_2d[1]:.0f} to {box_2d[3]:.0f} px; the image is "
                       f"{width} x {height})")
    return crop


def rows_for_boxes(image, points, calibration, boxes):
    """[(box, serving row or Skipped)] for each box, in order (module docstring). Raises
    FrameInputError naming `image` or `points` when those do not fit the calibration."""
    image = check_image(image, calibration)
    points = check_points(points)
    camera = _still_camera(calibration)
    result = []
    for box in boxes:
        crop = crop_of_box(box, calibration)
        if isinstance(crop, Skipped):
            result.append((box, crop))
            continue
        inside = points[points_in_box(points, box, BOX_MARGIN_M)]
        if not len(inside):
            result.append((box, Skipped(f"box {box.id}: no LiDAR point in it (grown by "
                                        f"{BOX_MARGIN_M} m on each side)")))
            continue
        x0, y0, x1, y1 = (int(v) for v in crop)
        row = {"image": image[y0:y1, x0:x1], "crop_box": crop, "points_vehicle": inside,
               "num_points": len(inside), "box_3d": box_to_vehicle_array(box), **camera}
        result.append((box, {name: np.asarray(row[name], spec.dtype.as_numpy_dtype)
                             for name, spec in signature.INPUT_SPECS.items()}))
    return result
