"""hum3dil_tf.frames: point, calibration and box files; the OpenCV projection against an
independent one (complex-number distortion, points made in the camera frame first) and against
hum3dil_tf.camera through wod_calibration."""

import importlib.resources
import json
import subprocess
import sys

import numpy as np
import plyfile
import pypcd4
import pytest

from hum3dil_tf.frames import FrameInputError
from hum3dil_tf.frames.boxes import (Box3D, box_corners, box_to_vehicle_array, points_in_box,
                                     read_boxes, write_boxes)
from hum3dil_tf.frames.calibration import (Calibration, calibration_from_dict,
                                           calibration_to_dict, project_opencv,
                                           read_calibration, wod_calibration,
                                           write_calibration)
from hum3dil_tf.frames.points import POINT_FORMATS, read_points, write_points


def _raises(call, *fragments):
    """call() raises a one-line FrameInputError holding every fragment; returns its message."""
    with pytest.raises(FrameInputError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message
    return message


def _rotation(axis, angle_rad):
    """Rodrigues: [3, 3] rotation by angle_rad about axis."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    skew = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                     [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * skew + (1.0 - np.cos(angle_rad)) * skew @ skew


def _transform(rotation, translation):
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, translation
    return matrix


DIST_COEFFS = (-0.28, 0.09, 1.2e-3, -8e-4, -0.015)  # k1, k2, p1, p2, k3
CAL = Calibration(camera_matrix=[[1250.0, 0.0, 962.5], [0.0, 1240.0, 601.25], [0.0, 0.0, 1.0]],
                  dist_coeffs=DIST_COEFFS, image_size=(1920, 1200),
                  T_camera_from_points=_transform(_rotation([0.3, -1.0, 0.5], 2.1),
                                                  [0.4, -1.3, 2.2]))
OPENCV_DICT = calibration_to_dict(CAL)


def _wod_rig_front():
    text = importlib.resources.files("hum3dil_tf").joinpath("wod_rig.json").read_text()
    return json.loads(text)["cameras"]["FRONT"]


# --- points --------------------------------------------------------------------------------

def _cloud(n, columns, seed=0):
    """[n, columns] values exact in float32 (so that float32 formats round-trip exactly)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-30.0, 30.0, (n, columns)).astype(np.float32).astype(np.float64)


@pytest.mark.parametrize("suffix", POINT_FORMATS)
@pytest.mark.parametrize("columns", [3, 4, 5])
@pytest.mark.parametrize("n", [0, 7])
def test_points_round_trip(tmp_path, suffix, columns, n):
    points = _cloud(n, columns)
    path = tmp_path / f"cloud{suffix}"
    write_points(path, points)
    kept = {".npy": columns, ".npz": columns, ".bin": 4}.get(suffix, min(columns, 4))
    expected = np.zeros((n, kept))
    expected[:, :min(columns, kept)] = points[:, :kept]  # .bin pads intensity with 0
    read = read_points(path)
    assert read.dtype == np.float64
    np.testing.assert_array_equal(read, expected)


def test_pcd_written_by_pypcd4_keeps_other_fields_after_xyz(tmp_path):
    rng = np.random.default_rng(1)
    fields = ("intensity", "x", "y", "z", "ring")
    columns = [rng.uniform(0, 1, 5).astype(np.float32), rng.uniform(-9, 9, 5),
               rng.uniform(-9, 9, 5), rng.uniform(-2, 2, 5).astype(np.float32),
               np.arange(5, dtype=np.uint16)]
    cloud = pypcd4.PointCloud.from_points(
        columns, fields, (np.float32, np.float64, np.float64, np.float32, np.uint16))
    for encoding in (pypcd4.Encoding.ASCII, pypcd4.Encoding.BINARY_COMPRESSED):
        path = tmp_path / f"{encoding.value}.pcd"
        cloud.save(str(path), encoding=encoding)
        expected = np.stack([columns[i].astype(np.float64) for i in (1, 2, 3, 0, 4)], axis=1)
        np.testing.assert_allclose(read_points(path), expected, rtol=0, atol=1e-9)


