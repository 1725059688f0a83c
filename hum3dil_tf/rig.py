"""The real calibration of one WOD frame, shipped as package data (wod_rig.json).

Cameras: FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT, each with `intrinsic` [9],
`extrinsic` [4, 4] (camera -> vehicle), `width`, `height`, `rolling_shutter_direction` and
`example_image_metadata` (pose [4, 4], velocity [6], pose_timestamp, shutter,
camera_trigger_time, camera_readout_done_time). Lasers: `beam_inclinations` (rad, lowest first)
and `extrinsic` [4, 4] (laser -> vehicle). `frame_pose` [4, 4] vehicle -> global.
"""

import functools
import importlib.resources
import json

import numpy as np

CAMERA_IDS = {"FRONT": 1, "FRONT_LEFT": 2, "FRONT_RIGHT": 3, "SIDE_LEFT": 4, "SIDE_RIGHT": 5}


def _as_arrays(node):
    if isinstance(node, dict):
        return {k: _as_arrays(v) for k, v in node.items()}
    if isinstance(node, list):
        return np.asarray(node, np.float64)
    return node


@functools.lru_cache(maxsize=1)
def _raw():
    text = importlib.resources.files("hum3dil_tf").joinpath("wod_rig.json").read_text()
    return json.loads(text)


def load_rig():
    """The rig as nested dicts of float64 arrays; 4x4 matrices reshaped to [4, 4]."""
    rig = _as_arrays(_raw())
    for group in ("cameras", "lasers"):
        for sensor in rig[group].values():
            sensor["extrinsic"] = sensor["extrinsic"].reshape(4, 4)
            meta = sensor.get("example_image_metadata")
            if meta is not None:
                meta["pose"] = meta["pose"].reshape(4, 4)
    rig["frame_pose"] = rig["frame_pose"].reshape(4, 4)
    return rig
