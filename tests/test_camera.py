"""hum3dil_tf.camera and layers.camera_projection against an independent NumPy reference.

The reference re-states Waymo's camera_model.cc one point at a time in float64: world (global)
coordinates, Waymo's own rotation/velocity terms, its reduced Newton Jacobian and its solver
limits (at most 4 steps, stopping within 1e-5 s), and a global shutter through the image's pose.
The TF version works in the frame's vehicle frame with relative transforms and an exact
Jacobian, so agreement checks the equations, not a shared code path.
"""

import keras
import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import camera, rig
from hum3dil_tf.data import schema
from hum3dil_tf.layers.camera_projection import CameraProjection


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class WaymoReference:
    """Waymo's camera model for one camera, per point, NumPy float64.

    Without metadata, a global shutter with extrinsic alone (pose = frame_pose = identity).
    newton_steps and tolerance_s are Waymo's solver limits (at most 4 steps, stopping once the
    time residual is within 1e-5 s); more steps and a zero tolerance give the exact root.
    """

    def __init__(self, calibration, metadata=None, newton_steps=4, tolerance_s=1e-5):
        self.intrinsic = np.asarray(calibration["intrinsic"], np.float64)
        self.extrinsic = np.asarray(calibration["extrinsic"], np.float64).reshape(4, 4)
        self.width, self.height = float(calibration["width"]), float(calibration["height"])
        self.direction = int(calibration["rolling_shutter_direction"])
        self.newton_steps, self.tolerance_s = newton_steps, tolerance_s
        if metadata is None:
            pose = self.frame_pose = np.eye(4)
        else:
            pose = np.asarray(metadata["pose"], np.float64).reshape(4, 4)
            self.frame_pose = np.asarray(metadata["frame_pose"], np.float64).reshape(4, 4)
        self.n_tfm_cam0 = pose @ self.extrinsic
        self.cam_tfm_n = np.linalg.inv(self.n_tfm_cam0)
        self.rolling = metadata is not None and self.direction != 5
        if not self.rolling:
            return
        shutter, trigger = metadata["shutter"], metadata["camera_trigger_time"]
        readout = metadata["camera_readout_done_time"] - trigger - shutter
        c_u, c_v = self.intrinsic[2:4]
        base = trigger + 0.5 * shutter
        t_principal = {1: base + readout / self.height * c_v,
                       3: base + readout / self.height * (self.height - c_v),
                       2: base + readout / self.width * c_u,
                       4: base + readout / self.width * (self.width - c_u)}[self.direction]
        self.t_pose_offset = metadata["pose_timestamp"] - t_principal
        self.horizontal = self.direction in (2, 4)
        if self.horizontal:
            first = self.image_to_direction(0.0, 0.5 * self.height)[0]
            end = self.image_to_direction(self.width, 0.5 * self.height)[0]
        else:
            first = self.image_to_direction(0.5 * self.width, 0.0)[1]
            end = self.image_to_direction(0.5 * self.width, self.height)[1]
        sign = -1.0 if self.direction in (3, 4) else 1.0
        self.readout_factor = sign * readout / (end - first)
        velocity = np.asarray(metadata["velocity"], np.float64)
        n_omega = pose[:3, :3] @ velocity[3:]
        self.skew_omega = _skew(self.extrinsic[:3, :3].T @ velocity[3:])
        n_pos_cam0 = pose[:3, :3] @ self.extrinsic[:3, 3]
        self.n_vel_cam0 = velocity[:3] + _skew(n_omega) @ n_pos_cam0
        self.cam0_dcm_n = self.n_tfm_cam0[:3, :3].T
        self.skew_omega_dcm = -self.skew_omega @ self.cam0_dcm_n

    def image_to_direction(self, u_px, v_px):
        f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = self.intrinsic
        u_nd, v_nd = (u_px - c_u) / f_u, (v_px - c_v) / f_v
        u, v = u_nd, v_nd
        for _ in range(20):
            r2 = u * u + v * v
            rd = 1.0 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
            u_new = (u_nd - 2 * p1 * u * v - p2 * (r2 + 2 * u * u)) / rd
            v_new = (v_nd - 2 * p2 * u * v - p1 * (r2 + 2 * v * v)) / rd
            done = (u_new - u) ** 2 + (v_new - v) ** 2 < 1e-12 / (f_u ** 2 + f_v ** 2)
            u, v = u_new, v_new
            if done:
                break
        return u, v

    def camera_to_image(self, p):
        """(u_px, v_px, depth, ok) of a camera-frame point."""
        if p[0] <= 0:
            return -1.0, -1.0, p[0], False
        u, v = -p[1] / p[0], -p[2] / p[0]
        f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = self.intrinsic
        r2 = u * u + v * v
        rd = 1.0 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        if rd < 0.8 or rd > 1.2:
            radius = np.hypot(self.width, self.height)
            return u / np.sqrt(r2) * radius + c_u, v / np.sqrt(r2) * radius + c_v, p[0], False
        u_nd = u * rd + 2 * p1 * u * v + p2 * (r2 + 2 * u * u)
        v_nd = v * rd + p1 * (r2 + 2 * v * v) + 2 * p2 * u * v
        return u_nd * f_u + c_u, v_nd * f_v + c_v, p[0], True

    def _camera_point(self, n_p, t):
        cam_dcm_n = self.cam0_dcm_n + t * self.skew_omega_dcm
        return cam_dcm_n @ (n_p - (self.n_tfm_cam0[:3, 3] + t * self.n_vel_cam0)), cam_dcm_n

    def project(self, p_vehicle):
        """(u_px, v_px, depth, ok) of one point of the frame's vehicle frame."""
        n_p = (self.frame_pose @ [*p_vehicle, 1.0])[:3]
        if not self.rolling:
            return self.camera_to_image((self.cam_tfm_n @ [*n_p, 1.0])[:3])
        t, residual = 0.0, np.inf
        for _ in range(self.newton_steps):
            if abs(residual) <= self.tolerance_s:
                break
            p, cam_dcm_n = self._camera_point(n_p, t)
            if p[0] <= 0:
                return -1.0, -1.0, -1.0, False
            u, v = -p[1] / p[0], -p[2] / p[0]
            residual = t - (u if self.horizontal else v) * self.readout_factor + self.t_pose_offset
            j = cam_dcm_n @ (-self.n_vel_cam0) - self.skew_omega @ p  # Waymo's reduced form
            combined = (self.readout_factor / p[0] * (u * j[0] - j[1]) if self.horizontal
                        else self.readout_factor / p[0] * (v * j[0] - j[2]))
            t -= residual / (1.0 - combined)
        if abs(residual) > 0.1:
            return -1.0, -1.0, -1.0, False  # Waymo leaves uv and depth unset here
        p = self._camera_point(n_p, t)[0]
        if p[0] <= 0:
            return -1.0, -1.0, -1.0, False
        return self.camera_to_image(p)

    def project_all(self, points):
        uvdo = np.array([self.project(p) for p in np.asarray(points, np.float64)])
        return uvdo[:, :2], uvdo[:, 2], uvdo[:, 3].astype(bool)