def test_ply_written_by_plyfile_keeps_scalar_properties_after_xyz(tmp_path):
    vertex = np.array([(1.5, 255, -2.0, 3.25), (0.5, 7, 4.0, -1.0), (2.0, 0, 0.0, 8.0)],
                      dtype=[("x", "f4"), ("red", "u1"), ("y", "f8"), ("z", "f4")])
    face = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    data = plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex"),
                            plyfile.PlyElement.describe(face, "face")], text=True)
    data.write(str(tmp_path / "mesh.ply"))
    np.testing.assert_array_equal(read_points(tmp_path / "mesh.ply"),
                                  [[1.5, -2.0, 3.25, 255], [0.5, 4.0, -1.0, 7],
                                   [2.0, 0.0, 8.0, 0]])


def test_npz_takes_points_else_the_only_array(tmp_path):
    points = _cloud(4, 3)
    np.savez(tmp_path / "named.npz", other=np.zeros(2), points=points)
    np.testing.assert_array_equal(read_points(tmp_path / "named.npz"), points)
    np.savez(tmp_path / "single.npz", cloud=points)
    np.testing.assert_array_equal(read_points(tmp_path / "single.npz"), points)
    np.savez(tmp_path / "several.npz", a=points, b=points)
    _raises(lambda: read_points(tmp_path / "several.npz"), "several.npz: arrays:", "'a'",
            "'b'", "points")


def _write_pcd_xy(path):
    pypcd4.PointCloud.from_points(_cloud(3, 2), ("x", "y"), (np.float32, np.float32)).save(
        str(path))


