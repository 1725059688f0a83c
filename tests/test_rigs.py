"""Rig files (hum3dil_tf.rigs) and the synthetic generator rendering through them."""

import copy
import dataclasses
import hashlib
import json

import numpy as np
import pytest

from hum3dil_tf import camera, geometry_np, keypoints, rig as wod_rig, rigs
from hum3dil_tf.data import schema
from hum3dil_tf.data.synthetic import frame as frame_lib, generator, lidar
from hum3dil_tf.frames import calibration as calibration_lib

# sha256 of the serialized examples of generator.plan(24, seed) with the default config (the
# Waymo rig), recorded before rigs existed (commit 5da12d8): the default stays byte-identical.
DEFAULT_DIGESTS = {0: "25d0f640ecf299bf79742001f443e7d4402d3c3b31ab73fbfa5bee65da38e487",
                   7: "9f6ea8c7b9169658e4f3952226c83a6401d7f95bee3095fb385ded41dde078e4"}
R_OPENCV_FROM_RIG = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _opencv_transform(centre_m, pitch_deg=0.0):
    """T_camera_from_rig [4, 4] of a camera at centre_m (rig frame) looking along x, pitched
    up by pitch_deg."""
    c, s = np.cos(np.deg2rad(pitch_deg)), np.sin(np.deg2rad(pitch_deg))
    rotation = np.array([[1, 0, 0], [0, c, s], [0, -s, c]]) @ R_OPENCV_FROM_RIG
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = -rotation @ np.asarray(centre_m, np.float64)
    return transform


def _lidar_transform(centre_m):
    transform = np.eye(4)
    transform[:3, 3] = -np.asarray(centre_m, np.float64)
    return transform.tolist()


# A tall truck: a narrow, distorted camera 2.8 m up and pitched down, and two LiDARs.
TRUCK = {
    "cameras": {
        "narrow": {"camera_matrix": [[1400.0, 0.0, 511.5], [0.0, 1400.0, 383.5],
                                     [0.0, 0.0, 1.0]],
                   "dist_coeffs": [-0.05, 0.01, 0.0005, -0.0003], "image_size": [1024, 768],
                   "T_camera_from_rig": _opencv_transform([1.8, 0.1, 2.8], -6.0).tolist(),
                   "rolling_shutter": {"direction": "top_to_bottom", "readout_s": 0.02},
                   "weight": 3},
        "side": {"camera_matrix": [[700.0, 0.0, 400.0], [0.0, 700.0, 300.0], [0.0, 0.0, 1.0]],
                 "image_size": [800, 600],
                 "T_camera_from_rig": (_opencv_transform([1.0, 0.0, 2.5]) @ np.array(
                     [[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0]]).T).tolist()},
    },
    "lidars": {
        "roof": {"T_lidar_from_rig": _lidar_transform([1.5, 0.0, 3.2]), "beams": 32,
                 "inclination_min_deg": -25.0, "inclination_max_deg": 5.0,
                 "azimuth_steps": 1024, "max_range_m": 40.0},
        "bumper": {"T_lidar_from_rig": _lidar_transform([3.5, 0.0, 0.6]),
                   "beam_inclinations_deg": [-10.0, -5.0, -2.0, 0.0, 2.0, 5.0],
                   "azimuth_steps": 720, "max_range_m": 30.0, "azimuth_fov_deg": 120.0,
                   "range_noise_m": 0.0, "dropout": 0.0, "min_range_m": 1.0},
    },
    "reference_lidar": "roof",
    "ego_keep_out_m": {"x": [-4.0, 4.0], "y": [-1.3, 1.3]},
}


@pytest.fixture(scope="module")
def truck_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "truck.json"
    path.write_text(json.dumps(TRUCK))
    return str(path)


def _digest(seed, config):
    digest = hashlib.sha256()
    for serialized in generator.serialized_examples(generator.plan(24, seed, config), seed,
                                                    config, workers=1):
        digest.update(serialized)
    return digest.hexdigest()


def test_the_default_generator_output_is_byte_identical_to_before_rigs():
    config = generator.SyntheticConfig()
    assert config.rig == "waymo"
    for seed, expected in DEFAULT_DIGESTS.items():
        assert _digest(seed, config) == expected, seed


