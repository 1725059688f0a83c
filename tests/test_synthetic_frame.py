"""The whole synthetic sensor frame of `predict.py --demo` (hum3dil_tf.data.synthetic.frame)."""

import copy
import dataclasses
import json

import numpy as np
import pytest
from PIL import Image

from hum3dil_tf import keypoints, rig as rig_lib, rigs
from hum3dil_tf.data.synthetic import camera_rays, frame as frame_lib, render
from hum3dil_tf.frames import boxes as boxes_lib, calibration as calibration_lib, points

SEED, PEDESTRIANS, SCALE = 7, 3, 0.25
HEAD_AND_ANKLES = [keypoints.LASER_NAMES.index(n)
                   for n in ("head_center", "left_ankle", "right_ankle")]
# A pixel "differs from the background" above this (sum over RGB of |difference|, 0..765); the
# background render differs from the frame's by its exposure alone, a few levels.
DIFFERENT = 10


@pytest.fixture(scope="module")
def made():
    """(the frame, its image rendered again without the pedestrians): render.render_crop is
    watched to get the frame's scene and the generator state it renders with."""
    seen = {}
    render_crop = render.render_crop

    def watched(world, calib, meta, crop, size_px, rng):
        seen.update(args=(world, calib, meta, crop, size_px), rng=copy.deepcopy(rng))
        return render_crop(world, calib, meta, crop, size_px, rng)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(render, "render_crop", watched)
        frame = frame_lib.make_frame(SEED, PEDESTRIANS, SCALE)
    world, calib, meta, crop, size_px = seen["args"]
    # The pedestrians moved 100 m under the ground: out of sight, and still casting no shadow.
    people = [solid.moved(np.eye(3), np.array([0.0, 0.0, -100.0]))
              for solid in world.solids[:world.num_person_solids]]
    empty = dataclasses.replace(world, solids=people + world.solids[world.num_person_solids:])
    return frame, render_crop(empty, calib, meta, crop, size_px, seen["rng"])


@pytest.fixture(scope="module")
def frame(made):
    return made[0]


@pytest.fixture(scope="module")
def written(frame, tmp_path_factory):
    return frame_lib.write_frame(tmp_path_factory.mktemp("frame"), frame)


def _in_box(xyz, box):
    """bool [N]: points [N, 3] inside box, tested in the box frame (own code, not frames')."""
    c, s = np.cos(box.heading), np.sin(box.heading)
    offset = xyz[:, :3] - box.center
    local = np.stack([c * offset[:, 0] + s * offset[:, 1], -s * offset[:, 0] + c * offset[:, 1],
                      offset[:, 2]], -1)
    return np.all(np.abs(local) <= box.size / 2, axis=-1)


def _project(xyz, calibration_json):
    """Pixels [N, 2] of points [N, 3] through a calibration.json (own pinhole + distortion)."""
    transform = np.array(calibration_json["T_camera_from_points"])
    camera = xyz @ transform[:3, :3].T + transform[:3, 3]
    assert np.all(camera[:, 2] > 0)
    x, y = camera[:, 0] / camera[:, 2], camera[:, 1] / camera[:, 2]
    k1, k2, p1, p2, k3 = calibration_json["dist_coeffs"]
    r2 = x**2 + y**2
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x**2)
    yd = y * radial + p1 * (r2 + 2 * y**2) + 2 * p2 * x * y
    (fx, _, cx), (_, fy, cy), _ = calibration_json["camera_matrix"]
    return np.stack([fx * xd + cx, fy * yd + cy], -1)


def test_the_frame_has_its_shapes(frame):
    assert frame.image.shape == (320, 480, 3) and frame.image.dtype == np.uint8
    assert frame.points.ndim == 2 and frame.points.shape[1] == 4
    assert frame.points.dtype == np.float32 and len(frame.points) > 10_000
    assert [box.id for box in frame.boxes] == ["ped-0", "ped-1", "ped-2"]
    assert frame.keypoints_3d.shape == (3, 14, 3)
    assert frame.keypoints_3d_visibility.shape == (3, 14)
    assert set(np.unique(frame.keypoints_3d_visibility)) <= {keypoints.OCCLUDED,
                                                             keypoints.VISIBLE}
    assert frame.calibration.image_size == (480, 320)


