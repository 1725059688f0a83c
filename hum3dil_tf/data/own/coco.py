"""COCO's 17 keypoints against the project's 14, the keypoints_2d.json file of an own frame, and
the matching of a 2D pose detector's people to 3D boxes.

Mapping (docs/conventions.md, "COCO keypoints"): COCO 0 (nose) is camera-order joint 0; COCO
5 + j (left shoulder ... right ankle) is camera-order joint 1 + j for j = 0..11; COCO's eyes
and ears (1..4) have no project joint; the project's forehead (camera index 13) has no COCO
joint and stays unlabelled. COCO's visibility v is the project's: 0 unlabelled, 1 labelled
but occluded, 2 labelled and visible. COCO and OpenCV put the first pixel's centre at 0, the
project (WOD) at 0.5: a project pixel coordinate is the COCO one + WOD_FROM_OPENCV_PX.

keypoints_2d.json is a JSON list in one of two forms (FORMS):
  * "ids": `{"id": BOX_ID, "keypoints": [x, y, v] * 17}`, one per labelled 3D box;
  * "coco": COCO annotations as 2D pose detectors write them, `{"keypoints": [x, y, v] * 17,
    "bbox": [x, y, w, h], "score": S}` (score optional and not used), with no id: each is
    matched to a 3D box by match_by_iou.
Coordinates are OpenCV px (x right, y down). Numbers only, NumPy only (no TensorFlow).
"""

import dataclasses
from typing import Optional

import numpy as np

from hum3dil_tf import keypoints
from hum3dil_tf.frames import FrameInputError, _load_json, _numbers, _shown
from hum3dil_tf.frames.calibration import WOD_FROM_OPENCV_PX
from hum3dil_tf.json_file import write_json

COCO_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
NUM_COCO = len(COCO_NAMES)
# Camera-order index of each COCO keypoint, None for the eyes and ears.
CAMERA_INDEX_OF_COCO = tuple(keypoints.CAMERA_NAMES.index(name)
                             if name in keypoints.CAMERA_NAMES else None
                             for name in COCO_NAMES)
FORMS = ("ids", "coco")
COCO_VISIBILITIES = (keypoints.NOT_LABELLED, keypoints.OCCLUDED, keypoints.VISIBLE)


@dataclasses.dataclass(frozen=True, eq=False)
class Person2D:
    """One annotation of keypoints_2d.json, in the project's terms.

    index: its position in the file (for messages). keypoints_2d: float64 [14, 2], camera
    order, WOD px (0 where unlabelled; the forehead always). visibility: int64 [14] (0, 1, 2).
    box_id: the 3D box it labels (the "ids" form), else None. bbox_px: float64 [4] x_min,
    y_min, x_max, y_max in WOD px (the "coco" form), else None.
    """

    index: int
    keypoints_2d: np.ndarray
    visibility: np.ndarray
    box_id: Optional[str] = None
    bbox_px: Optional[np.ndarray] = None


def camera_keypoints_from_coco(coco_keypoints, where="keypoints"):
    """COCO keypoints [x, y, v] * 17 (OpenCV px) -> (keypoints_2d float64 [14, 2] in camera
    order, WOD px, visibility int64 [14]); eyes and ears are left out, the forehead is
    unlabelled, and an unlabelled joint's coordinates are 0.

    Raises FrameInputError `where: expected 51 numbers ..., got ...` for another length,
    non-finite numbers or a v outside {0, 1, 2}.
    """
    expected = f"{3 * NUM_COCO} finite numbers (17 COCO keypoints as x, y, v)"
    values = _numbers(coco_keypoints, where, expected)
    if values.shape != (3 * NUM_COCO,):
        got = f"{values.size} numbers" if values.ndim == 1 else f"shape {list(values.shape)}"
        raise FrameInputError(f"{where}: expected {expected}, got {got}")
    values = values.reshape(NUM_COCO, 3)
    bad = [i for i, v in enumerate(values[:, 2]) if v not in COCO_VISIBILITIES]
    if bad:
        raise FrameInputError(f"{where}: expected v in {{0, 1, 2}} for every keypoint, got "
                              f"{values[bad[0], 2]:g} for COCO keypoint {bad[0]} "
                              f"({COCO_NAMES[bad[0]]})")
    keypoints_2d = np.zeros((keypoints.NUM_JOINTS, 2))
    visibility = np.zeros(keypoints.NUM_JOINTS, np.int64)
    for (x, y, v), camera_index in zip(values, CAMERA_INDEX_OF_COCO):
        if camera_index is not None and v > 0:
            keypoints_2d[camera_index] = (x + WOD_FROM_OPENCV_PX, y + WOD_FROM_OPENCV_PX)
            visibility[camera_index] = int(v)
    return keypoints_2d, visibility