def test_the_waymo_rig_is_the_real_calibration_bit_for_bit():
    rig, wod = rigs.read_rig("waymo"), wod_rig.load_rig()
    front_time = wod["cameras"]["FRONT"]["example_image_metadata"]["pose_timestamp"]
    assert list(rig.cameras) == list(wod["cameras"])
    for name, cam in rig.cameras.items():
        real = wod["cameras"][name]
        np.testing.assert_array_equal(cam.intrinsic, real["intrinsic"])
        np.testing.assert_array_equal(cam.extrinsic, real["extrinsic"])
        assert (cam.width, cam.height, cam.rolling_shutter_direction) == (
            real["width"], real["height"], real["rolling_shutter_direction"])
        assert cam.camera_id == wod_rig.CAMERA_IDS[name]
        meta = real["example_image_metadata"]
        assert cam.timing["shutter"] == meta["shutter"]
        for key in ("pose_timestamp", "camera_trigger_time", "camera_readout_done_time"):
            assert cam.timing[key] == meta[key] - front_time, key
    assert [c.weight for c in rig.cameras.values()] == [0.3, 0.2, 0.2, 0.15, 0.15]
    assert rig.reference_lidar == "TOP"
    top = rig.lidars["TOP"]
    np.testing.assert_array_equal(top.beam_inclinations_rad,
                                  wod["lasers"]["TOP"]["beam_inclinations"])
    assert (top.azimuth_steps, top.max_range_m, top.azimuth_half_window_rad) == (2650, 75.0,
                                                                                 np.pi)
    for name in ("FRONT", "REAR", "SIDE_LEFT", "SIDE_RIGHT"):
        laser = rig.lidars[name]
        np.testing.assert_array_equal(laser.extrinsic, wod["lasers"][name]["extrinsic"])
        assert len(laser.beam_inclinations_rad) == 200 and laser.max_range_m == 20.0
        assert laser.azimuth_half_window_rad == np.pi / 2


def test_the_kitti_and_nuscenes_rigs_have_their_cars_geometry():
    kitti, nuscenes = rigs.read_rig("kitti"), rigs.read_rig("nuscenes")
    for rig, size, beams, low, high, camera_z, lidar_z in (
            (kitti, (1242, 375), 64, -24.9, 2.0, 1.65, 1.73),
            (nuscenes, (1600, 900), 32, -30.0, 10.0, 1.51, 1.84)):
        (cam,), (laser,) = rig.cameras.values(), rig.lidars.values()
        assert (cam.width, cam.height) == size
        assert cam.extrinsic[2, 3] == pytest.approx(camera_z)
        assert laser.extrinsic[2, 3] == pytest.approx(lidar_z)
        spacing = (high - low) / beams
        np.testing.assert_allclose(np.rad2deg(laser.beam_inclinations_rad),
                                   low + spacing * (np.arange(beams) + 0.5))
        # The optical axis looks along the rig's x, level.
        np.testing.assert_allclose(cam.extrinsic[:3, 0], [1, 0, 0], atol=1e-9)


def test_an_opencv_camera_projects_in_the_generator_as_predict_projects_it(truck_file):
    """The rig camera (WOD's terms, for hum3dil_tf.camera) and the same file's OpenCV camera
    (frames.calibration, as predict.py reads it) give the same pixels, 0.5 px apart."""
    cam = rigs.read_rig(truck_file).camera("narrow")
    values = TRUCK["cameras"]["narrow"]
    cal = calibration_lib.Calibration(values["camera_matrix"], values["dist_coeffs"],
                                      values["image_size"], values["T_camera_from_rig"])
    rng = np.random.default_rng(0)
    points_rig = np.stack([rng.uniform(6, 30, 40), rng.uniform(-3, 3, 40),
                           rng.uniform(0, 2, 40)], -1)
    uv, depth, valid = camera.project_points(points_rig, dict(cam.calibration(),
                                             rolling_shutter_direction=5))
    uv_cv, depth_cv = calibration_lib.project_opencv(points_rig, cal)
    assert valid.numpy().all()
    np.testing.assert_allclose(uv.numpy(), uv_cv + 0.5, atol=1e-6)
    np.testing.assert_allclose(depth.numpy(), depth_cv, rtol=1e-9)


