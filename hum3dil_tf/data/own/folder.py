"""One frame of one's own rig as a folder of files, read with its labels.

A frame folder holds predict.py's own-frame files (docs/predict.md), read as predict.py reads
them, and the labels:
  * `image.*` (PNG or JPEG, predict.modes.read_image) and exactly one `points.*`
    (frames.points.POINT_FORMATS), `calibration.json`, `boxes.json` (3D boxes, the points'
    frame, z up);
  * `keypoints_2d.json`: 2D keypoints, COCO's 17 in OpenCV px, by box id or as a 2D pose
    detector's annotations matched to the boxes (hum3dil_tf.data.own.coco);
  * optional `keypoints_3d.json`: `[{"id": BOX_ID, "keypoints": [14][3], "visibility": [14]}]`,
    WOD's laser order, m, the points' frame;
  * optional `frame.json`: `{"sequence": NAME, "timestamp": SECONDS}` (both optional; a frame
    without a sequence is a sequence of its own, named after its folder; the timestamp orders
    a sequence's frames).

A COCO annotation is matched to the 3D box whose rectangle of projected corners (the box/2d of
the box's example, WOD px) it overlaps most: greedy by IoU, highest first, one annotation per
box, none below min_iou (coco.match_by_iou); those left are counted as unmatched. Every bad
input raises FrameInputError, one line naming the file (so the frame) and the field.
"""

import dataclasses
import glob
import os
from typing import Dict, Optional

import numpy as np

from hum3dil_tf.data import schema
from hum3dil_tf.data.own import coco
from hum3dil_tf.frames import FrameInputError, _load_json, _numbers, _shown
from hum3dil_tf.frames.boxes import read_boxes
from hum3dil_tf.frames.calibration import WOD_FROM_OPENCV_PX, read_calibration
from hum3dil_tf.frames.points import POINT_FORMATS, read_points
from hum3dil_tf.keypoints import CAMERA_NAMES, NUM_JOINTS
from hum3dil_tf.predict import frame_rows
from hum3dil_tf.predict.modes import IMAGE_FORMATS, read_image

KEYPOINTS_2D, KEYPOINTS_3D, FRAME_INFO = "keypoints_2d.json", "keypoints_3d.json", "frame.json"


@dataclasses.dataclass(frozen=True)
class FrameFolder:
    """A frame folder and its frame.json: path, name (the folder's), sequence (frame.json's,
    else the name) and timestamp (s, or None)."""

    path: str
    name: str
    sequence: str
    timestamp: Optional[float] = None


@dataclasses.dataclass(frozen=True, eq=False)
class OwnFrame:
    """A frame read whole: image uint8 [H, W, 3]; points float64 [N, >= 3] (m, the points'
    frame); calibration (frames.calibration.Calibration); boxes (list of Box3D);
    labels_2d {box id: (keypoints_2d float64 [14, 2] camera order, WOD px, visibility int64
    [14])}; labels_3d {box id: (keypoints_3d float64 [14, 3] laser order, m, visibility int64
    [14])}; unmatched_2d: annotations of the COCO form matched to no box; rectangles float64
    [len(boxes), 4]: box_rectangles."""

    folder: FrameFolder
    image: np.ndarray
    points: np.ndarray
    calibration: object
    boxes: list
    labels_2d: Dict[str, tuple]
    labels_3d: Dict[str, tuple]
    unmatched_2d: int
    rectangles: np.ndarray


def frame_folder(path):
    """The FrameFolder of the folder at path (its frame.json read when there is one)."""
    name = os.path.basename(os.path.normpath(path))
    info_path = os.path.join(path, FRAME_INFO)
    if not os.path.exists(info_path):
        return FrameFolder(path, name, name)
    info = _load_json(info_path, '{"sequence": NAME, "timestamp": SECONDS}')
    if not isinstance(info, dict):
        raise FrameInputError(f"{info_path}: expected a JSON object, got {_shown(info)}")
    sequence = info.get("sequence", name)
    if not isinstance(sequence, str) or not sequence:
        raise FrameInputError(f"{info_path}: sequence: expected a non-empty string, got "
                              f"{_shown(sequence)}")
    timestamp = info.get("timestamp")
    if timestamp is not None:
        timestamp = _numbers(timestamp, f"{info_path}: timestamp", "a finite number (s)")
        if timestamp.shape:
            raise FrameInputError(f"{info_path}: timestamp: expected a finite number (s), "
                                  f"got {_shown(info['timestamp'])}")
        timestamp = float(timestamp)
    return FrameFolder(path, name, sequence, timestamp)