def test_the_frame_is_deterministic_for_a_seed(frame, written, tmp_path):
    again = frame_lib.make_frame(SEED, PEDESTRIANS, SCALE)
    for name in ("image", "points", "keypoints_3d", "keypoints_3d_visibility"):
        np.testing.assert_array_equal(getattr(again, name), getattr(frame, name))
    paths = frame_lib.write_frame(tmp_path, again)
    for name, path in paths.items():
        with open(path, "rb") as a, open(written[name], "rb") as b:
            assert a.read() == b.read(), name
    other = frame_lib.make_frame(SEED + 1, PEDESTRIANS, SCALE)
    assert not np.array_equal(other.keypoints_3d, frame.keypoints_3d)


def test_boxes_hold_their_keypoints_and_lidar_points_and_stand_apart(frame):
    for box, joints in zip(frame.boxes, frame.keypoints_3d):
        assert _in_box(joints, box).all(), box.id
        assert _in_box(frame.points, box).sum() >= 20, box.id
    centres = np.array([box.center for box in frame.boxes])
    distance = np.linalg.norm(centres[:, None, :2] - centres[None, :, :2], axis=-1)
    radii = np.array([np.hypot(*box.size[:2]) / 2 for box in frame.boxes])
    apart = distance > radii[:, None] + radii[None, :]
    assert apart[~np.eye(len(radii), dtype=bool)].all()


def test_pixel_rays_project_back_onto_their_pixels_through_the_calibration(frame):
    """The image's pixel (i, j) shows the scene along the rays of (i + 0.5, j + 0.5) in WOD's
    pixel coordinates, its centre, so a point anywhere on such a ray projects to (i, j), its
    centre in OpenCV's, through the frame's calibration."""
    rig = rig_lib.load_rig()
    calib, meta = frame_lib.still_camera(rigs.read_rig("waymo").camera("FRONT"), SCALE)
    u_px, v_px = np.meshgrid(np.linspace(0.5, 479.5, 9), np.linspace(0.5, 319.5, 7))
    origins, directions = camera_rays.pixel_rays(u_px.ravel(), v_px.ravel(), calib, meta)
    for depth_m in (2.0, 10.0, 60.0):
        vehicle = origins + depth_m * directions
        top = rig["lasers"]["TOP"]["extrinsic"]
        in_top = (vehicle - top[:3, 3]) @ top[:3, :3]
        uv, depth = calibration_lib.project_opencv(in_top, frame.calibration)
        np.testing.assert_allclose(uv, np.stack([u_px.ravel(), v_px.ravel()], -1) - 0.5,
                                   atol=1e-6)
        np.testing.assert_allclose(depth, depth_m, rtol=1e-9)


def test_heads_and_feet_are_drawn_where_the_calibration_projects_them(made, written):
    frame, background = made
    with open(written["calibration"], encoding="utf-8") as f:
        calibration_json = json.load(f)
    width, height = calibration_json["image_size"]
    differs = np.abs(frame.image.astype(int) - background.astype(int)).sum(-1) > DIFFERENT
    assert differs.mean() < 0.1  # the pedestrians and their shadows only
    hits = []
    for joints, visibility in zip(frame.keypoints_3d, frame.keypoints_3d_visibility):
        uv = _project(joints[HEAD_AND_ANKLES], calibration_json)
        assert np.all((uv >= 0) & (uv < [width, height]))
        u, v = np.floor(uv).astype(int).T
        visible = visibility[HEAD_AND_ANKLES] == keypoints.VISIBLE
        hits += list(differs[v, u][visible])
    assert len(hits) >= 6 and np.mean(hits) >= 0.8, hits