# --- fixtures ------------------------------------------------------------------------------

RIG = rig.load_rig()


def _calibration(name="FRONT", direction=None):
    cam = RIG["cameras"][name]
    out = {key: np.asarray(cam[key]) for key in camera.CALIBRATION_KEYS}
    if direction is not None:
        out["rolling_shutter_direction"] = np.asarray(direction)
    return out


def _rig_metadata(name="FRONT"):
    meta = {key: np.asarray(value) for key, value in
            RIG["cameras"][name]["example_image_metadata"].items()}
    meta["frame_pose"] = RIG["frame_pose"]
    return meta


def _moving_metadata(name="FRONT"):
    """Raw float64 rig metadata with 10 m/s forward, 0.1 rad/s yaw, and a frame 20 ms earlier."""
    meta = _rig_metadata(name)
    forward = meta["pose"][:3, 0]
    meta["velocity"] = np.concatenate([10.0 * forward, [0.01, -0.02, 0.1]])
    meta["frame_pose"] = meta["pose"].copy()
    meta["frame_pose"][:3, 3] -= 0.2 * forward
    return meta


def _recentred_float32(meta):
    """As the example schema stores it (re-centred in float64 by schema.recentre: global
    origin at the frame's vehicle, times relative to pose_timestamp), everything float32."""
    meta = {key: np.array(value, np.float64) for key, value in meta.items()}
    meta.update(schema.recentre(meta))
    return {key: np.asarray(value, np.float32) for key, value in meta.items()}


