"""One whole synthetic sensor frame seen through a rig (hum3dil_tf.rigs; the Waymo rig by
default): one camera's image, a whole sweep of every LiDAR of the rig and several pedestrians
with their 3D boxes and true keypoints, for `predict.py --demo` and as "own frames" with labels.

The pedestrians are placed, posed and boxed as `generator.make_example` does, the scene is
`scene.sample_scene` around all of them (without an occluder), the image is the whole camera
image (the rig's first camera unless one is named; the Waymo rig's FRONT) ray cast by
`render.render_crop` and the LiDAR points are `lidar.sweep` of each of the rig's LiDARs, merged.
The camera is taken as a global-shutter camera on a stationary vehicle (identity poses, zero
velocity), so the image and the sweeps see the same instant.

Frames: the points, boxes and keypoints are in the rig's reference LiDAR's own frame (the
Waymo rig's TOP; its extrinsic takes them to the rig frame), z up (within the LiDAR's tilt).
The calibration is OpenCV's form and pixel convention (hum3dil_tf.frames.calibration, converted
from the rig's WOD camera): the centre of pixel (column i, row j) is at u = i, v = j.
"""

import dataclasses
import os

import numpy as np
from PIL import Image

from hum3dil_tf import geometry_np, keypoints, rigs
from hum3dil_tf.atomic_file import atomic_write
from hum3dil_tf.data.own import coco
from hum3dil_tf.data.synthetic import annotation, body, camera_rays, generator, lidar, render, scene
from hum3dil_tf.frames import boxes as boxes_lib, calibration as calibration_lib, points
from hum3dil_tf.json_file import write_json

# Distances of the pedestrians from the reference LiDAR (m): from where a standing person's
# feet enter the bottom of the image (_FEET_MARGIN_M beyond the ground point of the bottom
# image row's centre; the Waymo rig's FRONT camera, 2.1 m up: about 7.5 m) to _FAR_M or the
# LiDAR's range less _RANGE_MARGIN_M, at least _MIN_SPAN_M more.
_NEAREST_M = 2.0
_FEET_MARGIN_M = 0.8
_FAR_M = 25.0
_RANGE_MARGIN_M = 5.0
_MIN_SPAN_M = 5.0
_LATERAL_FRACTION = 0.85  # of the half field of view
_MAX_IMAGE_SIDE_PX = 960  # the default image scale brings the long side to at most this
_BOX_GAP_M = 0.5  # between the footprints of two pedestrians' boxes
_MIN_IN_IMAGE = 0.9  # of a person's outline points inside the image


@dataclasses.dataclass(frozen=True, eq=False)
class SyntheticFrame:
    """One sensor frame.

    image: uint8 [H, W, 3], the whole camera image.
    points: float32 [N, 4], the sweeps of the rig's LiDARs: x, y, z (m, reference LiDAR frame)
      and intensity (the surface's reflectance x cos incidence, 0..1).
    calibration: frames.calibration.Calibration, reference LiDAR frame -> OpenCV camera frame.
    boxes: list of frames.boxes.Box3D (reference LiDAR frame), ids "ped-0", "ped-1", ...
    keypoints_3d: float64 [P, 14, 3], the true joints (laser order, reference LiDAR frame, m).
    keypoints_3d_visibility: int64 [P, 14], keypoints.VISIBLE or OCCLUDED as seen by the
      reference LiDAR (the dataset's 3D visibility).
    keypoints_2d: float64 [P, 14, 2], the joints in the image (camera order, OpenCV px), with
      annotation error when make_frame's label_noise > 0.
    keypoints_2d_visibility: int64 [P, 14], VISIBLE or OCCLUDED as seen by the camera,
      NOT_LABELLED outside the image (and dropped by annotation error).
    boxes_2d: float64 [P, 4], each person's outline in the image (x_min, y_min, x_max, y_max;
      OpenCV px, clipped to the image), as a 2D detector boxes it.
    """

    image: np.ndarray
    points: np.ndarray
    calibration: calibration_lib.Calibration
    boxes: list
    keypoints_3d: np.ndarray
    keypoints_3d_visibility: np.ndarray
    keypoints_2d: np.ndarray
    keypoints_2d_visibility: np.ndarray
    boxes_2d: np.ndarray