def test_the_points_are_in_the_top_lidar_frame(frame):
    rig = rig_lib.load_rig()
    top = rig["lasers"]["TOP"]["extrinsic"]
    vehicle = frame.points[:, :3] @ top[:3, :3].T + top[:3, 3]
    # Most returns are ground: at z ~ 0 in the vehicle frame, 2.18 m below the TOP LiDAR.
    assert abs(np.median(vehicle[:, 2])) < 0.2
    assert np.median(frame.points[:, 2]) < -2.0
    # The pedestrians stand in front of the vehicle, in view of the FRONT camera.
    centres = np.array([box.center for box in frame.boxes]) @ top[:3, :3].T + top[:3, 3]
    assert np.all(centres[:, 0] > 5) and np.all(np.abs(centres[:, 1]) < centres[:, 0])
    # The calibration composed with the TOP extrinsic is the FRONT camera's own.
    calib, _ = frame_lib.still_camera(rigs.read_rig("waymo").camera("FRONT"), SCALE)
    front = calibration_lib.calibration_from_dict(calib)
    np.testing.assert_allclose(frame.calibration.T_camera_from_points,
                               front.T_camera_from_points @ top, atol=1e-9)
    np.testing.assert_allclose(frame.calibration.camera_matrix, front.camera_matrix)


def test_the_files_read_back_to_the_frame(frame, written):
    np.testing.assert_array_equal(np.asarray(Image.open(written["image"])), frame.image)
    for name in ("points_npy", "points_bin"):
        np.testing.assert_array_equal(points.read_points(written[name]), frame.points)
    cal = calibration_lib.read_calibration(written["calibration"])
    for name in ("camera_matrix", "dist_coeffs", "T_camera_from_points"):
        np.testing.assert_allclose(getattr(cal, name), getattr(frame.calibration, name),
                                   atol=1e-12)
    assert cal.image_size == frame.calibration.image_size
    boxes = boxes_lib.read_boxes(written["boxes"])
    assert [box.id for box in boxes] == [box.id for box in frame.boxes]
    for read, box in zip(boxes, frame.boxes):
        np.testing.assert_array_equal(read.center, box.center)
        np.testing.assert_array_equal(read.size, box.size)
        assert read.heading == box.heading
    with open(written["labels"], encoding="utf-8") as f:
        labels = json.load(f)
    assert list(labels) == [box.id for box in frame.boxes]
    for label, joints, visibility in zip(labels.values(), frame.keypoints_3d,
                                         frame.keypoints_3d_visibility):
        np.testing.assert_array_equal(label["keypoints_3d"], joints)
        assert label["visibility"] == visibility.tolist()
        assert label["joint_names"] == list(keypoints.LASER_NAMES)


@pytest.mark.parametrize("form", ["coco", "ids"])
def test_a_frame_written_as_an_own_frame_reads_back_with_its_labels(frame, tmp_path, form):
    """write_own_frame's folder, read as the own-frame converter reads it: every person's
    COCO labels are the frame's 2D keypoints (WOD px = OpenCV px + 0.5; the forehead has no
    COCO joint), matched to their own box in the detector form; the 3D labels are exact."""
    from hum3dil_tf.data.own import folder as own_folder

    path = frame_lib.write_own_frame(str(tmp_path / "f"), frame, form=form, with_3d=True,
                                     sequence="drive-1")
    read = own_folder.read_frame(own_folder.frame_folder(path), min_iou=0.3)
    assert read.folder.sequence == "drive-1" and not read.unmatched_2d
    assert sorted(read.labels_2d) == sorted(box.id for box in frame.boxes)
    for box, uv, visibility in zip(frame.boxes, frame.keypoints_2d,
                                   frame.keypoints_2d_visibility):
        read_uv, read_visibility = read.labels_2d[box.id]
        np.testing.assert_array_equal(read_visibility[:13], visibility[:13])
        assert read_visibility[13] == keypoints.NOT_LABELLED
        labelled = visibility[:13] > 0
        np.testing.assert_allclose(read_uv[:13][labelled], uv[:13][labelled] + 0.5, atol=1e-9)
    for box, joints in zip(frame.boxes, frame.keypoints_3d):
        np.testing.assert_array_equal(read.labels_3d[box.id][0], joints)