def test_a_rig_of_two_cameras_and_two_lidars_is_read_with_its_fields(truck_file):
    rig = rigs.read_rig(truck_file)
    assert list(rig.cameras) == ["narrow", "side"] and list(rig.lidars) == ["roof", "bumper"]
    narrow, side = rig.cameras.values()
    assert (narrow.weight, side.weight) == (3.0, 1.0)
    assert (narrow.camera_id, side.camera_id) == (1, 2)
    assert narrow.rolling_shutter_direction == 1 and side.rolling_shutter_direction == 5
    readout = (narrow.timing["camera_readout_done_time"] - narrow.timing["camera_trigger_time"]
               - narrow.timing["shutter"])
    assert readout == pytest.approx(0.02)
    np.testing.assert_allclose(narrow.extrinsic[:3, 3], [1.8, 0.1, 2.8], atol=1e-12)
    # The side camera looks to the left (+y).
    np.testing.assert_allclose(side.extrinsic[:3, 0], [0, 1, 0], atol=1e-12)
    bumper = rig.lidars["bumper"]
    np.testing.assert_allclose(np.rad2deg(bumper.beam_inclinations_rad),
                               [-10, -5, -2, 0, 2, 5])
    assert bumper.azimuth_half_window_rad == pytest.approx(np.deg2rad(60))
    assert (bumper.min_range_m, bumper.dropout, bumper.range_noise_m) == (1.0, 0.0, 0.0)
    assert rig.reference_lidar == "roof" and rig.ego_keep_out_m == (-4.0, 4.0, -1.3, 1.3)


def test_examples_through_a_rig_record_its_camera_and_keep_their_geometry(truck_file):
    config = dataclasses.replace(generator.SyntheticConfig(), rig=truck_file, label_noise=0.0)
    rig = rigs.read_rig(truck_file)
    seen = set()
    for spec in generator.plan(24, 5, config):
        example = generator.make_example(spec, 5, config)
        name = example["id"].split("/")[-1]
        cam = rig.camera(name)
        seen.add(name)
        assert example["camera/name"] == cam.camera_id
        np.testing.assert_array_equal(example["camera/intrinsic"], cam.intrinsic)
        np.testing.assert_array_equal(example["camera/extrinsic"], cam.extrinsic.reshape(-1))
        assert (example["camera/width"], example["camera/height"]) == (cam.width, cam.height)
        assert example["camera/rolling_shutter_direction"] == cam.rolling_shutter_direction
        schema.validate(example)
        box = example["box/3d"]
        assert not (-4.0 < box[0] < 4.0 and -1.3 < box[1] < 1.3)  # off the truck
        distance = np.hypot(*(box[:2] - rig.reference.extrinsic[:2, 3]))
        assert 2.0 - 0.5 <= distance <= 40.0 + 0.5  # the roof LiDAR's range caps 45 m
        points = example["lidar/points"].reshape(-1, 3)
        assert geometry_np.inside_box(points, box, config.box_margin_m).all()
        if spec.has_2d:  # the 2D labels are the 3D body projected through the rig camera
            visible = example["keypoints/2d_visibility"] > 0
            uv = example["keypoints/2d"].reshape(14, 2)[visible]
            assert np.all((uv >= 0) & (uv <= [cam.width, cam.height]))
    assert seen == {"narrow", "side"}


def test_a_forced_camera_changes_nothing_else(truck_file):
    drawn = dataclasses.replace(generator.SyntheticConfig(), rig=truck_file)
    forced = dataclasses.replace(drawn, camera="side")
    rig = rigs.read_rig(truck_file)
    names = []
    for spec in generator.plan(8, 2, drawn):
        a = generator.make_example(spec, 2, drawn, rig)
        b = generator.make_example(spec, 2, forced, rig)
        assert b["id"].endswith("/side")
        names.append(a["id"].split("/")[-1])
        if a["id"] == b["id"]:
            assert schema.encode_example(a) == schema.encode_example(b)
    assert "narrow" in names


def test_every_lidar_of_a_rig_scans_within_its_window_and_range(truck_file):
    """The bumper LiDAR (120 deg ahead, 1-30 m) adds points of a person ahead of the truck,
    none of one behind it; the roof LiDAR sees both."""
    rig = rigs.read_rig(truck_file)
    from hum3dil_tf.data.synthetic import body, materials, raycast

    posed = body.build_body(body.sample_subject(np.random.default_rng(0)),
                            body.Pose("standing", angles={}))
    ground = raycast.GroundPlane(0.0, materials.Material("plain", np.ones((1, 3)),
                                                         np.zeros((1, 4))))
    counts = {}
    for where, x in (("ahead", 12.0), ("behind", -12.0)):
        box = generator._box_3d(posed, 0.0, np.array([x, 0.0, 0.0]))
        solids = body.placed(posed, 0.0, [x, 0.0, 0.0]).solids() + [ground]
        counts[where] = {name: len(lidar.scan(solids, [laser], box, [0], 0.15))
                         for name, laser in rig.lidars.items()}
    assert counts["ahead"]["bumper"] > 0 and counts["behind"]["bumper"] == 0
    assert counts["ahead"]["roof"] > 0 and counts["behind"]["roof"] > 0
    both = len(lidar.scan(solids, list(rig.lidars.values()), box, [0], 0.15))
    assert both == counts["behind"]["roof"]


