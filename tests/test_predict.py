"""predict: one's own frame (every point format, OpenCV's convention, the frame transform, bad
input), the dataset mode and the CLI, on a tiny untrained model."""

import json
import os

import numpy as np
import pytest
from conftest import tiny_model_config
from PIL import Image

import predict as predict_cli
from hum3dil_tf import geometry_np
from hum3dil_tf.frames.boxes import Box3D, write_boxes
from hum3dil_tf.frames.calibration import Calibration, write_calibration
from hum3dil_tf.frames.points import POINT_FORMATS, write_points
from hum3dil_tf.model import build_model
from hum3dil_tf.predict import ModelFileError, Predictor, modes

WIDTH, HEIGHT = 640, 480
K = np.array([[520.0, 0.0, 318.0], [0.0, 515.0, 243.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.06, 0.012, 0.0015, -0.001, 0.002])  # k1, k2, p1, p2, k3


def _ry(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# The camera in a LiDAR frame that is neither the vehicle's nor the camera's: turned 0.35 rad
# about z, pitched down 0.04 rad, 1.2 m up and off to the side.
CAMERA_YAW, CAMERA_POSITION = 0.35, np.array([0.5, -0.3, 1.2])
R_POINTS_FROM_WODCAM = geometry_np.rotation_z(CAMERA_YAW) @ _ry(0.04)
OPENCV_FROM_WOD = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _t_camera_from_points(g=None):
    """OpenCV camera <- points' frame, for points moved by g (4x4, default none) from the
    reference frame."""
    g = np.eye(4) if g is None else g
    points_from_camera = np.eye(4)
    points_from_camera[:3, :3] = R_POINTS_FROM_WODCAM @ OPENCV_FROM_WOD.T
    points_from_camera[:3, 3] = CAMERA_POSITION
    return np.linalg.inv(g @ points_from_camera)


def _ahead(distance_m, lateral_m, ground_z=-0.4):
    """A box centre distance_m along the camera's axis, lateral_m to its left, on the ground."""
    axis = geometry_np.rotation_z(CAMERA_YAW)[:, 0]
    left = geometry_np.rotation_z(CAMERA_YAW)[:, 1]
    centre = CAMERA_POSITION + distance_m * axis + lateral_m * left
    centre[2] = ground_z + 0.9
    return centre


def _box(box_id, centre, heading):
    return Box3D(center=centre, size=np.array([0.7, 0.6, 1.8]), heading=heading, id=box_id)


def _body_points(box, rng, count=180):
    """Points on a person-like column inside box (the points' frame)."""
    local = np.stack([rng.normal(0, 0.12, count), rng.normal(0, 0.15, count),
                      rng.uniform(-0.88, 0.88, count)], axis=-1)
    return geometry_np.box_to_vehicle(local, np.array([*box.center, *box.size, box.heading]))


def _frame(g=None):
    """(image, points [N, 4], Calibration, boxes) of a hand-made frame, everything moved by g
    (a rotation about z and a translation; default none) from the reference points' frame."""
    g = np.eye(4) if g is None else g
    rng = np.random.default_rng(5)
    image = rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    boxes = [_box("near", _ahead(7.0, 0.8), 0.6), _box("far", _ahead(13.0, -1.5), -2.0),
             _box("behind", _ahead(-4.0, 0.0), 0.0), _box("aside", _ahead(1.0, 9.0), 0.0),
             _box("empty", _ahead(10.0, 2.5), 1.0)]
    points = np.concatenate([_body_points(b, rng) for b in boxes[:4]]
                            + [rng.uniform(-20, 20, (300, 3)) * [1, 1, 0.02]])
    moved_points = points @ g[:3, :3].T + g[:3, 3]
    yaw = np.arctan2(g[1, 0], g[0, 0])
    moved_boxes = [Box3D(center=g[:3, :3] @ b.center + g[:3, 3], size=b.size,
                         heading=b.heading + yaw, id=b.id) for b in boxes]
    intensity = rng.uniform(0, 1, (len(points), 1))
    calibration = Calibration(camera_matrix=K, dist_coeffs=DIST, image_size=(WIDTH, HEIGHT),
                              T_camera_from_points=_t_camera_from_points(g))
    return image, np.concatenate([moved_points, intensity], axis=1), calibration, moved_boxes


def _independent_projection(points, t_camera_from_points):
    """OpenCV's pinhole + k1, k2, p1, p2, k3 model, written apart from hum3dil_tf.frames: the
    camera position and axes taken out of the inverse transform, the radial factor as a
    polynomial in r², the tangential term as a matrix product."""
    points_from_camera = np.linalg.inv(t_camera_from_points)
    axes, origin = points_from_camera[:3, :3], points_from_camera[:3, 3]
    camera = (points - origin) @ axes  # rows: coordinates along the camera's axes
    x, y = camera[:, 0] / camera[:, 2], camera[:, 1] / camera[:, 2]
    k1, k2, p1, p2, k3 = DIST
    r2 = x * x + y * y
    radial = np.polyval([k3, k2, k1, 1.0], r2)
    tangential = np.stack([np.stack([2 * x * y, r2 + 2 * x * x]),
                           np.stack([r2 + 2 * y * y, 2 * x * y])]).transpose(2, 0, 1) @ [p1, p2]
    distorted = np.stack([x, y], -1) * radial[:, None] + tangential
    return distorted * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


@pytest.fixture(scope="module")
def keras_file(tmp_path_factory):
    model = build_model(tiny_model_config())
    path = str(tmp_path_factory.mktemp("model") / "tiny.keras")
    model.save(path)
    return path


@pytest.fixture(scope="module")
def predictor(keras_file):
    return Predictor(keras_file)


@pytest.fixture(scope="module")
def predictions(predictor):
    image, points, calibration, boxes = _frame()
    return {p.id: p for p in predictor.predict_frame(image, points, calibration, boxes)}


def test_keypoints_2d_are_opencvs_projection_of_keypoints_3d(predictions):
    for box_id in ("near", "far"):
        p = predictions[box_id]
        assert p.skipped is None
        np.testing.assert_allclose(
            p.keypoints_2d, _independent_projection(p.keypoints_3d, _t_camera_from_points()),
            atol=1e-6)
        assert p.keypoints_2d_valid.all()  # an untrained model predicts the pose in its box
        assert np.all(np.abs(p.keypoints_3d - _frame()[3][0 if box_id == "near" else 1].center)
                      < 1.5)


def test_boxes_that_cannot_be_predicted_say_why_and_the_others_are_predicted(predictions):
    assert "behind the camera" in predictions["behind"].skipped
    assert "outside the image" in predictions["aside"].skipped
    assert "no LiDAR point" in predictions["empty"].skipped
    for box_id in ("behind", "aside", "empty"):
        assert predictions[box_id].keypoints_3d is None
    assert predictions["near"].num_points == 180
    assert [json.dumps(p.as_json()) for p in predictions.values()]  # JSON-ready, NaN-free


def test_the_same_frame_in_another_points_frame_gives_the_same_pose(predictor, predictions):
    g = np.eye(4)
    g[:3, :3] = geometry_np.rotation_z(-1.1)
    g[:3, 3] = [35.0, -12.0, 2.5]
    image, points, calibration, boxes = _frame(g)
    moved = {p.id: p for p in predictor.predict_frame(image, points, calibration, boxes)}
    for box_id in ("near", "far"):
        expected_3d = predictions[box_id].keypoints_3d @ g[:3, :3].T + g[:3, 3]
        np.testing.assert_allclose(moved[box_id].keypoints_3d, expected_3d, atol=2e-3)
        np.testing.assert_allclose(moved[box_id].keypoints_2d, predictions[box_id].keypoints_2d,
                                   atol=0.05)


def _write_frame(folder, points_suffix):
    image, points, calibration, boxes = _frame()
    os.makedirs(folder, exist_ok=True)
    paths = {"image": os.path.join(folder, "image.png"),
             "points": os.path.join(folder, "points" + points_suffix),
             "calibration": os.path.join(folder, "calibration.json"),
             "boxes": os.path.join(folder, "boxes.json")}
    Image.fromarray(image).save(paths["image"])
    write_points(paths["points"], points)
    write_calibration(paths["calibration"], calibration)
    write_boxes(paths["boxes"], boxes)
    return paths


def test_every_point_format_gives_the_same_predictions(predictor, predictions, tmp_path):
    for suffix in POINT_FORMATS:
        paths = _write_frame(str(tmp_path / suffix[1:]), suffix)
        out = str(tmp_path / f"out-{suffix[1:]}")
        modes.own_frame(predictor, paths["image"], paths["points"], paths["calibration"],
                        paths["boxes"], out)
        with open(os.path.join(out, "predictions.json")) as f:
            written = {p["id"]: p for p in json.load(f)["predictions"]}
        for box_id in ("near", "far"):
            np.testing.assert_allclose(written[box_id]["keypoints_3d"],
                                       predictions[box_id].keypoints_3d, atol=1e-4,
                                       err_msg=suffix)
            assert written[box_id]["joint_names"][13] == "head_center"
        assert written["empty"]["keypoints_3d"] is None
        assert sorted(os.listdir(out)) == ["box-far.png", "box-near.png", "overlay.png",
                                           "predictions.json"]


def _run_cli(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        predict_cli.main(argv)
    return exit_info.value.code, capsys.readouterr().err.strip()


def test_cli_writes_predictions_of_ones_own_frame(keras_file, tmp_path, capsys):
    paths = _write_frame(str(tmp_path / "frame"), ".bin")
    out = str(tmp_path / "out")
    predict_cli.main(["--model", keras_file, "--out", out] + [
        item for name in ("image", "points", "calibration", "boxes")
        for item in (f"--{name}", paths[name])])
    printed = capsys.readouterr().out
    assert "box near: 180 points" in printed and "box behind: behind the camera" in printed
    assert os.path.isfile(os.path.join(out, "overlay.png"))


def test_cli_refuses_bad_input_in_one_line(keras_file, tmp_path, capsys):
    paths = _write_frame(str(tmp_path / "frame"), ".npy")
    argv = ["--model", keras_file, "--out", str(tmp_path / "out")]

    def own(**changes):
        files = dict(paths, **changes)
        return argv + [item for name in ("image", "points", "calibration", "boxes")
                       for item in (f"--{name}", files[name])]

    with open(paths["calibration"]) as f:
        good = json.load(f)
    broken = {"no_camera_matrix": {k: v for k, v in good.items() if k != "camera_matrix"},
              "singular": dict(good, T_camera_from_points=np.diag([1.0, 1.0, 0.0, 1.0]).tolist()),
              "mirrored": dict(good, T_camera_from_points=np.diag([-1.0, 1, 1, 1]).tolist())}
    fields = {"no_camera_matrix": "camera_matrix", "singular": "T_camera_from_points",
              "mirrored": "T_camera_from_points"}
    for name, values in broken.items():
        path = str(tmp_path / f"{name}.json")
        with open(path, "w") as f:
            json.dump(values, f)
        code, err = _run_cli(own(calibration=path), capsys)
        assert code == 2 and fields[name] in err and len(err.splitlines()) == 1, (name, err)

    small = str(tmp_path / "small.png")
    Image.fromarray(np.zeros((10, 20, 3), np.uint8)).save(small)
    code, err = _run_cli(own(image=small), capsys)
    assert code == 2 and "image" in err and "640 x 480" in err

    code, err = _run_cli(argv + ["--image", paths["image"]], capsys)
    assert code == 2 and "--points" in err

    code, err = _run_cli(["--model", str(tmp_path), "--demo", "--out", str(tmp_path / "o")],
                         capsys)
    assert code == 2 and "saved_model.pb" in err


def test_predictor_refuses_a_file_that_is_not_a_model(tmp_path):
    path = tmp_path / "weights.keras"
    path.write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match="weights.keras"):
        Predictor(str(path))


def test_dataset_mode_draws_predictions_beside_labels(predictor, synthetic_data, tmp_path):
    out = str(tmp_path / "out")
    error_cm = modes.dataset(predictor, synthetic_data, "test", 3, out)
    with open(os.path.join(out, "predictions.json")) as f:
        written = json.load(f)["predictions"]
    assert len(written) == 3 and np.shape(written[0]["keypoints_3d"]) == (14, 3)
    assert error_cm is not None and 1.0 < error_cm < 200.0
    assert os.path.getsize(os.path.join(out, "gallery.png")) > 10000