def _one_file(folder, stem, formats):
    """The one file stem.* of folder; FrameInputError naming none or several."""
    found = sorted(glob.glob(os.path.join(glob.escape(folder), stem + ".*")))
    if len(found) != 1:
        got = ", ".join(os.path.basename(f) for f in found) or "none"
        raise FrameInputError(f"{folder}: {stem}: expected exactly one {stem}.* file "
                              f"({', '.join(formats)}), got {got}")
    return found[0]


def _labels_3d(path, boxes):
    """{box id: (keypoints_3d [14, 3], visibility [14])} of keypoints_3d.json at path."""
    values = _load_json(path, 'a list of {"id", "keypoints" [14][3], "visibility" [14]}')
    if not isinstance(values, list):
        raise FrameInputError(f"{path}: expected a JSON list, got {_shown(values)}")
    by_id = {box.id: box for box in boxes}
    labels = {}
    for index, value in enumerate(values):
        where = f"{path}: person {index}"
        if not isinstance(value, dict):
            raise FrameInputError(f"{where}: expected a JSON object, got {_shown(value)}")
        for key in ("id", "keypoints", "visibility"):
            if key not in value:
                raise FrameInputError(f"{where}: {key}: expected a value, got no such key")
        box = _box_of(value["id"], by_id, labels, where)
        expected = "[14][3] finite numbers (laser order, m)"
        keypoints_3d = _numbers(value["keypoints"], f"{where}: keypoints", expected)
        if keypoints_3d.shape != (NUM_JOINTS, 3):
            raise FrameInputError(f"{where}: keypoints: expected {expected}, got shape "
                                  f"{list(keypoints_3d.shape)}")
        visibility = _visibility(value["visibility"], f"{where}: visibility")
        reach_m = np.linalg.norm(box.size) + schema.MAX_BEYOND_DIAGONAL_M
        far = (visibility > 0) & (np.linalg.norm(keypoints_3d - box.center, axis=1) > reach_m)
        if far.any():
            joint = int(np.argmax(far))
            raise FrameInputError(
                f"{where}: keypoints: expected labelled keypoints within {reach_m:.2f} m of "
                f"box {box.id}'s centre (its diagonal + {schema.MAX_BEYOND_DIAGONAL_M:g} m), "
                f"got joint {joint} at {_shown(keypoints_3d[joint].round(3))}")
        labels[box.id] = (keypoints_3d, visibility)
    return labels


def _box_of(box_id, by_id, labelled, where):
    """The box of by_id that box_id names; FrameInputError for an unknown or repeated id."""
    if isinstance(box_id, int) and not isinstance(box_id, bool):
        box_id = str(box_id)
    if box_id not in by_id:
        known = ", ".join(repr(b) for b in by_id) or "none"
        raise FrameInputError(f"{where}: id: expected the id of a box of boxes.json ({known}), "
                              f"got {_shown(box_id)}")
    if box_id in labelled:
        raise FrameInputError(f"{where}: id: expected one label per box, got {box_id!r} again")
    return by_id[box_id]


def _visibility(value, where):
    expected = "14 values in {0, 1, 2}"
    visibility = _numbers(value, where, expected)
    if visibility.shape != (NUM_JOINTS,) or not np.all(np.isin(visibility, (0, 1, 2))):
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}")
    return visibility.astype(np.int64)


def _check_inside_image(path, people, image_size):
    """FrameInputError naming the annotation of a labelled point more than
    schema.MAX_OUTSIDE_IMAGE_PX outside the image (the rule training applies)."""
    size = np.asarray(image_size, np.float64)
    reach = schema.MAX_OUTSIDE_IMAGE_PX
    for person in people:
        outside = (person.visibility > 0) & np.any(
            (person.keypoints_2d < -reach) | (person.keypoints_2d > size + reach), axis=1)
        if outside.any():
            joint = int(np.argmax(outside))
            x, y = person.keypoints_2d[joint] - WOD_FROM_OPENCV_PX
            raise FrameInputError(
                f"{path}: annotation {person.index}: keypoints: expected labelled points at "
                f"most {reach:g} px outside the {image_size[0]} x {image_size[1]} image, got "
                f"{CAMERA_NAMES[joint]} at ({x:g}, {y:g})")


