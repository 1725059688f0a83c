"""3D boxes of the people to estimate, as a JSON file (m, rad; the points' frame, z up).

A box: `center` [3] (x, y, z of the box's centre), `size` [3] (length along the heading,
width, height; > 0), `heading` (rad about z, 0 along x, counter-clockwise seen from above) and
`id` (a string; in a file optional, default the box's index). A file holds a JSON list of
boxes, or {"boxes": [...]}; an empty list is valid. Box frame (DESIGN §3): origin at the box's
centre, rotated by -heading, so that x is the box's forward.
"""

import dataclasses

import numpy as np

from hum3dil_tf import geometry_np
from hum3dil_tf.frames import FrameInputError, _load_json, _numbers, _shown
from hum3dil_tf.json_file import write_json

BOX_KEYS = ("center", "size", "heading")


def _center(value, where):
    expected = "3 finite numbers (x, y, z; m)"
    center = _numbers(value, where, expected)
    if center.shape != (3,):
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}")
    return center


def _size(value, where):
    expected = "3 positive numbers (length, width, height; m)"
    size = _numbers(value, where, expected)
    if size.shape != (3,) or np.any(size <= 0):
        raise FrameInputError(f"{where}: expected {expected}, got {_shown(value)}")
    return size


def _heading(value, where):
    heading = _numbers(value, where, "a finite number (rad)")
    if heading.shape:
        raise FrameInputError(f"{where}: expected a finite number (rad), got {_shown(value)}")
    return float(heading)


@dataclasses.dataclass(frozen=True, eq=False)
class Box3D:
    """One 3D box in the points' frame (z up).

    center: float64 [3] (x, y, z of the centre; m). size: float64 [3] (length along heading,
    width, height; m, > 0). heading: float (rad about z, 0 along x). id: a non-empty string.
    source: only names the input in error messages. Validated on construction
    (FrameInputError naming source and the field); arrays are read-only.
    """

    center: np.ndarray
    size: np.ndarray
    heading: float
    id: str
    source: dataclasses.InitVar[str] = "Box3D"

    def __post_init__(self, source):
        for name, parse in (("center", _center), ("size", _size)):
            array = parse(getattr(self, name), f"{source}: {name}")
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        object.__setattr__(self, "heading", _heading(self.heading, f"{source}: heading"))
        if not isinstance(self.id, str) or not self.id:
            raise FrameInputError(f"{source}: id: expected a non-empty string, got "
                                  f"{_shown(self.id)}")


def _box_from_dict(values, index, source):
    where = f"{source}: box {index}"
    if not isinstance(values, dict):
        raise FrameInputError(f"{where}: expected a JSON object with center, size and heading, "
                              f"got {_shown(values)}")
    for key in BOX_KEYS:
        if key not in values:
            raise FrameInputError(f"{where}: {key}: expected a value (a box needs center, size "
                                  "and heading), got no such key")
    box_id = values.get("id", str(index))
    if isinstance(box_id, int) and not isinstance(box_id, bool):
        box_id = str(box_id)
    return Box3D(values["center"], values["size"], values["heading"], box_id, source=where)


def read_boxes(path):
    """The boxes in the JSON file at path, in file order: list[Box3D].

    Raises FrameInputError (naming the box by index and the field) for a missing file, bad
    JSON, a malformed box or a duplicate id.
    """
    values = _load_json(path, 'a list of 3D boxes, or {"boxes": [...]}')
    if isinstance(values, dict) and "boxes" in values:
        values = values["boxes"]
    if not isinstance(values, list):
        raise FrameInputError(f'{path}: expected a JSON list of boxes or {{"boxes": [...]}}, '
                              f"got {_shown(values)}")
    boxes, first_index = [], {}
    for index, item in enumerate(values):
        box = _box_from_dict(item, index, path)
        if box.id in first_index:
            raise FrameInputError(f"{path}: box {index}: id: expected a unique id, got "
                                  f"{box.id!r} (box {first_index[box.id]} has it too)")
        first_index[box.id] = index
        boxes.append(box)
    return boxes


def write_boxes(path, boxes):
    """Writes boxes (a sequence of Box3D) to path as a JSON list (read_boxes' inverse)."""
    write_json(path, [{"id": box.id, "center": box.center.tolist(), "size": box.size.tolist(),
                       "heading": box.heading} for box in boxes])


def box_to_vehicle_array(box):
    """box as float64 [7] in WOD's layout: [cx, cy, cz, length, width, height, heading]."""
    return np.concatenate([box.center, box.size, [box.heading]])


def box_corners(box):
    """The 8 corners of box: float64 [8, 3] (m, the points' frame)."""
    return geometry_np.box_corners(box_to_vehicle_array(box))


def points_in_box(points, box, margin_m=0.0):
    """bool [N]: points [N, >= 3] (x, y, z first; m) inside box grown by margin_m on every side
    (computed in the box frame)."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points: expected shape [N, >= 3], got {list(points.shape)}")
    return geometry_np.inside_box(points[:, :3], box_to_vehicle_array(box), margin_m)
