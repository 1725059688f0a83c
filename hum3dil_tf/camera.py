"""Waymo's camera model in TensorFlow (docs/conventions.md): lens distortion and rolling shutter.

Differentiable and batched. Frames are WOD's: vehicle and camera x forward, y left, z up;
image u right, v down, full-image pixels from the top-left corner. The lens, the validity rule
and the rolling-shutter solver follow Waymo's `wdl_limited/camera/camera_model.cc`:

* lens: u = -y/x, v = -z/x, r² = u² + v², d = 1 + k1 r² + k2 r⁴ + k3 r⁶,
  u_px = f_u (u d + 2 p1 u v + p2 (r² + 2u²)) + c_u,
  v_px = f_v (v d + p1 (r² + 2v²) + 2 p2 u v) + c_v.
  A point is valid when x > 0 and d is within [0.8, 1.2]. Otherwise uv is still finite and
  Waymo's: (-1, -1) behind the camera; for d out of range, the point's direction pushed out to
  the image diagonal, c + (u, v) / r · hypot(width, height).
* rolling shutter: the camera pose at time t (s after pose_timestamp) is extrapolated to first
  order from `pose`, the vehicle's velocity (global) and angular velocity (vehicle frame), with
  the lever arm of the camera on the vehicle: camera-from-global rotation (I - t[ω_cam]×)·R₀,
  camera position c₀ + t·(v + ω × arm). A point is seen at the t where the readout line reaches
  it; like Waymo, line time is linear in the undistorted coordinate along the readout direction
  (u for left/right, v for top/bottom), 0 at the principal point, and the readout spans the
  undistorted coordinates of the two image edges. The scalar equation in t is solved by
  NEWTON_STEPS unrolled Newton steps from t = 0 (exact derivative), so gradients flow. A point
  whose final time residual exceeds 0.1 s (Waymo's divergence check) is invalid. Waymo stops
  its Newton steps once the residual is within 1e-5 s and uses an approximate derivative; at
  that tolerance both reach the same point to well within 0.01 px.
* global shutter (rolling_shutter_direction 5): no motion, through the image's own pose like
  Waymo's, camera-from-vehicle (pose · extrinsic)⁻¹ · frame_pose; without image metadata (any
  direction), extrinsic alone.
* poses are composed in float64 into the frame-vehicle -> camera transform before the
  per-point work, which runs in the dtype of the points (float32 stays precise with raw WOD
  poses and UNIX times, as long as those arrive as float64 or re-centred as in the schema).

Normalized coordinates saturate at ±MAX_NORMALIZED (89.94° off axis) so that every output and
gradient stays finite. image_to_crop_px maps full-image pixels to those of a resized crop.
"""

import tensorflow as tf
from tensorflow_graphics.geometry.transformation import rotation_matrix_3d

CALIBRATION_KEYS = ("intrinsic", "extrinsic", "width", "height", "rolling_shutter_direction")
IMAGE_METADATA_KEYS = ("pose", "velocity", "pose_timestamp", "shutter", "camera_trigger_time",
                       "camera_readout_done_time", "frame_pose")
# One camera image's calibration and image metadata: the `camera` group that examples and the
# model's inputs carry (docs/CONTRACTS.md); project_into_image splits it.
CAMERA_KEYS = CALIBRATION_KEYS + IMAGE_METADATA_KEYS

TOP_TO_BOTTOM, LEFT_TO_RIGHT, BOTTOM_TO_TOP, RIGHT_TO_LEFT, GLOBAL_SHUTTER = 1, 2, 3, 4, 5
MIN_RADIAL_DISTORTION, MAX_RADIAL_DISTORTION = 0.8, 1.2
NEWTON_STEPS = 4
UNDISTORTION_STEPS = 20  # Waymo's maximum for its fixed-point undistortion
MAX_TIME_RESIDUAL_S = 0.1
MAX_CAPTURE_TIME_S = 1.0  # Newton iterates are kept within ±1 s of pose_timestamp
MIN_NEWTON_SLOPE = 0.1  # guards Newton steps of invalid points; valid points have a slope near 1
MIN_DEPTH_M = 1e-6  # divisor floor for x; points with x <= 0 are invalid anyway
MAX_NORMALIZED = 1e3