def test_evenly_spaced_beams_are_the_centres_of_their_cells():
    values = copy.deepcopy(TRUCK)
    rig = rigs.rig_from_dict(values)
    np.testing.assert_allclose(np.rad2deg(rig.lidars["roof"].beam_inclinations_rad),
                               -25.0 + (np.arange(32) + 0.5) * 30.0 / 32)
    values["lidars"]["roof"] = {k: v for k, v in values["lidars"]["roof"].items()
                                if not k.startswith("inclination")}
    values["lidars"]["roof"].update(inclination_min_rad=-0.5, inclination_max_rad=0.1)
    np.testing.assert_allclose(rigs.rig_from_dict(values).lidars["roof"].beam_inclinations_rad,
                               -0.5 + (np.arange(32) + 0.5) * 0.6 / 32)


def test_a_short_lidar_brings_the_distance_range_within_its_reach():
    rig = rigs.read_rig("waymo")
    config = generator.SyntheticConfig()
    assert generator.distance_range_m(config, rig.reference) == (2.0, 14.5, 45.0)
    short = dataclasses.replace(rig.reference, max_range_m=23.5)
    low, mean, high = generator.distance_range_m(config, short)
    assert (low, high) == (2.0, 23.5) and mean == pytest.approx(2.0 + 12.5 * 0.5)


def test_a_frame_through_a_rig_shows_its_people_in_its_camera(truck_file):
    rig = rigs.read_rig(truck_file)
    frame = frame_lib.make_frame(3, num_pedestrians=2, image_scale=0.25, rig=rig,
                                 camera="narrow")
    assert frame.image.shape == (192, 256, 3)
    assert frame.calibration.image_size == (256, 192)
    # Points and boxes in the roof LiDAR's frame: the ground 3.2 m below it.
    assert np.median(frame.points[:, 2]) == pytest.approx(-3.2, abs=0.3)
    for joints, uv, visibility in zip(frame.keypoints_3d, frame.keypoints_2d,
                                      frame.keypoints_2d_visibility):
        # The first 13 joints are the same points in both orders; exact labels (no noise).
        labelled = visibility[:13] > 0
        assert labelled.sum() >= 10
        projected, _ = calibration_lib.project_opencv(joints[:13], frame.calibration)
        np.testing.assert_allclose(uv[:13][labelled], projected[labelled], atol=1e-6)
        assert visibility[13] in (keypoints.VISIBLE, keypoints.OCCLUDED)


BAD_FIELDS = [
    (lambda v: v["cameras"]["narrow"].update(T_camera_from_rig=np.diag([2.0, 1, 1, 1]).tolist()),
     "cameras.narrow: T_camera_from_rig: expected a 4x4 rigid transform"),
    (lambda v: v["cameras"]["narrow"].update(T_camera_from_rig=np.eye(3).tolist()),
     "cameras.narrow: T_camera_from_rig: expected a 4x4 rigid transform"),
    (lambda v: v["lidars"]["roof"].update(T_lidar_from_rig=np.diag([1.0, 1, -1, 1]).tolist()),
     "lidars.roof: T_lidar_from_rig: expected a 4x4 rigid transform"),
    (lambda v: v["cameras"]["narrow"].update(
        camera_matrix=[[1400.0, 2.0, 511.5], [0.0, 1400.0, 383.5], [0.0, 0.0, 1.0]]),
     "cameras.narrow: camera_matrix: expected a 3x3 matrix"),
    (lambda v: v["cameras"]["narrow"].update(
        camera_matrix=[[-1400.0, 0.0, 511.5], [0.0, 1400.0, 383.5], [0.0, 0.0, 1.0]]),
     "cameras.narrow: camera_matrix: expected fx, fy > 0"),
    (lambda v: v["cameras"]["narrow"].update(image_size=[1024.5, 768]),
     "cameras.narrow: image_size[0] (width): expected a positive integer"),
    (lambda v: v["cameras"]["narrow"].update(image_size=[1024]),
     "cameras.narrow: image_size: expected [width, height]"),
    (lambda v: v["lidars"]["roof"].update(beams=0),
     "lidars.roof: beams: expected an integer >= 1"),
    (lambda v: v["lidars"]["bumper"].update(beam_inclinations_deg=[]),
     "lidars.bumper: beam_inclinations_deg: expected a non-empty list"),
    (lambda v: v["lidars"]["bumper"].update(beam_inclinations_deg=[0.0, -5.0, 2.0]),
     "lidars.bumper: beam_inclinations_deg: expected inclinations sorted lowest first"),
    (lambda v: v["lidars"]["bumper"].update(beam_inclinations_deg=[-95.0, 0.0]),
     "lidars.bumper: beam_inclinations_deg: expected inclinations within -90..90 deg"),
    (lambda v: v["lidars"]["roof"].update(inclination_max_deg=-30.0),
     "lidars.roof: inclination_max_deg: expected more than inclination_min_deg"),
    (lambda v: v["cameras"]["narrow"].update(focal=3),
     "cameras.narrow: expected only the keys camera_matrix, dist_coeffs"),
    (lambda v: v.update(lens="wide"), "expected only the keys cameras, lidars"),
    (lambda v: v["lidars"]["roof"].update(colour=1), "lidars.roof: expected only the keys"),
    (lambda v: v["cameras"]["narrow"].update(rolling_shutter={"direction": "up"}),
     "cameras.narrow: rolling_shutter: direction: expected one of top_to_bottom"),
    (lambda v: v["cameras"]["narrow"].update(weight=0),
     "cameras.narrow: weight: expected a finite number > 0"),
    (lambda v: v.update(reference_lidar="mast"), "reference_lidar: expected one of roof, bumper"),
    (lambda v: v.update(lidars={}), "lidars: expected an object of at least one sensor"),
    (lambda v: v["lidars"]["roof"].pop("max_range_m"), "lidars.roof: max_range_m: expected a"),
]


