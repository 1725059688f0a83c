"""Ego motion and sensor timing of one synthetic frame.

The scene is generated in a local world frame: the frame's vehicle sits at the origin at time 0,
facing `heading_rad`, level. The vehicle drives at `speed_mps` along its heading while turning
at `yaw_rate_rad_s`; each camera image is taken at its own pose_timestamp, with the rig's
offsets between cameras and its trigger, shutter and readout times, so the rolling shutter
sees the real exposure pattern (a rig camera's timing, hum3dil_tf.rigs). `to_global` adds a
WOD-like offset to poses and times when the example is written (the schema re-centres them
again when it encodes).
"""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Ego:
    """heading_rad: yaw of the vehicle at the frame time in the local world frame."""

    speed_mps: float
    yaw_rate_rad_s: float
    heading_rad: float


def sample_ego(rng, max_speed_mps=15.0, max_yaw_rate_rad_s=0.3):
    """Forward speed uniform in [0, max_speed_mps] (a quarter of frames stand still), yaw
    rate normal with sd max / 3, clipped to +-max."""
    speed = 0.0 if rng.random() < 0.25 else rng.uniform(0.0, max_speed_mps)
    yaw_rate = float(np.clip(rng.normal(0, max_yaw_rate_rad_s / 3), -max_yaw_rate_rad_s,
                             max_yaw_rate_rad_s))
    return Ego(speed, yaw_rate, rng.uniform(-np.pi, np.pi))


def vehicle_pose(ego, time_s):
    """[4, 4] vehicle -> local world at time_s after the frame time (constant speed and turn)."""
    yaw = ego.heading_rad + ego.yaw_rate_rad_s * time_s
    if abs(ego.yaw_rate_rad_s) > 1e-9:
        k = ego.speed_mps / ego.yaw_rate_rad_s
        x = k * (np.sin(yaw) - np.sin(ego.heading_rad))
        y = k * (np.cos(ego.heading_rad) - np.cos(yaw))
    else:
        x = ego.speed_mps * time_s * np.cos(yaw)
        y = ego.speed_mps * time_s * np.sin(yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:2, 3] = x, y
    return pose


def image_metadata(camera, ego):
    """The image metadata dict of a rigs.RigCamera (local world frame, times from the frame
    time)."""
    timing = camera.timing
    pose_time = timing["pose_timestamp"]
    pose = vehicle_pose(ego, pose_time)
    yaw = ego.heading_rad + ego.yaw_rate_rad_s * pose_time
    velocity = np.array([ego.speed_mps * np.cos(yaw), ego.speed_mps * np.sin(yaw), 0.0,
                         0.0, 0.0, ego.yaw_rate_rad_s])
    return {
        "pose": pose,
        "velocity": velocity,
        "pose_timestamp": pose_time,
        "shutter": timing["shutter"],
        "camera_trigger_time": timing["camera_trigger_time"],
        "camera_readout_done_time": timing["camera_readout_done_time"],
        "frame_pose": vehicle_pose(ego, 0.0),
    }


@dataclasses.dataclass(frozen=True)
class GlobalOffset:
    """A WOD-like placement of the local world: translation [3] (m) and start time (s)."""

    translation_m: np.ndarray
    time_s: float


def sample_global_offset(rng):
    translation = np.array([rng.uniform(-3e4, 3e4), rng.uniform(-3e4, 3e4), rng.uniform(-200, 200)])
    return GlobalOffset(translation, 1.5e9 + rng.uniform(0.0, 2e8))


def to_global(metadata, offset):
    """image_metadata with poses and times moved by offset (float64)."""
    out = dict(metadata)
    for key in ("pose", "frame_pose"):
        pose = np.array(metadata[key])
        pose[:3, 3] += offset.translation_m
        out[key] = pose
    for key in ("pose_timestamp", "camera_trigger_time", "camera_readout_done_time"):
        out[key] = metadata[key] + offset.time_s
    return out