def _write_ply_xy(path):
    vertex = np.zeros(3, dtype=[("x", "f4"), ("y", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))


def _write_ply_faces_only(path):
    face = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    plyfile.PlyData([plyfile.PlyElement.describe(face, "face")]).write(str(path))


def _write_nan_rows(path):
    points = _cloud(6, 4)
    points[1, 0], points[4, 3] = np.nan, np.inf
    np.save(path, points)


@pytest.mark.parametrize("name, make, fragments", [
    ("absent.bin", None, ["absent.bin: expected an existing .bin file, got no such file"]),
    ("cloud.txt", lambda p: p.write_text("1 2 3"), ["cloud.txt: suffix:", *POINT_FORMATS]),
    ("flat.npy", lambda p: np.save(p, np.zeros(6)), ["flat.npy: array:", "shape [6]"]),
    ("two.npy", lambda p: np.save(p, np.zeros((5, 2))), ["two.npy: array:", "shape [5, 2]"]),
    ("nan.npy", _write_nan_rows, ["nan.npy: array: expected finite values, got 2 of 6 rows"]),
    ("odd.bin", lambda p: p.write_bytes(bytes(20)), ["odd.bin: file size:", "16", "20 bytes"]),
    ("xy.pcd", _write_pcd_xy, ["xy.pcd: fields:", "missing z"]),
    ("junk.pcd", lambda p: p.write_text("not a pcd"), ["junk.pcd: expected a PCD file"]),
    ("xy.ply", _write_ply_xy, ["xy.ply: vertex properties:", "missing z"]),
    ("faces.ply", _write_ply_faces_only, ["faces.ply: element:", "vertex", "face"]),
])
def test_bad_point_files_name_the_file_and_field(tmp_path, name, make, fragments):
    path = tmp_path / name
    if make is not None:
        make(path)
    _raises(lambda: read_points(path), *fragments)


def test_write_points_refuses_bad_arrays(tmp_path):
    _raises(lambda: write_points(tmp_path / "p.npy", np.zeros((3, 2))), "points:", "[3, 2]")
    _raises(lambda: write_points(tmp_path / "p.bin", [[0.0, 0.0, np.nan]]), "points:",
            "1 of 1 rows")


# --- calibration ---------------------------------------------------------------------------

def _independent_projection(points_camera, cal):
    """OpenCV's model in complex numbers: w = (X + iY) / Z (1 for Z = 0, as cv2),
    w_d = w (1 + k1 s + k2 s² + k3 s³) + 2 q s + conj(q) w², s = |w|², q = p2 + i p1."""
    k1, k2, p1, p2, k3 = cal.dist_coeffs
    z = points_camera[:, 2]
    w = (points_camera[:, 0] + 1j * points_camera[:, 1]) / np.where(z == 0, 1.0, z)
    s, q = np.abs(w) ** 2, p2 + 1j * p1
    w_d = w * (1 + k1 * s + k2 * s ** 2 + k3 * s ** 3) + 2 * q * s + np.conj(q) * w ** 2
    (fx, _, cx), (_, fy, cy) = cal.camera_matrix[:2]
    return np.stack([fx * w_d.real + cx, fy * w_d.imag + cy], axis=-1)


def _camera_points(seed=2):
    """[60, 3] OpenCV-camera-frame points: 40 in front (Z 2..40 m, |X/Z|, |Y/Z| < 0.6), then
    20 behind (Z -40..-2 m)."""
    rng = np.random.default_rng(seed)
    depth_m = np.concatenate([rng.uniform(2.0, 40.0, 40), rng.uniform(-40.0, -2.0, 20)])
    lateral = rng.uniform(-0.6, 0.6, (len(depth_m), 2)) * np.abs(depth_m)[:, None]
    return np.concatenate([lateral, depth_m[:, None]], axis=1)


def test_project_opencv_matches_an_independent_projection():
    points_camera = _camera_points()
    rotation, translation = CAL.T_camera_from_points[:3, :3], CAL.T_camera_from_points[:3, 3]
    assert np.min(np.abs(rotation)) > 0.03  # neither identity nor axis-aligned
    points = np.linalg.solve(rotation, (points_camera - translation).T).T
    intensity = np.ones((len(points), 1))
    uv_px, depth_m = project_opencv(np.concatenate([points, intensity], axis=1), CAL)
    np.testing.assert_allclose(depth_m, points_camera[:, 2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(uv_px, _independent_projection(points_camera, CAL), rtol=1e-10,
                               atol=1e-6)


def test_project_opencv_divides_by_one_at_zero_depth_like_cv2():
    # A translation only, so that Z_c is exactly 0 (cv2: z = z ? 1./z : 1).
    cal = Calibration(CAL.camera_matrix, DIST_COEFFS, CAL.image_size,
                      _transform(np.eye(3), [0.5, -0.25, -2.0]))
    uv_px, depth_m = project_opencv([[-0.2, 0.05, 2.0]], cal)
    assert depth_m[0] == 0.0
    np.testing.assert_allclose(uv_px, _independent_projection(np.array([[0.3, -0.2, 0.0]]), cal),
                               rtol=0, atol=1e-9)


def test_wod_calibration_projects_like_hum3dil_camera():
    import tensorflow as tf

    from hum3dil_tf import camera

    points_camera = _camera_points()[:40]  # in front of the camera
    k1, k2, _, _, k3 = CAL.dist_coeffs
    s = np.sum((points_camera[:, :2] / points_camera[:, 2:]) ** 2, axis=1)
    radial = 1 + k1 * s + k2 * s ** 2 + k3 * s ** 3
    assert np.all((radial > 0.8) & (radial < 1.2))  # Waymo's valid range
    rotation, translation = CAL.T_camera_from_points[:3, :3], CAL.T_camera_from_points[:3, 3]
    points = (points_camera - translation) @ rotation
    uv_px, depth_m, valid = camera.project_points(tf.constant(points, tf.float64),
                                                  wod_calibration(CAL))
    expected_uv_px, expected_depth_m = project_opencv(points, CAL)
    assert np.all(valid.numpy())
    # WOD's pixel coordinates put the image's corner at 0, OpenCV's the first pixel's centre.
    np.testing.assert_allclose(uv_px.numpy(), expected_uv_px + 0.5, rtol=0, atol=1e-6)
    np.testing.assert_allclose(depth_m.numpy(), expected_depth_m, rtol=0, atol=1e-9)


def test_wod_form_of_the_rig_front_camera(tmp_path):
    front = _wod_rig_front()
    path = tmp_path / "front.json"
    path.write_text(json.dumps(front))  # rolling_shutter_direction 2, example_image_metadata
    cal = read_calibration(path)
    assert cal.image_size == (1920, 1280)
    extrinsic = np.reshape(front["extrinsic"], (4, 4))
    ahead = extrinsic[:3, 3] + [10.0, 0.0, 0.0]  # 10 m ahead of the camera, vehicle frame
    uv_px, depth_m = project_opencv(ahead[None], cal)
    assert depth_m[0] == pytest.approx(10.0, abs=0.01)
    np.testing.assert_allclose(uv_px[0], front["intrinsic"][2:4], atol=30.0)
    wod = wod_calibration(cal)
    np.testing.assert_array_equal(wod["intrinsic"], front["intrinsic"])
    np.testing.assert_allclose(wod["extrinsic"], extrinsic, rtol=0, atol=1e-12)
    assert (wod["width"], wod["height"], wod["rolling_shutter_direction"]) == (1920.0, 1280.0, 5)


def test_calibration_round_trips_and_dist_coeffs_default(tmp_path):
    write_calibration(tmp_path / "cal.json", CAL)
    read = read_calibration(tmp_path / "cal.json")
    for field in ("camera_matrix", "dist_coeffs", "T_camera_from_points"):
        np.testing.assert_allclose(getattr(read, field), getattr(CAL, field), rtol=0,
                                   atol=1e-15)
    assert read.image_size == CAL.image_size
    four = calibration_from_dict({**OPENCV_DICT, "dist_coeffs": [0.1, 0.2, 0.3, 0.4]})
    np.testing.assert_array_equal(four.dist_coeffs, [0.1, 0.2, 0.3, 0.4, 0.0])
    none = calibration_from_dict({k: v for k, v in OPENCV_DICT.items() if k != "dist_coeffs"})
    np.testing.assert_array_equal(none.dist_coeffs, np.zeros(5))
    with pytest.raises(ValueError):
        CAL.camera_matrix[0, 0] = 1.0  # read-only


MIRROR = np.diag([1.0, -1.0, 1.0, 1.0])
STRETCH = np.diag([1.0, 1.0, 1.1, 1.0])


@pytest.mark.parametrize("changes, fragments", [
    ({"camera_matrix": [[1000, 0, 500], [0, 1000, 300]]}, ["camera_matrix:", "got 2 rows"]),
    ({"camera_matrix": [[1000, 2, 500], [0, 1000, 300], [0, 0, 1]]}, ["camera_matrix:"]),
    ({"camera_matrix": [[1000, 0, 500], [0, 1000, 300], [0, 0, 2]]}, ["camera_matrix:"]),
    ({"camera_matrix": [[-1000, 0, 500], [0, 1000, 300], [0, 0, 1]]},
     ["camera_matrix: expected fx, fy > 0"]),
    ({"camera_matrix": [[1000, 0, "500"], [0, 1000, 300], [0, 0, 1]]}, ["camera_matrix:"]),
    ({"camera_matrix": [[1000, 0, float("nan")], [0, 1000, 300], [0, 0, 1]]},
     ["camera_matrix:", "1 non-finite"]),
    ({"dist_coeffs": [0.0] * 8}, ["dist_coeffs:", "8-coefficient model is not supported"]),
    ({"dist_coeffs": [0.1, 0.2, 0.3]}, ["dist_coeffs: expected 4 or 5"]),
    ({"image_size": [1920, 0]}, ["image_size[1] (height):"]),
    ({"image_size": [1920.5, 1080]}, ["image_size[0] (width):"]),
    ({"image_size": [1920]}, ["image_size: expected [width, height]"]),
    ({"T_camera_from_points": MIRROR.tolist()}, ["T_camera_from_points:", "a mirror"]),
    ({"T_camera_from_points": np.diag([1.0, 0.0, 1.0, 1.0]).tolist()},
     ["T_camera_from_points:", "not invertible"]),
    ({"T_camera_from_points": STRETCH.tolist()},
     ["T_camera_from_points:", "max |R^T R - I| = 0.21"]),
    ({"T_camera_from_points": (np.eye(4) + np.eye(4, k=-3)).tolist()},
     ["T_camera_from_points:", "last row"]),
    ({"T_camera_from_points": None}, ["T_camera_from_points:"]),
    ({"intrinsic": [1000.0] * 9}, ["cal.json: expected one form"]),
])
def test_bad_opencv_calibrations_name_the_field(changes, fragments):
    values = {**OPENCV_DICT, **changes}
    _raises(lambda: calibration_from_dict(values, "cal.json"), "cal.json: ", *fragments)


@pytest.mark.parametrize("changes, fragments", [
    ({"intrinsic": [2000.0] * 8}, ["intrinsic: expected 9 finite numbers"]),
    ({"intrinsic": [0.0] * 9}, ["intrinsic: expected f_u, f_v > 0"]),
    ({"extrinsic": MIRROR.ravel().tolist()}, ["extrinsic:", "a mirror"]),
    ({"extrinsic": np.eye(3).tolist()}, ["extrinsic:", "[4, 4] or [16]"]),
    ({"width": None}, ["width: expected a positive integer"]),
    ({"rolling_shutter_direction": 7}, ["rolling_shutter_direction: expected 1, 2, 3, 4 or 5"]),
])
def test_bad_wod_calibrations_name_the_field(changes, fragments):
    values = {**_wod_rig_front(), **changes}
    _raises(lambda: calibration_from_dict(values, "rig.json"), "rig.json: ", *fragments)


@pytest.mark.parametrize("values, fragments", [
    ({key: v for key, v in OPENCV_DICT.items() if key != "image_size"},
     ["cal.json: image_size: expected a value", "no such key"]),
    ({key: v for key, v in _wod_rig_front().items() if key != "height"},
     ["cal.json: height: expected a value", "no such key"]),
    ({"cameras": {"FRONT": {}}}, ["cal.json: expected one camera", "FRONT"]),
    ({"fx": 1000.0}, ["cal.json: expected the OpenCV form", "'fx'"]),
    ([1, 2], ["cal.json: expected a JSON object"]),
])
def test_calibrations_in_neither_form_or_missing_keys(values, fragments):
    _raises(lambda: calibration_from_dict(values, "cal.json"), *fragments)


def test_calibration_files_that_are_not_json(tmp_path):
    _raises(lambda: read_calibration(tmp_path / "absent.json"), "absent.json:", "no such file")
    path = tmp_path / "cal.json"
    path.write_text('{"camera_matrix": [[1, 0, 0],\n  [0, 1, 0] [0, 0, 1]]}')
    _raises(lambda: read_calibration(path), "cal.json: expected JSON", "line 2 column")


def test_calibration_constructed_directly_is_validated():
    _raises(lambda: Calibration(np.eye(3), np.zeros(5), (640, 480), MIRROR),
            "Calibration: T_camera_from_points:", "a mirror")


# --- boxes ---------------------------------------------------------------------------------

BOX = Box3D(center=[4.0, -2.0, 0.9], size=[0.8, 0.6, 1.8], heading=0.7, id="walker")


def test_boxes_round_trip_and_both_file_forms(tmp_path):
    write_boxes(tmp_path / "boxes.json", [BOX, Box3D([1, 2, 3], [1, 1, 1], -3.0, "7")])
    read = read_boxes(tmp_path / "boxes.json")
    assert [box.id for box in read] == ["walker", "7"]
    np.testing.assert_array_equal(box_to_vehicle_array(read[0]), box_to_vehicle_array(BOX))
    wrapped = tmp_path / "wrapped.json"
    wrapped.write_text(json.dumps({"boxes": [{"center": [0, 0, 1], "size": [1, 1, 2],
                                              "heading": 0}] * 2}))
    assert [box.id for box in read_boxes(wrapped)] == ["0", "1"]
    (tmp_path / "empty.json").write_text("[]")
    assert read_boxes(tmp_path / "empty.json") == []


def _box_file(tmp_path, boxes):
    path = tmp_path / "boxes.json"
    path.write_text(json.dumps(boxes))
    return path


GOOD = {"center": [1.0, 2.0, 0.9], "size": [0.8, 0.6, 1.7], "heading": 0.1}


@pytest.mark.parametrize("third, fragments", [
    ({**GOOD, "size": [0.8, 0.6]},
     ["boxes.json: box 2: size: expected 3 positive numbers", "got [0.8, 0.6]"]),
    ({**GOOD, "size": [0.8, -0.6, 1.7]}, ["box 2: size:"]),
    ({**GOOD, "center": [1.0, None, 0.9]}, ["box 2: center: expected 3 finite numbers"]),
    ({**GOOD, "heading": "north"}, ["box 2: heading: expected a finite number"]),
    ({key: v for key, v in GOOD.items() if key != "heading"},
     ["box 2: heading: expected a value", "no such key"]),
    ({**GOOD, "id": "0"}, ["box 2: id: expected a unique id", "'0'", "box 0"]),
    ({**GOOD, "id": ""}, ["box 2: id: expected a non-empty string"]),
    ([1, 2, 3], ["box 2: expected a JSON object"]),
])
def test_bad_boxes_name_the_box_and_field(tmp_path, third, fragments):
    path = _box_file(tmp_path, [GOOD, GOOD, third])
    _raises(lambda: read_boxes(path), *fragments)


def test_box_files_that_are_not_lists_of_boxes(tmp_path):
    _raises(lambda: read_boxes(_box_file(tmp_path, {"box": GOOD})), "boxes.json: expected a "
            "JSON list of boxes")
    _raises(lambda: read_boxes(tmp_path / "absent.json"), "absent.json:", "no such file")


def test_box_corners_and_points_in_box_in_the_box_frame():
    rotation = _rotation([0.0, 0.0, 1.0], BOX.heading)
    half = BOX.size / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    np.testing.assert_allclose(sorted(map(tuple, box_corners(BOX))),
                               sorted(map(tuple, signs * half @ rotation.T + BOX.center)),
                               atol=1e-12)
    # Box-frame points just inside and just outside the box grown by 0.1 m, on every axis.
    margin_m = 0.1
    local = np.concatenate([np.diag(half + margin_m - 1e-6), -np.diag(half + margin_m + 1e-6),
                            [[0.0, 0.0, 0.0]]])
    points = local @ rotation.T + BOX.center
    points = np.concatenate([points, np.ones((len(points), 2))], axis=1)  # extra columns
    np.testing.assert_array_equal(points_in_box(points, BOX, margin_m),
                                  [True] * 3 + [False] * 3 + [True])
    np.testing.assert_array_equal(points_in_box(points, BOX), [False] * 6 + [True])


def test_the_package_imports_no_tensorflow():
    code = ("import sys, hum3dil_tf.frames.points, hum3dil_tf.frames.calibration, "
            "hum3dil_tf.frames.boxes; assert 'tensorflow' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