def _tensor(value, name, inner_shape, batch_shape, expected):
    """value as a finite float64 tensor [*lead, *inner_shape], lead = () or batch_shape."""
    tensor = tf.cast(tf.convert_to_tensor(value, dtype_hint=tf.float64), tf.float64)
    shape, inner = tensor.shape, len(inner_shape)
    if shape.rank is None or shape.rank < inner or shape[shape.rank - inner:] != inner_shape:
        raise ValueError(f"{name}: expected shape {expected}, got {shape}")
    lead = shape[:shape.rank - inner]
    if lead.rank and not lead.is_compatible_with(batch_shape):
        raise ValueError(f"{name}: expected leading dims {batch_shape} (those of "
                         f"points_vehicle [..., N, 3]) or none, got shape {shape}")
    return tf.debugging.assert_all_finite(tensor, f"{name}: expected finite values")


def _transform(value, name, batch_shape):
    """A rigid transform [..., 4, 4] or [..., 16] (row-major) as (rotation, translation)."""
    shape = tf.convert_to_tensor(value).shape
    if shape.rank is not None and shape.rank >= 2 and shape[-2:] == (4, 4):
        matrix = _tensor(value, name, (4, 4), batch_shape, "[..., 4, 4] or [..., 16]")
    else:
        flat = _tensor(value, name, (16,), batch_shape, "[..., 4, 4] or [..., 16]")
        matrix = tf.reshape(flat, tf.concat([tf.shape(flat)[:-1], [4, 4]], 0))
    return matrix[..., :3, :3], matrix[..., :3, 3]


def _require(tensor, condition, message):
    """tensor, once `condition` holds everywhere (else InvalidArgumentError with message)."""
    with tf.control_dependencies([tf.debugging.Assert(tf.reduce_all(condition), [message])]):
        return tf.identity(tensor)


def _missing(group, values, keys):
    missing = [key for key in keys if key not in values]
    if missing:
        raise ValueError(f"{group}: missing keys {missing}; expected keys {list(keys)}")


def _parse_calibration(calibration, batch_shape):
    _missing("calibration", calibration, CALIBRATION_KEYS)
    name = "calibration['{}']".format
    intrinsic = _tensor(calibration["intrinsic"], name("intrinsic"), (9,), batch_shape,
                        "[..., 9] (f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3)")
    intrinsic = _require(intrinsic, intrinsic[..., :2] > 0,
                         f"{name('intrinsic')}: expected f_u, f_v > 0")
    out = {"intrinsic": intrinsic,
           "extrinsic": _transform(calibration["extrinsic"], name("extrinsic"), batch_shape)}
    for key in ("width", "height"):
        size = _tensor(calibration[key], name(key), (), batch_shape, "[...]")
        out[key] = _require(size, size > 0, f"{name(key)}: expected > 0")
    key = "rolling_shutter_direction"
    direction = _tensor(calibration[key], name(key), (), batch_shape, "[...]")
    direction = _require(
        direction, (direction == tf.round(direction)) & (direction >= TOP_TO_BOTTOM)
        & (direction <= GLOBAL_SHUTTER),
        f"{name(key)}: expected 1 (top->bottom), 2 (left->right), 3 (bottom->top), "
        f"4 (right->left) or 5 (global)")
    out[key] = tf.cast(direction, tf.int32)
    return out


def _parse_metadata(metadata, batch_shape):
    _missing("image_metadata", metadata, IMAGE_METADATA_KEYS)
    name = "image_metadata['{}']".format
    out = {key: _transform(metadata[key], name(key), batch_shape)
           for key in ("pose", "frame_pose")}
    out["velocity"] = _tensor(metadata["velocity"], name("velocity"), (6,), batch_shape,
                              "[..., 6] (v_x, v_y, v_z, w_x, w_y, w_z)")
    for key in ("pose_timestamp", "shutter", "camera_trigger_time", "camera_readout_done_time"):
        out[key] = _tensor(metadata[key], name(key), (), batch_shape, "[...]")
    return out


def _invert(rotation, translation):
    rotation_t = rotation_matrix_3d.inverse(rotation)
    return rotation_t, -tf.linalg.matvec(rotation_t, translation)


def _compose(a, b):
    """The rigid transform a∘b (apply b, then a); each a (rotation, translation) pair."""
    return tf.linalg.matmul(a[0], b[0]), tf.linalg.matvec(a[0], b[1]) + a[1]


def _skew(vector):
    """[..., 3, 3] matrix [v]× with [v]× w = v × w."""
    x, y, z = tf.unstack(vector, axis=-1)
    zero = tf.zeros_like(x)
    return tf.stack([tf.stack([zero, -z, y], -1), tf.stack([z, zero, -x], -1),
                     tf.stack([-y, x, zero], -1)], -2)


