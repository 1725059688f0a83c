"""Serving rows for checks without a dataset: pedestrians in the packaged rig (the ONNX
check of hum3dil_tf.export, the tests and the inference benchmark)."""

import numpy as np

from hum3dil_tf import geometry_np, rig

BOX_SIZE_M = (0.6, 0.7, 1.8)  # length, width, height of the pedestrian box in rig_rows


def rig_rows(count, num_points, image_size_px=(96, 48), camera="FRONT", seed=0):
    """Serving rows for checks without a dataset: the packaged rig's calibration and raw (global,
    UNIX-time) image metadata, a BOX_SIZE_M box 8-20 m ahead of the camera, num_points points
    uniform in it, the box's pinhole bounding rectangle as crop box, and a random crop image of
    image_size_px (height, width)."""
    wod_rig = rig.load_rig()
    sensor = wod_rig["cameras"][camera]
    metadata = sensor["example_image_metadata"]
    camera_to_vehicle = sensor["extrinsic"]
    f_u, f_v, c_u, c_v = sensor["intrinsic"][:4]
    size_m = np.asarray(BOX_SIZE_M)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(count):
        centre = np.array([camera_to_vehicle[0, 3] + rng.uniform(8, 20), rng.uniform(-2, 2), 0.9])
        box_3d = np.array([*centre, *size_m, rng.uniform(-np.pi, np.pi)])
        points = geometry_np.box_to_vehicle(
            rng.uniform(-0.5, 0.5, (num_points, 3)) * size_m, box_3d)
        corners = geometry_np.box_corners(box_3d)
        corners_camera = (corners - camera_to_vehicle[:3, 3]) @ camera_to_vehicle[:3, :3]
        u_px = c_u - f_u * corners_camera[:, 1] / corners_camera[:, 0]
        v_px = c_v - f_v * corners_camera[:, 2] / corners_camera[:, 0]
        rows.append({
            "image": rng.integers(0, 256, (*image_size_px, 3), np.uint8),
            "crop_box": np.array([u_px.min(), v_px.min(), u_px.max(), v_px.max()], np.float32),
            "points_vehicle": points.astype(np.float32),
            "num_points": np.int32(num_points),
            "intrinsic": sensor["intrinsic"].astype(np.float32),
            "extrinsic": camera_to_vehicle.astype(np.float32),
            "width": np.int32(sensor["width"]),
            "height": np.int32(sensor["height"]),
            "rolling_shutter_direction": np.int32(sensor["rolling_shutter_direction"]),
            "pose": metadata["pose"],
            "velocity": metadata["velocity"].astype(np.float32),
            "pose_timestamp": metadata["pose_timestamp"],
            "shutter": metadata["shutter"],
            "camera_trigger_time": metadata["camera_trigger_time"],
            "camera_readout_done_time": metadata["camera_readout_done_time"],
            "frame_pose": wod_rig["frame_pose"],
            "box_3d": box_3d.astype(np.float32),
        })
    return rows