def still_camera(cam, image_scale):
    """A rigs.RigCamera as a global-shutter camera with its image scaled by image_scale:
    hum3dil_tf.camera's calibration dict (rig frame) and image metadata of a stationary
    vehicle at the frame time (NumPy float64)."""
    intrinsic = np.array(cam.intrinsic, np.float64)
    intrinsic[:4] *= image_scale  # f_u, f_v, c_u, c_v; the distortion is on normalized coords
    calib = {"intrinsic": intrinsic, "extrinsic": cam.extrinsic,
             "width": float(round(cam.width * image_scale)),
             "height": float(round(cam.height * image_scale)),
             "rolling_shutter_direction": calibration_lib.GLOBAL_SHUTTER}
    meta = {"pose": np.eye(4), "velocity": np.zeros(6), "pose_timestamp": 0.0, "shutter": 0.0,
            "camera_trigger_time": 0.0, "camera_readout_done_time": 0.0, "frame_pose": np.eye(4)}
    return calib, meta


def distance_band_m(calib, meta, lidar_):
    """(near, far) distances (m) of the frame's pedestrians from the reference RigLidar lidar_
    (module constants: feet in the image, within the LiDAR's range)."""
    origin, direction = camera_rays.pixel_rays(calib["width"] / 2, calib["height"], calib, meta)
    near = _NEAREST_M
    if direction[2] < 0:  # the bottom row's centre looks down: its ground point
        ground = origin - origin[2] / direction[2] * direction
        near = max(near, np.hypot(*(ground[:2] - lidar_.extrinsic[:2, 3])) + _FEET_MARGIN_M)
    return near, max(min(_FAR_M, lidar_.max_range_m - _RANGE_MARGIN_M), near + _MIN_SPAN_M)


def _place_people(rng, num_pedestrians, calib, cal, laser_extrinsic, ground_z, band_m):
    """num_pedestrians posed people standing on the ground (z = ground_z) in view of the camera
    (calib: still_camera's dict; cal: its Calibration from the reference LiDAR frame) at
    distances band_m (near, far) from the LiDAR, their boxes' footprints apart, each mostly
    inside the image: (people [P] body.Body, boxes [P, 7]), in the rig frame."""
    f_u, c_u, width = calib["intrinsic"][0], calib["intrinsic"][2], calib["width"]
    height = calib["height"]
    half_fov = np.arctan(max(c_u, width - c_u) / f_u)
    axis = calib["extrinsic"][:3, 0]
    camera_yaw = np.arctan2(axis[1], axis[0])
    camera_centre = calib["extrinsic"][:3, 3]
    laser_xy = laser_extrinsic[:2, 3]
    laser_from_vehicle = geometry_np.rigid_inverse(laser_extrinsic)
    near_m, far_m = band_m
    people, boxes = [], []
    # One distance band each, in random order, so that the people stand at different depths.
    for band in rng.permutation(num_pedestrians):
        posed = body.build_body(body.sample_subject(rng), body.sample_pose(rng),
                                scene.prop_material(rng))
        for _ in range(generator._PLACEMENT_TRIES):
            distance = near_m + (far_m - near_m) * (band + rng.uniform()) / num_pedestrians
            yaw = camera_yaw + rng.uniform(-1, 1) * _LATERAL_FRACTION * half_fov
            position = np.array([*(laser_xy + distance * np.array([np.cos(yaw), np.sin(yaw)])),
                                 ground_z])
            heading = rng.uniform(-np.pi, np.pi)
            box = generator._box_3d(posed, heading, position)
            radius = np.hypot(box[3], box[4]) / 2
            if any(np.hypot(*(box[:2] - other[:2])) < radius + np.hypot(other[3], other[4]) / 2
                   + _BOX_GAP_M for other in boxes):
                continue
            person = body.placed(posed, heading, position)
            outline = np.concatenate([generator._silhouette_points(person.solids(),
                                                                   camera_centre),
                                      person.camera_keypoints()])
            uv, depth = calibration_lib.project_opencv(
                geometry_np.transformed(outline, laser_from_vehicle), cal)
            inside = ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0)
                      & (uv[:, 1] < height))
            if inside.mean() >= _MIN_IN_IMAGE:
                people.append(person)
                boxes.append(box)
                break
        else:
            raise RuntimeError(f"no place for pedestrian {len(people)} of {num_pedestrians} in "
                               f"{generator._PLACEMENT_TRIES} tries: ask for fewer")
    return people, np.array(boxes)