def _check_plausible_boxes(path, boxes):
    """FrameInputError naming a box that training would find implausible: a size above
    schema.MAX_BOX_SIZE_M or a centre farther than schema.MAX_BOX_RANGE_M."""
    for index, box in enumerate(boxes):
        if np.any(box.size > schema.MAX_BOX_SIZE_M):
            raise FrameInputError(f"{path}: box {index}: size: expected at most "
                                  f"{schema.MAX_BOX_SIZE_M:g} m a side (a person), got "
                                  f"{_shown(box.size.tolist())}")
        if np.linalg.norm(box.center) > schema.MAX_BOX_RANGE_M:
            raise FrameInputError(f"{path}: box {index}: center: expected within "
                                  f"{schema.MAX_BOX_RANGE_M:g} m of the points' origin, got "
                                  f"{_shown(box.center.tolist())}")


def box_rectangles(boxes, calibration):
    """The rectangle of each box's projected corners [len(boxes), 4] (x_min, y_min, x_max,
    y_max, WOD px: the box/2d of its example), NaN for a box with no meaningful projection
    (frame_rows.projected_corners)."""
    rectangles = np.full((len(boxes), 4), np.nan)
    for i, box in enumerate(boxes):
        corners_uv_px = frame_rows.projected_corners(box, calibration)
        if not isinstance(corners_uv_px, frame_rows.Skipped):
            corners_wod_px = corners_uv_px + WOD_FROM_OPENCV_PX
            rectangles[i] = np.concatenate([corners_wod_px.min(0), corners_wod_px.max(0)])
    return rectangles


def _labels_2d(path, boxes, calibration, rectangles, min_iou):
    """({box id: (keypoints_2d, visibility)}, unmatched) of keypoints_2d.json at path;
    rectangles: box_rectangles of boxes."""
    form, people = coco.read_keypoints_2d(path)
    _check_inside_image(path, people, calibration.image_size)
    if form == "ids":
        by_id, labels = {box.id: box for box in boxes}, {}
        for person in people:
            box = _box_of(person.box_id, by_id, labels, f"{path}: annotation {person.index}")
            labels[box.id] = (person.keypoints_2d, person.visibility)
        return labels, 0
    iou = np.nan_to_num(coco.rectangle_iou([p.bbox_px for p in people], rectangles), nan=0.0)
    matches = coco.match_by_iou(iou, min_iou)
    labels = {boxes[b].id: (people[a].keypoints_2d, people[a].visibility)
              for a, b in matches.items()}
    return labels, len(people) - len(matches)


def read_frame(folder, min_iou):
    """The OwnFrame of a FrameFolder (module docstring), 2D people matched to boxes at IoU >=
    min_iou. Raises FrameInputError (one line naming the file and the field) for a missing,
    doubled or unreadable file, an image not of the calibration's size, a box larger or
    farther than training accepts, an unknown box id, keypoints of the wrong length or a
    labelled 2D point more than MAX_OUTSIDE_IMAGE_PX outside the image."""
    path = folder.path
    calibration = read_calibration(os.path.join(path, "calibration.json"))
    image_path = _one_file(path, "image", IMAGE_FORMATS)
    points_path = _one_file(path, "points", POINT_FORMATS)
    image = read_image(image_path)
    try:
        frame_rows.check_image(image, calibration)
    except FrameInputError as error:
        raise FrameInputError(f"{image_path}: {error}") from None
    points = read_points(points_path)
    boxes_path = os.path.join(path, "boxes.json")
    boxes = read_boxes(boxes_path)
    _check_plausible_boxes(boxes_path, boxes)
    rectangles = box_rectangles(boxes, calibration)
    labels_2d, unmatched = _labels_2d(os.path.join(path, KEYPOINTS_2D), boxes, calibration,
                                      rectangles, min_iou)
    labels_3d_path = os.path.join(path, KEYPOINTS_3D)
    labels_3d = _labels_3d(labels_3d_path, boxes) if os.path.exists(labels_3d_path) else {}
    return OwnFrame(folder, image, points, calibration, boxes, labels_2d, labels_3d, unmatched,
                    rectangles)