def _undistort(u_px, v_px, intrinsic):
    """Undistorted normalized (u, v) [..., K] of pixels (u_px, v_px) [..., K] (Waymo's fixed
    point iteration); intrinsic [..., 9]."""
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = tf.unstack(intrinsic[..., None, :], axis=-1)
    u_distorted, v_distorted = (u_px - c_u) / f_u, (v_px - c_v) / f_v

    def step(u, v):
        r2 = u * u + v * v
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return ((u_distorted - 2.0 * p1 * u * v - p2 * (r2 + 2.0 * u * u)) / radial,
                (v_distorted - p1 * (r2 + 2.0 * v * v) - 2.0 * p2 * u * v) / radial)

    # A graph loop, not 20 unrolled steps: a third of a traced model's ops were these (only
    # calibration flows through them, so no gradient is built for them).
    return tf.while_loop(lambda u, v: True, step, (u_distorted, v_distorted),
                         maximum_iterations=UNDISTORTION_STEPS)


def _rolling_shutter_motion(calibration, metadata):
    """Per-camera float64 terms of the moving camera (see the module docstring).

    Returns a dict: `rotation` [..., 3, 3] and `translation` [..., 3], camera (at pose_timestamp)
    from the frame's vehicle frame; the camera's `velocity` [..., 3] (m/s) and angular velocity
    `omega` [..., 3] (rad/s) in that camera frame; `readout_s_per_unit` [...] (s per unit of
    undistorted coordinate along the readout, signed by its direction); `pose_offset_s` [...]
    (pose_timestamp minus the exposure time of the principal point's line); `horizontal` [...]
    (bool, the readout runs along u). Global-shutter cameras get no motion.
    """
    extrinsic, pose = calibration["extrinsic"], metadata["pose"]
    camera0_from_global = _invert(*_compose(pose, extrinsic))
    rotation, translation = _compose(camera0_from_global, metadata["frame_pose"])
    velocity_global, omega_vehicle = metadata["velocity"][..., :3], metadata["velocity"][..., 3:]
    # Lever arm: the camera sits at extrinsic's translation on the turning vehicle.
    lever_arm_vehicle = tf.linalg.matvec(_skew(omega_vehicle), extrinsic[1])
    velocity = tf.linalg.matvec(camera0_from_global[0],
                                velocity_global + tf.linalg.matvec(pose[0], lever_arm_vehicle))
    omega = tf.linalg.matvec(extrinsic[0], omega_vehicle, transpose_a=True)

    direction = calibration["rolling_shutter_direction"]
    horizontal = (direction == LEFT_TO_RIGHT) | (direction == RIGHT_TO_LEFT)
    reverse = (direction == BOTTOM_TO_TOP) | (direction == RIGHT_TO_LEFT)
    width, height = calibration["width"], calibration["height"]
    intrinsic = calibration["intrinsic"]
    extent_px = tf.where(horizontal, width, height)
    principal_px = tf.where(horizontal, intrinsic[..., 2], intrinsic[..., 3])
    principal_line = tf.where(reverse, extent_px - principal_px, principal_px) / extent_px
    readout_s = (metadata["camera_readout_done_time"] - metadata["camera_trigger_time"]
                 - metadata["shutter"])
    principal_after_trigger_s = 0.5 * metadata["shutter"] + readout_s * principal_line
    pose_offset_s = (metadata["pose_timestamp"] - metadata["camera_trigger_time"]
                     - principal_after_trigger_s)
    # The readout spans the undistorted coordinates of the first and the last line, taken
    # across the middle of the image: pixels [..., 2].
    zero = tf.zeros_like(width)
    edge_u_px = tf.where(horizontal[..., None], tf.stack([zero, width], -1),
                         0.5 * tf.stack([width, width], -1))
    edge_v_px = tf.where(horizontal[..., None], 0.5 * tf.stack([height, height], -1),
                         tf.stack([zero, height], -1))
    edge_u, edge_v = _undistort(edge_u_px, edge_v_px, intrinsic)
    edge = tf.where(horizontal[..., None], edge_u, edge_v)
    span = edge[..., 1] - edge[..., 0]
    readout_s_per_unit = tf.where(reverse, -readout_s, readout_s) / span

    is_global = direction == GLOBAL_SHUTTER
    return {
        "rotation": rotation,
        "translation": translation,
        "velocity": tf.where(is_global[..., None], tf.zeros_like(velocity), velocity),
        "omega": tf.where(is_global[..., None], tf.zeros_like(omega), omega),
        "readout_s_per_unit": tf.where(is_global, tf.zeros_like(span), readout_s_per_unit),
        "pose_offset_s": tf.where(is_global, tf.zeros_like(span), pose_offset_s),
        "horizontal": horizontal,
    }