@pytest.mark.parametrize("change, message", BAD_FIELDS)
def test_a_bad_rig_is_named_by_its_field(change, message):
    values = copy.deepcopy(TRUCK)
    change(values)
    with pytest.raises(rigs.RigFileError) as error:
        rigs.rig_from_dict(values, source="truck.json")
    assert str(error.value).startswith("truck.json: ")
    assert message in str(error.value), str(error.value)
    assert "\n" not in str(error.value)


def test_a_bad_rig_file_ends_the_generator_in_one_line_writing_nothing(tmp_path, capsys):
    from hum3dil_tf.data.synthetic.__main__ import main

    bad = tmp_path / "bad.json"
    bad.write_text("{cameras: 1}")
    unknown = tmp_path / "unknown.json"
    values = copy.deepcopy(TRUCK)
    values["lidars"]["roof"]["beams"] = 0
    unknown.write_text(json.dumps(values))
    for rig, expected in ((bad, f"{bad}: expected JSON (a rig file)"),
                          (unknown, "lidars.roof: beams: expected an integer >= 1"),
                          (tmp_path / "none.json", "expected a rig file or a shipped rig")):
        out = tmp_path / "data"
        with pytest.raises(SystemExit) as stopped:
            main(["--out", str(out), "--num", "4", "--rig", str(rig)])
        assert stopped.value.code == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(
            "python -m hum3dil_tf.data.synthetic: error: argument --rig: "), lines
        assert expected in lines[0]
        assert not out.exists()


def test_generated_own_frames_through_a_rig_are_written_as_frame_folders(tmp_path, capsys):
    from hum3dil_tf.data.synthetic import own_frames

    out = tmp_path / "frames"
    own_frames.main(["--rig", "kitti", "--out", str(out), "--num", "1", "--seed", "4",
                     "--pedestrians", "2", "--workers", "1", "--no-progress"])
    folder = out / "frame-00000"
    assert sorted(p.name for p in folder.iterdir()) == [
        "boxes.json", "calibration.json", "image.png", "keypoints_2d.json", "points.bin"]
    people = json.loads((folder / "keypoints_2d.json").read_text())
    assert len(people) == 2 and all(set(p) == {"keypoints", "bbox"} for p in people)
    cal = calibration_lib.read_calibration(str(folder / "calibration.json"))
    assert cal.image_size == (round(1242 * 960 / 1242), round(375 * 960 / 1242))
    assert capsys.readouterr().out.strip() == f"1 frames: {out}"
    with pytest.raises(SystemExit) as stopped:  # a folder that holds frames already
        own_frames.main(["--rig", "kitti", "--out", str(out), "--num", "1"])
    assert stopped.value.code == 2
    assert "is not empty" in capsys.readouterr().err


def test_predict_takes_a_rig_with_the_demo_only(capsys, tmp_path):
    import predict

    parser = predict.make_parser()
    for flag in ("--rig", "--camera"):
        with pytest.raises(SystemExit):
            predict.parse_args(parser, ["--data", str(tmp_path), "--out", "o", flag, "kitti"])
        assert f"argument {flag}: only with --demo" in capsys.readouterr().err
    args = predict.parse_args(parser, ["--demo", "--rig", "nuscenes", "--out", "o"])
    assert args.rig == "nuscenes"