def coco_keypoints_from_camera(keypoints_2d, visibility):
    """Camera-order keypoints_2d [14, 2] (WOD px) with visibility [14] (0, 1, 2) -> COCO
    keypoints [x, y, v] * 17 (a list of 51 floats, OpenCV px): the 13 joints COCO has, their
    visibility kept; eyes, ears and every unlabelled joint are 0, 0, 0; the forehead is
    dropped. camera_keypoints_from_coco's inverse on those 13 joints."""
    keypoints_2d = np.asarray(keypoints_2d, np.float64)
    visibility = np.asarray(visibility)
    if keypoints_2d.shape != (keypoints.NUM_JOINTS, 2) or visibility.shape != (
            keypoints.NUM_JOINTS,):
        raise ValueError(f"keypoints_2d, visibility: expected [14, 2] and [14], got "
                         f"{list(keypoints_2d.shape)} and {list(visibility.shape)}")
    coco = np.zeros((NUM_COCO, 3))
    for i, camera_index in enumerate(CAMERA_INDEX_OF_COCO):
        if camera_index is not None and visibility[camera_index] > 0:
            coco[i] = (*(keypoints_2d[camera_index] - WOD_FROM_OPENCV_PX),
                       visibility[camera_index])
    return coco.reshape(-1).tolist()


def _bbox(value, where):
    """COCO bbox [x, y, w, h] (OpenCV px) -> [4] x_min, y_min, x_max, y_max in WOD px."""
    expected = "4 finite numbers [x, y, w, h] (OpenCV px, w and h >= 0)"
    bbox = _numbers(value, where, expected)
    if bbox.shape != (4,) or np.any(bbox[2:] < 0):
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}")
    x_min, y_min = bbox[:2] + WOD_FROM_OPENCV_PX
    return np.array([x_min, y_min, x_min + bbox[2], y_min + bbox[3]])


def _person(value, index, form, source):
    """The Person2D of one annotation of a file in form; FrameInputError naming it."""
    where = f"{source}: annotation {index}"
    if not isinstance(value, dict):
        raise FrameInputError(f"{where}: expected a JSON object, got {_shown(value)}")
    required = ("id", "keypoints") if form == "ids" else ("keypoints", "bbox")
    for key in required:
        if key not in value:
            raise FrameInputError(f"{where}: {key}: expected a value (the {form} form needs "
                                  f"{' and '.join(required)}), got no such key")
    keypoints_2d, visibility = camera_keypoints_from_coco(value["keypoints"],
                                                          f"{where}: keypoints")
    if form == "coco":
        return Person2D(index, keypoints_2d, visibility,
                        bbox_px=_bbox(value["bbox"], f"{where}: bbox"))
    box_id = value["id"]
    if isinstance(box_id, int) and not isinstance(box_id, bool):
        box_id = str(box_id)  # as frames.boxes reads a box's id
    if not isinstance(box_id, str) or not box_id:
        raise FrameInputError(f"{where}: id: expected a box id (a non-empty string), got "
                              f"{_shown(box_id)}")
    return Person2D(index, keypoints_2d, visibility, box_id=box_id)


