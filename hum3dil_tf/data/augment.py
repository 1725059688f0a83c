"""Training augmentation of one example (a dict of `decoding.decode_example`, vehicle frame).

Horizontal flip with a consistent camera (`flip_example`): the scene is mirrored in the
camera's x-z plane, i.e. camera-frame y -> -y. With E the extrinsic (camera -> vehicle) and
S = diag(1, -1, 1, 1), a vehicle-frame point p goes to M p, M = E S E⁻¹, so the camera sees
(x, -y, z) and the normalized u = -y/x flips sign while v and r² stay. In Waymo's lens model
(docs/conventions.md) u_px = f_u (u d + 2 p1 u v + p2 (r² + 2u²)) + c_u and
v_px = f_v (v d + p1 (r² + 2v²) + 2 p2 u v) + c_v; keeping the extrinsic and setting
c_u -> width - c_u and p2 -> -p2 then gives u_px -> width - u_px and v_px unchanged exactly,
with the image origin at its top-left corner. So: the crop is flipped, its box becomes
x -> width - x (min and max swapped), 2D keypoints u -> width - u, and points, 3D joints and
the box centre go through M; the box heading follows its forward direction through M.
Left and right trade places (keypoints.FLIP_INDEX, both orders), and a left -> right rolling
shutter becomes right -> left (2 <-> 4).

Ego motion is mirrored exactly for Waymo's first-order model: the world is mirrored by
F M F⁻¹ (F = frame_pose, which stays), the camera-image pose becomes F M F⁻¹ · pose · M, the
vehicle's angular velocity (vehicle frame) becomes -A ω (A = M's rotation part, ω a
pseudo-vector), and the vehicle velocity is chosen so that the camera's velocity, lever arm
included, is mirrored. A rolling-shutter projection of the flipped example is then the flip
of the original's.

M is a vertical mirror when the camera has no roll; WOD cameras roll by about 0.5°, so the
mirrored scene leans by twice that (its box stays upright: the heading is taken from the
mirrored forward direction projected on the ground). Points and joints move together, so the
labels stay exact for the inputs.

Jitter (`augment_example`): Gaussian noise on the points (m), and brightness, contrast and
saturation of the crop (kept in [0, 1]). Random choices are stateless, from `seed`.
"""

import tensorflow as tf

from hum3dil_tf.keypoints import FLIP_INDEX

LEFT_TO_RIGHT, RIGHT_TO_LEFT = 2, 4


def _transform_points(matrix, points):
    """Points [..., 3] through the affine [4, 4] matrix [A b; 0 1]: A p + b."""
    matrix = tf.cast(matrix, points.dtype)
    return tf.tensordot(points, matrix[:3, :3], [[-1], [1]]) + matrix[:3, 3]


def _mirrored_motion(mirror, extrinsic, frame_pose, pose, velocity):
    """The camera-image pose [4, 4] and velocity [6] (v global, ω vehicle frame) of the world
    mirrored by `mirror` (vehicle frame, [4, 4]); all float64 (module docstring)."""
    mirror_global = frame_pose @ mirror @ tf.linalg.inv(frame_pose)
    mirrored_pose = mirror_global @ pose @ mirror
    lever_arm, omega = extrinsic[:3, 3], velocity[3:]
    camera_velocity = velocity[:3] + tf.linalg.matvec(pose[:3, :3],
                                                      tf.linalg.cross(omega, lever_arm))
    mirrored_omega = -tf.linalg.matvec(mirror[:3, :3], omega)
    mirrored_velocity = (tf.linalg.matvec(mirror_global[:3, :3], camera_velocity)
                         - tf.linalg.matvec(mirrored_pose[:3, :3],
                                            tf.linalg.cross(mirrored_omega, lever_arm)))
    return mirrored_pose, tf.concat([mirrored_velocity, mirrored_omega], 0)


def _mirrored_box(mirror, box_3d):
    """Box [7] (float64) mirrored by `mirror`: centre moved, heading of the mirrored forward."""
    heading = box_3d[6]
    forward = tf.stack([tf.cos(heading), tf.sin(heading), tf.zeros_like(heading)])
    forward = tf.linalg.matvec(mirror[:3, :3], forward)
    return tf.concat([_transform_points(mirror, box_3d[:3]), box_3d[3:6],
                      [tf.atan2(forward[1], forward[0])]], 0)