def _keypoint_labels(rng, world, person, laser_origin, calib, meta, label_noise):
    """(camera keypoints [14, 2] in OpenCV px, their visibility [14], laser keypoint
    visibility [14], the outline's 2D box [4] in OpenCV px) of a person, by the generator's
    depth tests; the 2D with the generator's annotation error times label_noise (its 3D and
    box error unused)."""
    width, height = calib["width"], calib["height"]
    outline_uv, _, outline_valid = generator._projector()(
        generator._silhouette_points(person.solids(), calib["extrinsic"][:3, 3]), calib, meta)
    outline_uv = outline_uv[outline_valid]
    box_2d = np.clip(np.concatenate([outline_uv.min(0), outline_uv.max(0)]), 0,
                     [width, height, width, height]) - calibration_lib.WOD_FROM_OPENCV_PX
    uv, depth, valid = generator._projector()(person.camera_keypoints(), calib, meta)
    vis_2d, vis_3d = generator._keypoint_visibility(world, person, laser_origin, uv, depth,
                                                    calib, meta)
    in_image = generator._in_image(uv, valid, width, height)
    vis_2d = np.where(in_image, vis_2d, keypoints.NOT_LABELLED)
    exact = annotation.Labels(np.zeros(7), person.laser_keypoints(), uv, vis_2d)
    noisy = annotation.annotate(rng, exact, box_2d, label_noise)
    return (noisy.keypoints_2d_px - calibration_lib.WOD_FROM_OPENCV_PX, noisy.visibility_2d,
            vis_3d, box_2d)


def _box_in_frame(box_vehicle, frame_from_vehicle, box_id):
    """A vehicle-frame box [7] as a Box3D in another frame (its heading turned about z)."""
    forward = frame_from_vehicle[:3, :3] @ geometry_np.rotation_z(box_vehicle[6])[:, 0]
    return boxes_lib.Box3D(geometry_np.transformed(box_vehicle[:3], frame_from_vehicle),
                           box_vehicle[3:6],
                           float(np.arctan2(forward[1], forward[0])), box_id)


def make_frame(seed, num_pedestrians=5, image_scale=None, rig=None, camera=None,
               label_noise=0.0):
    """One frame (SyntheticFrame), deterministic for seed: num_pedestrians people in view of
    the camera (a name of the rig's cameras; None: its first) at distance_band_m from the
    rig's reference LiDAR, the image rendered at image_scale of the camera's size (None: at
    most _MAX_IMAGE_SIDE_PX on its long side; the Waymo FRONT's 1920 x 1280 at 0.5), a whole
    sweep of every LiDAR. rig: a rigs.Rig (None: the Waymo rig). label_noise scales the
    annotation error of keypoints_2d (0: exact)."""
    if num_pedestrians < 1:
        raise ValueError(f"num_pedestrians: expected >= 1, got {num_pedestrians}")
    rig = rig or rigs.read_rig("waymo")
    cam = rig.camera(camera) if camera else next(iter(rig.cameras.values()))
    if image_scale is None:
        image_scale = min(1.0, _MAX_IMAGE_SIDE_PX / max(cam.width, cam.height))
    if image_scale <= 0:
        raise ValueError(f"image_scale: expected > 0, got {image_scale}")
    rng = np.random.default_rng([seed, 2])  # generator's streams are [seed, 0 or 1, ...]
    calib, meta = still_camera(cam, image_scale)
    laser = rig.reference
    laser_from_rig = geometry_np.rigid_inverse(laser.extrinsic)
    wod_camera = dict(calib, extrinsic=laser_from_rig @ calib["extrinsic"])
    cal = calibration_lib.calibration_from_dict(wod_camera)  # reference LiDAR -> OpenCV camera
    ground_z = rng.normal(0.0, 0.05)
    people, boxes_rig = _place_people(rng, num_pedestrians, calib, cal, laser.extrinsic,
                                      ground_z, distance_band_m(calib, meta, laser))
    laser_origin = laser.extrinsic[:3, 3]
    world = scene.sample_scene(rng, people, [calib["extrinsic"][:3, 3], laser_origin], ground_z,
                               occluder_prob=0.0, ego_discs_m=rig.ego_discs_m)
    size_px = (int(calib["width"]), int(calib["height"]))
    image = render.render_crop(world, calib, meta, (0, 0, *size_px), size_px, rng)
    sweeps = [lidar.sweep(world.solids, each, rng) for each in rig.lidars.values()]
    points_rig = np.concatenate([points for points, _ in sweeps])
    intensity = np.concatenate([values for _, values in sweeps])
    labels = [_keypoint_labels(np.random.default_rng([seed, 3, index]), world, person,
                               laser_origin, calib, meta, label_noise)
              for index, person in enumerate(people)]
    return SyntheticFrame(
        image=image,
        points=np.concatenate([geometry_np.transformed(points_rig, laser_from_rig),
                               intensity[:, None]], axis=1).astype(np.float32),
        calibration=cal,
        boxes=[_box_in_frame(box, laser_from_rig, f"ped-{i}")
               for i, box in enumerate(boxes_rig)],
        keypoints_3d=np.stack([geometry_np.transformed(p.laser_keypoints(), laser_from_rig)
                               for p in people]),
        keypoints_3d_visibility=np.stack([label[2] for label in labels]).astype(np.int64),
        keypoints_2d=np.stack([label[0] for label in labels]),
        keypoints_2d_visibility=np.stack([label[1] for label in labels]).astype(np.int64),
        boxes_2d=np.stack([label[3] for label in labels]))