def _form_of(values, source):
    """"ids" when every annotation has an id, "coco" when none has; FrameInputError for a mix."""
    with_id = [isinstance(v, dict) and "id" in v for v in values]
    if all(with_id):
        return "ids"
    if not any(with_id):
        return "coco"
    index = with_id.index(not with_id[0])
    raise FrameInputError(f"{source}: annotation {index}: id: expected an id in every "
                          "annotation (the ids form) or in none (the COCO form), got "
                          f"{'one' if with_id[index] else 'none'}, unlike annotation 0")


def read_keypoints_2d(path):
    """The annotations of the keypoints_2d.json file at path: (form, list[Person2D]) in file
    order (form "ids" for an empty list). Raises FrameInputError naming the file, the
    annotation (by index) and the field: a missing file, bad JSON, a wrong length, a v
    outside {0, 1, 2}, a missing key, a mix of the two forms, an id given twice."""
    values = _load_json(path, "a list of 2D keypoint annotations")
    if not isinstance(values, list):
        raise FrameInputError(f"{path}: expected a JSON list of annotations, got "
                              f"{_shown(values)}")
    form = _form_of(values, path)
    people = [_person(value, index, form, path) for index, value in enumerate(values)]
    first = {}
    for person in people:
        if person.box_id is not None and person.box_id in first:
            raise FrameInputError(f"{path}: annotation {person.index}: id: expected one "
                                  f"annotation per box, got {person.box_id!r} again "
                                  f"(annotation {first[person.box_id]})")
        first.setdefault(person.box_id, person.index)
    return form, people


def write_keypoints_2d(path, annotations, form="ids"):
    """Writes annotations to path as keypoints_2d.json (read_keypoints_2d's inverse).

    annotations: a list of dicts in the file's own terms (OpenCV px): form "ids" `{"id",
    "keypoints" [51]}`, form "coco" `{"keypoints" [51], "bbox" [x, y, w, h], "score"
    (optional)}`; make `keypoints` with coco_keypoints_from_camera. Each is checked as
    read_keypoints_2d checks it (FrameInputError naming it); other keys are not written.
    """
    if form not in FORMS:
        raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
    keys = ("id", "keypoints") if form == "ids" else ("keypoints", "bbox", "score")
    rows = []
    for index, annotation in enumerate(annotations):
        if form == "coco" and "id" in annotation:
            raise FrameInputError(f"{path}: annotation {index}: id: expected none in the COCO "
                                  "form (its annotations are matched to boxes), got one")
        _person(annotation, index, form, path)
        rows.append({key: np.asarray(annotation[key]).tolist() if key != "id"
                     else annotation[key] for key in keys if key in annotation})
    write_json(path, rows)


def rectangle_iou(rectangles_a, rectangles_b):
    """Intersection over union [A, B] of rectangles_a [A, 4] and rectangles_b [B, 4] (x_min,
    y_min, x_max, y_max, the same pixels); 0 where the union is empty."""
    a = np.asarray(rectangles_a, np.float64).reshape(-1, 4)[:, None]
    b = np.asarray(rectangles_b, np.float64).reshape(-1, 4)[None]
    width = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    height = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0,
                     None)
    intersection = width * height
    union = ((a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
             + (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1]) - intersection)
    return np.divide(intersection, union, out=np.zeros_like(intersection), where=union > 0)


def match_by_iou(iou, min_iou):
    """Greedy one-to-one matching of rows (annotations) to columns (boxes) by iou [A, B]:
    pairs taken from the highest IoU down (ties: the lower row, then column, first), each
    row and column at most once, none below min_iou. Returns {row: column}."""
    iou = np.asarray(iou, np.float64)
    order = sorted(((-iou[a, b], a, b) for a in range(iou.shape[0])
                    for b in range(iou.shape[1]) if iou[a, b] >= min_iou))
    matches, taken = {}, set()
    for _, a, b in order:
        if a not in matches and b not in taken:
            matches[a] = b
            taken.add(b)
    return matches