def flip_example(example):
    """The example mirrored left-right through its camera (module docstring)."""
    camera = example["camera"]
    extrinsic = tf.cast(camera["extrinsic"], tf.float64)
    mirror_camera = tf.linalg.diag(tf.constant([1.0, -1.0, 1.0, 1.0], tf.float64))
    mirror = extrinsic @ mirror_camera @ tf.linalg.inv(extrinsic)
    pose, velocity = _mirrored_motion(
        mirror, extrinsic, tf.cast(camera["frame_pose"], tf.float64),
        tf.cast(camera["pose"], tf.float64), tf.cast(camera["velocity"], tf.float64))
    box_3d = _mirrored_box(mirror, tf.cast(example["box_3d"], tf.float64))

    width = camera["width"]
    x_min, y_min, x_max, y_max = tf.unstack(example["crop_box"])
    intrinsic = camera["intrinsic"]
    flipped_intrinsic = tf.tensor_scatter_nd_update(
        intrinsic, [[2], [7]], tf.stack([width - intrinsic[2], -intrinsic[7]]))
    keypoints_2d = tf.gather(example["keypoints_2d"], FLIP_INDEX)
    direction = camera["rolling_shutter_direction"]
    swapped = tf.where(direction == LEFT_TO_RIGHT, RIGHT_TO_LEFT,
                       tf.where(direction == RIGHT_TO_LEFT, LEFT_TO_RIGHT, direction))

    flipped = dict(example)
    flipped.update(
        image=tf.image.flip_left_right(example["image"]),
        crop_box=tf.stack([width - x_max, y_min, width - x_min, y_max]),
        box_2d=_flipped_box_2d(example["box_2d"], width),
        points=_transform_points(mirror, example["points"]),
        box_3d=tf.cast(box_3d, example["box_3d"].dtype),
        camera=dict(camera, intrinsic=flipped_intrinsic,
                    rolling_shutter_direction=tf.cast(swapped, direction.dtype),
                    pose=tf.cast(pose, camera["pose"].dtype),
                    velocity=tf.cast(velocity, camera["velocity"].dtype)),
        keypoints_3d=_transform_points(mirror, tf.gather(example["keypoints_3d"], FLIP_INDEX)),
        keypoints_3d_visibility=tf.gather(example["keypoints_3d_visibility"], FLIP_INDEX),
        keypoints_2d=tf.stack([width - keypoints_2d[:, 0], keypoints_2d[:, 1]], axis=-1),
        keypoints_2d_visibility=tf.gather(example["keypoints_2d_visibility"], FLIP_INDEX),
    )
    return flipped


def jitter_colour(image, seed, brightness_delta, contrast_delta, saturation_delta):
    """Random brightness (± brightness_delta), contrast and saturation (factors in
    [1 - delta, 1 + delta]) of an image [H, W, 3] in [0, 1]; the result is clipped to [0, 1]."""
    brightness_seed, contrast_seed, saturation_seed = tf.unstack(
        tf.random.experimental.stateless_split(seed, 3))
    image = tf.image.stateless_random_brightness(image, brightness_delta, brightness_seed)
    if contrast_delta > 0:
        image = tf.image.stateless_random_contrast(
            image, 1.0 - contrast_delta, 1.0 + contrast_delta, contrast_seed)
    if saturation_delta > 0:
        image = tf.image.stateless_random_saturation(
            image, 1.0 - saturation_delta, 1.0 + saturation_delta, saturation_seed)
    return tf.clip_by_value(image, 0.0, 1.0)


def augment_example(example, seed, flip_probability=0.5, point_jitter_m=0.01,
                    brightness_delta=0.1, contrast_delta=0.2, saturation_delta=0.2):
    """The example flipped (with flip_probability), its points jittered (Gaussian, standard
    deviation point_jitter_m, m) and its colours jittered (jitter_colour); seed: shape-[2]
    integer tensor (stateless: the same seed gives the same result)."""
    flip_seed, points_seed, colour_seed = tf.unstack(
        tf.random.experimental.stateless_split(seed, 3))
    flip = tf.random.stateless_uniform([], flip_seed) < flip_probability
    example = tf.cond(flip, lambda: flip_example(example), lambda: dict(example))
    points = example["points"]
    example["points"] = points + point_jitter_m * tf.random.stateless_normal(
        tf.shape(points), points_seed, dtype=points.dtype)
    example["image"] = jitter_colour(example["image"], colour_seed, brightness_delta,
                                     contrast_delta, saturation_delta)
    return example


def _flipped_box_2d(box_2d, width):
    """A camera box [x_min, y_min, x_max, y_max] (px) mirrored about the image's centre line."""
    x_min, y_min, x_max, y_max = tf.unstack(box_2d)
    return tf.stack([width - x_max, y_min, width - x_min, y_max])