def _points_in_front(name="FRONT", n=24, seed=0, dtype=np.float32):
    """n points 5-40 m in front of the camera, within its field of view, vehicle frame."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(5.0, 40.0, n)
    p_cam = np.stack([x, x * rng.uniform(-0.45, 0.45, n), x * rng.uniform(-0.3, 0.3, n)], -1)
    extrinsic = RIG["cameras"][name]["extrinsic"]
    return (p_cam @ extrinsic[:3, :3].T + extrinsic[:3, 3]).astype(dtype)


def _camera_to_vehicle(p_cam, name="FRONT"):
    extrinsic = RIG["cameras"][name]["extrinsic"]
    return np.asarray(p_cam, np.float64) @ extrinsic[:3, :3].T + extrinsic[:3, 3]


def _project(points, calibration, metadata=None):
    return [t.numpy() for t in camera.project_points(points, calibration, metadata)]


def _assert_matches_reference(points, calibration, metadata, reference_metadata, atol_px,
                              **solver):
    """solver: WaymoReference's newton_steps and tolerance_s (default Waymo's)."""
    uv, depth, valid = _project(points, calibration, metadata)
    ref_uv, ref_depth, ref_valid = WaymoReference(
        calibration, reference_metadata, **solver).project_all(points)
    np.testing.assert_array_equal(valid, ref_valid)
    np.testing.assert_allclose(uv, ref_uv, atol=atol_px, rtol=0)
    np.testing.assert_allclose(depth, ref_depth, atol=atol_px * 1e-2, rtol=1e-6)
    return uv


# --- tests -----------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype, atol_px", [(np.float32, 2e-3), (np.float64, 1e-8)])
def test_global_shutter_with_distortion_matches_reference(dtype, atol_px):
    points = _points_in_front(dtype=dtype)
    uv = _assert_matches_reference(points, _calibration(), None, None, atol_px)
    assert uv.dtype == dtype
    # The lens model is not a pinhole here: distortion moves off-axis points by pixels.
    pinhole = _calibration()
    pinhole["intrinsic"] = np.concatenate([pinhole["intrinsic"][:4], np.zeros(5)])
    assert np.max(np.abs(uv - _project(points, pinhole)[0])) > 5.0


def test_point_on_the_optical_axis_lands_on_the_principal_point():
    calibration = _calibration()
    points = _camera_to_vehicle([[3.0, 0.0, 0.0], [25.0, 0.0, 0.0]])
    uv, depth, valid = _project(points, calibration)
    np.testing.assert_allclose(uv, np.tile(calibration["intrinsic"][2:4], (2, 1)), atol=1e-3)
    np.testing.assert_allclose(depth, [3.0, 25.0], rtol=1e-6)
    assert valid.all()
    # Left in the camera (+y) is left in the image (smaller u); up (+z) is smaller v.
    uv_left_up = _project(_camera_to_vehicle([[10.0, 1.0, 1.0]]), calibration)[0][0]
    assert np.all(uv_left_up < calibration["intrinsic"][2:4])


@pytest.mark.parametrize("direction", [1, 2, 3, 4, 5])
def test_moving_camera_matches_reference(direction):
    calibration = _calibration(direction=direction)
    metadata = _moving_metadata()
    points = _points_in_front()
    uv = _assert_matches_reference(points, calibration, metadata, metadata, 5e-3)
    uv_recentred = _assert_matches_reference(
        points, calibration, _recentred_float32(metadata), metadata, 5e-3)
    np.testing.assert_allclose(uv_recentred, uv, atol=5e-3)
    # Motion during the readout (global shutter: the pose at the image time) matters here, so
    # the test can tell.
    assert np.max(np.abs(uv - _project(points, calibration)[0])) > 3.0


def test_rolling_shutter_float64_converges_to_the_root_in_four_newton_steps():
    calibration, metadata = _calibration(direction=3), _moving_metadata()
    # Times relative to pose_timestamp: the reference, like Waymo's code, adds absolute UNIX
    # times (float64 steps of 2e-7 s), which alone moves points by ~1e-4 px.
    t0 = float(metadata["pose_timestamp"])
    for key in ("pose_timestamp", "camera_trigger_time", "camera_readout_done_time"):
        metadata[key] = metadata[key] - t0
    _assert_matches_reference(_points_in_front(dtype=np.float64), calibration, metadata,
                              metadata, 1e-7, newton_steps=50, tolerance_s=0.0)


@pytest.mark.parametrize("name", list(RIG["cameras"]))
@pytest.mark.parametrize("direction", [1, 2, 3, 4, 5])
def test_real_rig_metadata_matches_reference_in_every_mode(name, direction):
    # The rig's poses differ from its frame pose by up to 1e-4 rad (0.2 px) on three cameras.
    metadata = _rig_metadata(name)
    for dtype in (np.float32, np.float64):
        _assert_matches_reference(_points_in_front(name, n=48, dtype=dtype),
                                  _calibration(name, direction), metadata, metadata, 1e-2)


def _waymo_unit_test_camera(direction):
    """The calibration (FRONT, left to right) and image metadata of Waymo's camera-model unit
    test, with the frame (and vehicle) frame at the global origin."""
    calibration = {
        "intrinsic": np.array([2055.55614936, 2055.55614936, 939.657469886, 641.072182194,
                               0.032316008498, -0.321412482553, 0.000793258395371,
                               -0.000625749354133, 0.0]),
        "extrinsic": np.array([
            [0.999892684989, -0.00599320840002, 0.0133678704017, 1.53891424471],
            [0.00604223652133, 0.999975156055, -0.0036302411765, -0.0236339408393],
            [-0.0133457814992, 0.00371062343188, 0.999904056092, 2.11527057298],
            [0.0, 0.0, 0.0, 1.0]]),
        "width": np.asarray(1920), "height": np.asarray(1280),
        "rolling_shutter_direction": np.asarray(direction)}
    metadata = {
        "pose": np.array([
            [-0.913574384152, -0.406212760482, -0.0193141875914, -4069.03497872],
            [0.406637479491, -0.913082565675, -0.0304333457449, 11526.3118079],
            [-0.00527303457417, -0.0356569976572, 0.999350175676, 86.504],
            [0.0, 0.0, 0.0, 1.0]]),
        "velocity": np.array([-3.3991382122, 1.50920391083, -0.0169006548822, 0.00158374733292,
                              0.00212493073195, -0.0270753838122]),
        "pose_timestamp": np.asarray(1553640277.26), "shutter": np.asarray(0.000424383993959),
        "camera_trigger_time": np.asarray(1553640277.23),
        "camera_readout_done_time": np.asarray(1553640277.28), "frame_pose": np.eye(4)}
    return calibration, metadata


@pytest.mark.parametrize("direction, points_global, expected_uv_px, expected_depth_m", [
    # Waymo's ImageToWorld of pixel (100, 1000) at depth 20 m, and of a point that moved for
    # -0.0272851 s at (1, 2, 0.1) m/s (Waymo expects (94.114, 1000) at 20.00349 m).
    (2, [[-4091.88016, 11527.42299, 84.46667],
         [-4091.88016 - 0.0272851, 11527.42299 - 2 * 0.0272851, 84.46667 - 0.1 * 0.0272851]],
     [[100.0, 1000.0], [94.114, 1000.0]], [20.0, 20.00349]),
    (5, [[-4091.97180, 11527.48092, 84.46586]], [[100.0, 1000.0]], [20.0]),
], ids=["rolling", "global"])
def test_waymo_unit_test_expectations(direction, points_global, expected_uv_px,
                                      expected_depth_m):
    calibration, metadata = _waymo_unit_test_camera(direction)
    uv, depth, valid = _project(np.array(points_global), calibration, metadata)
    assert valid.all()
    np.testing.assert_allclose(uv, expected_uv_px, atol=0.1)  # Waymo's tolerances
    np.testing.assert_allclose(depth, expected_depth_m, atol=1e-3)
    _assert_matches_reference(np.array(points_global), calibration, metadata, metadata, 1e-3)


def test_static_camera_and_global_shutter_at_the_frame_pose_equal_extrinsic_alone():
    points = _points_in_front()
    global_uv = _project(points, _calibration())[0]
    static = _moving_metadata()
    static["velocity"] = np.zeros(6)
    static["frame_pose"] = static["pose"]
    np.testing.assert_allclose(_project(points, _calibration(), static)[0], global_uv, atol=2e-3)
    moving_but_global = _project(points, _calibration(direction=5), static | {
        "velocity": _moving_metadata()["velocity"]})[0]
    np.testing.assert_allclose(moving_but_global, global_uv, atol=1e-6)


def _uv_sum_gradients(points, calibration, metadata):
    points = tf.constant(points)
    with tf.GradientTape(persistent=True) as tape:
        tape.watch(points)
        uv, depth, _ = camera.project_points(points, calibration, metadata)
        sums = [tf.reduce_sum(uv[..., 0]), tf.reduce_sum(uv[..., 1]), tf.reduce_sum(depth)]
    return [tape.gradient(s, points).numpy() for s in sums]


@pytest.mark.parametrize("rolling", [False, True])
def test_gradients_match_central_finite_differences(rolling):
    calibration = _calibration(direction=4)
    metadata = _moving_metadata() if rolling else None
    points = _points_in_front(n=6, dtype=np.float64)
    grads = _uv_sum_gradients(points, calibration, metadata)  # [du, dv, ddepth], each [N, 3]
    h = 1e-4
    for k in range(3):  # each output depends on its own point only: perturb all at once
        step = np.zeros(3)
        step[k] = h
        plus = _project(points + step, calibration, metadata)
        minus = _project(points - step, calibration, metadata)
        numeric = [(plus[0][:, 0] - minus[0][:, 0]) / (2 * h),
                   (plus[0][:, 1] - minus[0][:, 1]) / (2 * h), (plus[1] - minus[1]) / (2 * h)]
        for analytic, fd in zip(grads, numeric):
            np.testing.assert_allclose(analytic[:, k], fd, rtol=1e-6, atol=1e-6)
    grads32 = _uv_sum_gradients(points.astype(np.float32), calibration, metadata)
    for g32, g64 in zip(grads32, grads):
        np.testing.assert_allclose(g32, g64, rtol=2e-3, atol=1e-3)


@pytest.mark.parametrize("metadata", [None, _moving_metadata()], ids=["global", "rolling"])
def test_points_behind_or_far_off_axis_are_invalid_but_finite(metadata):
    calibration = _calibration()
    p_cam = [[-5.0, 1.0, 0.0], [0.0, 0.0, 0.0], [-1e-9, 2.0, -1.0], [1e-30, 3.0, 1.0],
             [1.0, 30.0, 0.0], [0.5, -0.5, 40.0], [10.0, 0.0, 0.0]]
    points = _camera_to_vehicle(p_cam).astype(np.float32)
    uv, depth, valid = _project(points, calibration, metadata)
    np.testing.assert_array_equal(valid, [False] * 6 + [True])
    assert np.all(np.isfinite(uv)) and np.all(np.isfinite(depth))
    ref_uv, _, ref_valid = WaymoReference(calibration, metadata).project_all(points)
    np.testing.assert_array_equal(valid, ref_valid)
    # Behind the camera: Waymo's (-1, -1); radial factor out of bounds: pushed out of the image
    # (with a rolling shutter these points also fail the time equation, and Waymo's uv differs).
    np.testing.assert_array_equal(uv[0], [-1.0, -1.0])
    if metadata is None:
        np.testing.assert_allclose(uv[4:6], ref_uv[4:6], rtol=1e-4)
    assert np.all((uv[4:6, 0] < 0) | (uv[4:6, 0] > 1920) | (uv[4:6, 1] < 0) | (uv[4:6, 1] > 1280))
    for grad in _uv_sum_gradients(points, calibration, metadata):
        assert np.all(np.isfinite(grad))


def _stack(dicts):
    return {key: np.stack([np.asarray(d[key]) for d in dicts]) for key in dicts[0]}


def test_batched_equals_unbatched_and_input_kinds_agree():
    names = ("FRONT", "FRONT_LEFT", "SIDE_LEFT")
    calibrations = [_calibration(name) for name in names]
    calibrations[2]["rolling_shutter_direction"] = np.asarray(5)  # a global shutter in the mix
    metadatas = [_recentred_float32(_moving_metadata(name)) for name in names]
    points = np.stack([_points_in_front(name, n=8, seed=i) for i, name in enumerate(names)])
    batched = _project(points, _stack(calibrations), _stack(metadatas))
    for i in range(len(names)):
        single = _project(points[i], calibrations[i], metadatas[i])
        for b, s in zip(batched, single):
            np.testing.assert_allclose(b[i], s, atol=1e-4)
    # Shared calibration and metadata (no leading dims) with batched points.
    shared = _project(points[:2], calibrations[0], metadatas[0])
    for i in range(2):
        np.testing.assert_allclose(shared[0][i], _project(points[i], calibrations[0],
                                                          metadatas[0])[0], atol=1e-4)
    # Tensors, flat [16] matrices and Python numbers give the same as NumPy arrays.
    as_tensors = {key: tf.constant(value) for key, value in calibrations[0].items()}
    as_tensors["extrinsic"] = tf.reshape(as_tensors["extrinsic"], [16])
    as_tensors["width"] = int(calibrations[0]["width"])
    meta_tensors = {key: tf.constant(value) for key, value in metadatas[0].items()}
    meta_tensors["pose"] = tf.reshape(meta_tensors["pose"], [16])
    other = _project(tf.constant(points[0]), as_tensors, meta_tensors)
    for a, b in zip(other, _project(points[0], calibrations[0], metadatas[0])):
        np.testing.assert_array_equal(a, b)


def test_works_in_a_graph_with_unknown_batch_size():
    calibration, metadata = _calibration(), _recentred_float32(_moving_metadata())
    points = _points_in_front(n=5)

    @tf.function(input_signature=[tf.TensorSpec([None, None, 3], tf.float32)])
    def project(batch):
        return camera.project_points(batch, calibration, metadata)

    uv = project(tf.constant(points[None]))[0].numpy()
    np.testing.assert_allclose(uv[0], _project(points, calibration, metadata)[0], atol=1e-4)


def _with(d, key, value):
    d = dict(d)
    if value is None:
        del d[key]
    else:
        d[key] = value
    return d


_NAN_9 = np.full(9, np.nan)


@pytest.mark.parametrize("points, calibration, metadata, error, name", [
    (np.zeros((4, 2)), {}, None, ValueError, "points_vehicle"),
    (np.zeros(3), {}, None, ValueError, "points_vehicle"),
    (None, ("intrinsic", np.zeros(8)), None, ValueError, "calibration['intrinsic']"),
    (None, ("extrinsic", np.eye(4)[:3]), None, ValueError, "calibration['extrinsic']"),
    (None, ("width", None), None, ValueError, "width"),
    (None, ("intrinsic", _NAN_9), None, tf.errors.InvalidArgumentError,
     "calibration['intrinsic']"),
    (None, ("rolling_shutter_direction", np.asarray(0)), None, tf.errors.InvalidArgumentError,
     "calibration['rolling_shutter_direction']"),
    (None, ("height", np.asarray(0.0)), None, tf.errors.InvalidArgumentError,
     "calibration['height']"),
    (None, ("intrinsic", np.zeros((2, 9))), None, ValueError, "calibration['intrinsic']"),
    (None, {}, ("frame_pose", None), ValueError, "frame_pose"),
    (None, {}, ("velocity", np.zeros(5)), ValueError, "image_metadata['velocity']"),
    (None, {}, ("velocity", np.array([0, 0, 0, np.nan, 0, 0])),
     tf.errors.InvalidArgumentError, "image_metadata['velocity']"),
    (None, {}, ("pose", np.zeros((3, 3))), ValueError, "image_metadata['pose']"),
])
def test_bad_inputs_raise_errors_naming_the_input(points, calibration, metadata, error, name):
    points = _points_in_front(n=3)[None].repeat(3, 0) if points is None else points
    good_calibration = _calibration()
    calibration = _with(good_calibration, *calibration) if calibration else good_calibration
    if metadata:
        metadata = _with(_moving_metadata(), *metadata)
    with pytest.raises(error, match=name.replace("[", r"\[").replace("]", r"\]")):
        camera.project_points(points, calibration, metadata)


def test_the_camera_group_projects_as_its_two_parts_and_names_a_missing_key():
    calibration, metadata = _calibration(), _recentred_float32(_moving_metadata())
    points = _points_in_front(n=5)
    group = {**calibration, **metadata}
    assert sorted(group) == sorted(camera.CAMERA_KEYS)
    for got, want in zip(camera.project_into_image(points, group),
                         camera.project_points(points, calibration, metadata)):
        np.testing.assert_array_equal(got.numpy(), want.numpy())
    with pytest.raises(ValueError, match=r"camera: missing keys \['frame_pose'\]"):
        camera.project_into_image(points, {k: v for k, v in group.items() if k != "frame_pose"})


def test_camera_projection_layer():
    layer = CameraProjection()
    calibration, metadata = _calibration(), _recentred_float32(_moving_metadata())
    points = _points_in_front(n=5)[None]
    batch_camera = {key: value[None] for key, value in {**calibration, **metadata}.items()}
    expected = _project(points, {key: batch_camera[key] for key in camera.CALIBRATION_KEYS},
                        {key: batch_camera[key] for key in camera.IMAGE_METADATA_KEYS})
    for got, want in zip(layer(points, batch_camera), expected):
        np.testing.assert_array_equal(got.numpy(), want)
    # No autocast: float64 points project in float64.
    assert layer(points.astype(np.float64), batch_camera)[0].dtype == tf.float64
    assert not layer.weights
    restored = keras.saving.deserialize_keras_object(keras.saving.serialize_keras_object(layer))
    assert isinstance(restored, CameraProjection)
    assert restored.get_config() == layer.get_config()
    # Symbolic use in a functional model.
    inputs = {key: keras.Input(value.shape[1:], dtype=str(value.dtype), name=key)
              for key, value in {"points": points, **batch_camera}.items()}
    camera_in = {key: inputs[key] for key in camera.CAMERA_KEYS}
    model = keras.Model(inputs, CameraProjection()(inputs["points"], camera_in))
    outputs = model({"points": points, **batch_camera})
    np.testing.assert_allclose(outputs[0].numpy(), expected[0], atol=1e-4)