def write_frame(out_dir, frame):
    """Writes frame into out_dir (made if missing) in the files predict.py reads: image.png,
    points.npy (float64 [N, 4]), points.bin (KITTI float32 x, y, z, intensity),
    calibration.json (OpenCV form), boxes.json and labels.json (by box id: keypoints_3d
    [14][3] (m, the points' frame), visibility [14], joint_names [14], laser order).
    Returns the paths by name: image, points_npy, points_bin, calibration, boxes, labels."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {name: os.path.join(out_dir, file) for name, file in (
        ("image", "image.png"), ("points_npy", "points.npy"), ("points_bin", "points.bin"),
        ("calibration", "calibration.json"), ("boxes", "boxes.json"),
        ("labels", "labels.json"))}
    atomic_write(paths["image"], Image.fromarray(frame.image).save)
    points.write_points(paths["points_npy"], frame.points)
    points.write_points(paths["points_bin"], frame.points)
    calibration_lib.write_calibration(paths["calibration"], frame.calibration)
    boxes_lib.write_boxes(paths["boxes"], frame.boxes)
    write_json(paths["labels"], {
        box.id: {"keypoints_3d": joints.tolist(), "visibility": visibility.tolist(),
                 "joint_names": list(keypoints.LASER_NAMES)}
        for box, joints, visibility in zip(frame.boxes, frame.keypoints_3d,
                                           frame.keypoints_3d_visibility)})
    return paths


def write_own_frame(out_dir, frame, form="coco", with_3d=False, sequence=None):
    """Writes frame into out_dir (made if missing) as one of one's own frames for
    `python -m hum3dil_tf.data.own`: image.png, points.bin, calibration.json, boxes.json,
    keypoints_2d.json (COCO 17 keypoints; form "coco": as a 2D pose detector writes them, with
    each person's boxes_2d and no box id; "ids": by box id), keypoints_3d.json with with_3d,
    and frame.json {"sequence"} when sequence is given. Returns the folder."""
    os.makedirs(out_dir, exist_ok=True)
    atomic_write(os.path.join(out_dir, "image.png"), Image.fromarray(frame.image).save)
    points.write_points(os.path.join(out_dir, "points.bin"), frame.points)
    calibration_lib.write_calibration(os.path.join(out_dir, "calibration.json"),
                                      frame.calibration)
    boxes_lib.write_boxes(os.path.join(out_dir, "boxes.json"), frame.boxes)
    people = []
    for box, uv, visibility, box_2d in zip(frame.boxes, frame.keypoints_2d,
                                           frame.keypoints_2d_visibility, frame.boxes_2d):
        person = {"keypoints": coco.coco_keypoints_from_camera(
            uv + calibration_lib.WOD_FROM_OPENCV_PX, visibility)}
        if form == "ids":
            person["id"] = box.id
        else:
            person["bbox"] = [*box_2d[:2], *(box_2d[2:] - box_2d[:2])]
        people.append(person)
    coco.write_keypoints_2d(os.path.join(out_dir, "keypoints_2d.json"), people, form)
    if with_3d:
        write_json(os.path.join(out_dir, "keypoints_3d.json"), [
            {"id": box.id, "keypoints": joints.tolist(), "visibility": visibility.tolist()}
            for box, joints, visibility in zip(frame.boxes, frame.keypoints_3d,
                                               frame.keypoints_3d_visibility)])
    if sequence is not None:
        write_json(os.path.join(out_dir, "frame.json"), {"sequence": sequence})
    return out_dir