def _normalized(point):
    """(u, v) = (-y/x, -z/x) [...] of camera-frame points [..., 3], saturated (module doc)."""
    x = tf.maximum(point[..., 0], MIN_DEPTH_M)
    u = tf.clip_by_value(-point[..., 1] / x, -MAX_NORMALIZED, MAX_NORMALIZED)
    v = tf.clip_by_value(-point[..., 2] / x, -MAX_NORMALIZED, MAX_NORMALIZED)
    return x, u, v


def _moving_point(point0, t_s, velocity, omega_skew):
    """The point [..., N, 3] in the camera frame at time t_s [..., N], and its time derivative.

    point0: the point in the camera frame at pose_timestamp; velocity [..., 1, 3] and
    omega_skew [..., 3, 3] ([ω]×) of the camera, in that frame.
    """
    t_s = t_s[..., None]
    moved = point0 - t_s * velocity
    turned = tf.linalg.matmul(moved, omega_skew, transpose_b=True)  # ω × moved
    point = moved - t_s * turned
    rate = -velocity - turned + t_s * tf.linalg.matmul(velocity, omega_skew, transpose_b=True)
    return point, rate


def _capture_point(point0, motion):
    """Solves for the time each point is exposed (module docstring).

    point0 [..., N, 3]: points in the camera frame at pose_timestamp; motion: the terms of
    _rolling_shutter_motion in point0's dtype. Returns the points in the camera frame at their
    exposure time [..., N, 3] and the final residual of the time equation [..., N] (s).
    """
    velocity = motion["velocity"][..., None, :]
    omega_skew = _skew(motion["omega"])
    readout_s_per_unit = motion["readout_s_per_unit"][..., None]
    pose_offset_s = motion["pose_offset_s"][..., None]
    horizontal = motion["horizontal"][..., None]

    def residual_and_slope(t_s):
        point, rate = _moving_point(point0, t_s, velocity, omega_skew)
        x, u, v = _normalized(point)
        coordinate = tf.where(horizontal, u, v)
        coordinate_rate = tf.where(horizontal, -rate[..., 1] - u * rate[..., 0],
                                   -rate[..., 2] - v * rate[..., 0]) / x
        residual = t_s - readout_s_per_unit * coordinate + pose_offset_s
        return point, residual, 1.0 - readout_s_per_unit * coordinate_rate

    t_s = tf.zeros_like(point0[..., 0])
    for _ in range(NEWTON_STEPS):
        _, residual, slope = residual_and_slope(t_s)
        step = residual / tf.maximum(slope, MIN_NEWTON_SLOPE)
        t_s = tf.clip_by_value(t_s - step, -MAX_CAPTURE_TIME_S, MAX_CAPTURE_TIME_S)
    point, residual, _ = residual_and_slope(t_s)
    return point, residual


def _image(point, intrinsic, width, height):
    """Pixels uv_px [..., N, 2] of camera-frame points [..., N, 3], and whether x > 0 and the
    radial factor is within Waymo's bounds [..., N]; intrinsic [..., 9], width, height [...]."""
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = tf.unstack(intrinsic[..., None, :], axis=-1)
    _, u, v = _normalized(point)
    r2 = u * u + v * v
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    in_bounds = (radial >= MIN_RADIAL_DISTORTION) & (radial <= MAX_RADIAL_DISTORTION)
    u_px = f_u * (u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u)) + c_u
    v_px = f_v * (v * radial + p1 * (r2 + 2.0 * v * v) + 2.0 * p2 * u * v) + c_v
    # Out of bounds (then r2 > 0), Waymo pushes the direction out to the image diagonal.
    diagonal_px = tf.sqrt(width * width + height * height)[..., None]
    scale = diagonal_px / tf.sqrt(tf.where(in_bounds, tf.ones_like(r2), r2))
    u_px = tf.where(in_bounds, u_px, c_u + u * scale)
    v_px = tf.where(in_bounds, v_px, c_v + v * scale)
    in_front = point[..., 0] > 0
    behind_px = -tf.ones_like(u_px)
    uv_px = tf.stack([tf.where(in_front, u_px, behind_px), tf.where(in_front, v_px, behind_px)],
                     axis=-1)
    return uv_px, in_front & in_bounds


# No tensor-dependent Python control flow here: AutoGraph need not convert it (saves seconds of
# tracing in every tf.function that projects).
@tf.autograph.experimental.do_not_convert
def project_points(points_vehicle, calibration, image_metadata=None):
    """Projects points into the image with Waymo's camera model (module docstring).

    Args:
      points_vehicle: [..., N, 3] points in the frame's vehicle frame (m); NumPy or tensor.
        The projection runs in its dtype (float32 unless float64 is given).
      calibration: dict of CALIBRATION_KEYS: `intrinsic` [..., 9] (f_u, f_v, c_u, c_v, k1, k2,
        p1, p2, k3), `extrinsic` [..., 4, 4] or [..., 16] (camera -> vehicle, row-major),
        `width`, `height` [...] (px), `rolling_shutter_direction` [...] (1 top->bottom,
        2 left->right, 3 bottom->top, 4 right->left, 5 global).
      image_metadata: None for a global shutter with extrinsic alone, or a dict of
        IMAGE_METADATA_KEYS: `pose` [..., 4, 4] or [..., 16] (vehicle -> global at
        pose_timestamp), `velocity` [..., 6] (v_x, v_y, v_z m/s global, w_x, w_y, w_z rad/s
        vehicle frame), `pose_timestamp`, `shutter`, `camera_trigger_time`,
        `camera_readout_done_time` [...] (s; only differences are used), `frame_pose`
        (vehicle -> global at the frame time, the frame of points_vehicle). Cameras with
        rolling_shutter_direction 5 project through pose and extrinsic, without motion.
      The leading dims [...] of each field are those of points_vehicle, or none (shared).

    Returns:
      uv_px [..., N, 2] (full-image px), depth_m [..., N] (x in the camera frame) and
      valid [..., N] (bool: x > 0, radial factor in [0.8, 1.2], time equation solved).
      Invalid points get finite, Waymo-defined uv (module docstring) and finite gradients.

    Raises:
      ValueError: a missing key or a wrong static shape, naming the input.
      tf.errors.InvalidArgumentError: a NaN or infinity, non-positive f_u, f_v, width or
        height, or a rolling_shutter_direction outside 1..5, naming the input.
    """
    points = tf.convert_to_tensor(points_vehicle)
    if not points.dtype.is_floating:
        points = tf.cast(points, tf.float32)
    if points.shape.rank is None or points.shape.rank < 2 or points.shape[-1] != 3:
        raise ValueError(f"points_vehicle: expected shape [..., N, 3], got {points.shape}")
    points = tf.debugging.assert_all_finite(points, "points_vehicle: expected finite values")
    batch_shape = points.shape[:-2]
    calibration = _parse_calibration(calibration, batch_shape)

    def cast(tensor):
        return tf.cast(tensor, points.dtype) if tensor.dtype.is_floating else tensor

    def transform(rotation, translation):  # [..., 3, 3], [..., 3] -> points [..., N, 3]
        return (tf.linalg.matmul(points, cast(rotation), transpose_b=True)
                + cast(translation)[..., None, :])

    if image_metadata is None:
        point = transform(*_invert(*calibration["extrinsic"]))
        solved = True
    else:
        metadata = _parse_metadata(image_metadata, batch_shape)
        motion = {key: cast(value)
                  for key, value in _rolling_shutter_motion(calibration, metadata).items()}
        point, residual_s = _capture_point(
            transform(motion["rotation"], motion["translation"]), motion)
        solved = tf.abs(residual_s) <= MAX_TIME_RESIDUAL_S
    uv_px, lens_valid = _image(point, cast(calibration["intrinsic"]),
                               cast(calibration["width"]), cast(calibration["height"]))
    return uv_px, point[..., 0], lens_valid & solved


def project_into_image(points_vehicle, camera_inputs):
    """project_points with one camera group: camera_inputs, a dict of CAMERA_KEYS (an
    example's or the model inputs' `camera`), is split into its calibration and image
    metadata here, the one place that splits it. Raises ValueError naming a missing key."""
    _missing("camera", camera_inputs, CAMERA_KEYS)
    return project_points(points_vehicle,
                          {key: camera_inputs[key] for key in CALIBRATION_KEYS},
                          {key: camera_inputs[key] for key in IMAGE_METADATA_KEYS})


def image_to_crop_px(uv_px, crop_box, crop_width_px, crop_height_px):
    """Full-image px [B, N, 2] -> px of the crop crop_box [B, 4] (x_min, y_min, x_max, y_max in
    full-image px) resized to crop_width_px x crop_height_px. An empty crop box raises an
    InvalidArgumentError naming crop_box."""
    origin, size = crop_box[:, None, :2], crop_box[:, None, 2:] - crop_box[:, None, :2]
    check = tf.debugging.assert_positive(
        size, message="crop_box: expected x_max > x_min and y_max > y_min")
    with tf.control_dependencies([check]):
        scale = tf.constant([crop_width_px, crop_height_px], uv_px.dtype) / size
    return (uv_px - origin) * scale
