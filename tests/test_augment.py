"""Training augmentation: the flip keeps the camera consistent; jitter is seeded and bounded."""

import math

import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import camera, geometry, rig
from hum3dil_tf.data import schema
from hum3dil_tf.data.augment import augment_example, flip_example
from hum3dil_tf.keypoints import FLIP_INDEX

MOVING = np.array([8.0, -1.5, 0.2, 0.02, -0.01, 0.4])  # m/s global, rad/s vehicle frame


def level(extrinsic):
    """The extrinsic with the camera's roll removed (its y axis made horizontal)."""
    forward = extrinsic[:3, 0] * [1, 1, 0]
    forward /= np.linalg.norm(forward)
    left = np.cross([0, 0, 1], forward)
    level_extrinsic = extrinsic.copy()
    level_extrinsic[:3, :3] = np.stack([forward, left, np.cross(forward, left)], axis=1)
    return level_extrinsic


def make_example(seed=0, num_points=50, direction=None, velocity=MOVING, extrinsic=None):
    """An example dict (decoding.decode_example's keys) of a person in front of FRONT;
    keypoints_2d are the global-shutter projection of keypoints_3d."""
    rng = np.random.default_rng(seed)
    front = rig.load_rig()["cameras"]["FRONT"]
    meta = front["example_image_metadata"]
    extrinsic = front["extrinsic"] if extrinsic is None else extrinsic
    centre = extrinsic[:3, 3] + 6.0 * extrinsic[:3, 0] + [0.0, 0.8, 0.0]
    centre[2] = 0.9
    heading = 0.7
    c, s = math.cos(heading), math.sin(heading)
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    half_size = np.array([0.4, 0.3, 0.9])
    points = rng.uniform(-half_size, half_size, (num_points, 3)) @ rotation.T + centre
    joints = rng.uniform(-half_size, half_size, (14, 3)) @ rotation.T + centre
    width, height = float(front["width"]), float(front["height"])
    calibration = dict(intrinsic=front["intrinsic"], extrinsic=extrinsic, width=width,
                       height=height, rolling_shutter_direction=5)
    uv_px = camera.project_points(joints, calibration)[0].numpy()
    # The schema re-centres poses on the frame's vehicle and times on pose_timestamp.
    recentred = schema.recentre(dict(meta, frame_pose=rig.load_rig()["frame_pose"]))
    f32 = lambda value: tf.constant(value, tf.float32)  # noqa: E731
    return {
        "id": tf.constant(b"person"),
        "image": f32(rng.uniform(0, 1, (16, 8, 3))),
        "crop_box": f32([800.0, 500.0, 880.0, 700.0]),
        "box_2d": f32([810.0, 510.0, 870.0, 690.0]),
        "points": f32(points), "box_3d": f32([*centre, 0.8, 0.6, 1.8, heading]),
        "camera": {
            "intrinsic": f32(front["intrinsic"]), "extrinsic": f32(extrinsic),
            "width": f32(width), "height": f32(height),
            "rolling_shutter_direction": tf.constant(
                front["rolling_shutter_direction"] if direction is None else direction,
                tf.int32),
            **{name: tf.cast(value, tf.float32) for name, value in recentred.items()},
            "velocity": f32(velocity)},
        "keypoints_3d": f32(joints),
        "keypoints_3d_visibility": tf.constant(rng.integers(0, 3, 14), tf.int32),
        "keypoints_2d": f32(uv_px),
        "keypoints_2d_visibility": tf.constant(rng.integers(0, 3, 14), tf.int32),
    }


def global_shutter_of(example):
    """The calibration of example's camera, taken as a global shutter without motion."""
    calibration = {key: example["camera"][key] for key in camera.CALIBRATION_KEYS}
    return dict(calibration, rolling_shutter_direction=5)


def test_flipped_joints_project_onto_the_flipped_keypoints():
    example = make_example()
    flipped = flip_example(example)
    uv_px, _, valid = camera.project_points(flipped["keypoints_3d"], global_shutter_of(flipped))
    assert valid.numpy().all()
    np.testing.assert_allclose(uv_px, flipped["keypoints_2d"], atol=2e-3)
    # Left and right trade places; u is mirrored.
    width = example["camera"]["width"].numpy()
    original = example["keypoints_2d"].numpy()
    np.testing.assert_allclose(flipped["keypoints_2d"][:, 0], width - original[FLIP_INDEX, 0])
    np.testing.assert_array_equal(flipped["keypoints_2d"][:, 1], original[FLIP_INDEX, 1])
    np.testing.assert_array_equal(flipped["keypoints_3d_visibility"],
                                  example["keypoints_3d_visibility"].numpy()[list(FLIP_INDEX)])
    np.testing.assert_array_equal(flipped["keypoints_2d_visibility"],
                                  example["keypoints_2d_visibility"].numpy()[list(FLIP_INDEX)])


@pytest.mark.parametrize("direction", [1, 2, 3, 4])
def test_flip_mirrors_the_rolling_shutter_projection(direction):
    example = make_example(direction=direction)
    flipped = flip_example(example)
    assert flipped["camera"]["rolling_shutter_direction"] == {2: 4, 4: 2}.get(direction,
                                                                              direction)
    uv_px, _, valid = camera.project_into_image(example["points"], example["camera"])
    flipped_uv_px, _, flipped_valid = camera.project_into_image(flipped["points"],
                                                                flipped["camera"])
    assert valid.numpy().all() and flipped_valid.numpy().all()
    calibration = {key: example["camera"][key] for key in camera.CALIBRATION_KEYS}
    global_uv_px, _, _ = camera.project_points(example["points"], calibration)  # no motion
    assert np.abs(global_uv_px - uv_px).max() > 1.0  # the motion matters here
    width = example["camera"]["width"].numpy()
    np.testing.assert_allclose(flipped_uv_px[:, 0], width - uv_px[:, 0], atol=1e-2)
    np.testing.assert_allclose(flipped_uv_px[:, 1], uv_px[:, 1], atol=1e-2)


def test_flip_mirrors_image_crop_box_and_intrinsic():
    example = make_example()
    flipped = flip_example(example)
    np.testing.assert_array_equal(flipped["image"], example["image"].numpy()[:, ::-1])
    width = example["camera"]["width"].numpy()
    np.testing.assert_allclose(flipped["crop_box"], [width - 880.0, 500.0, width - 800.0, 700.0])
    np.testing.assert_allclose(flipped["box_2d"], [width - 870.0, 510.0, width - 810.0, 690.0])
    intrinsic = example["camera"]["intrinsic"].numpy()
    expected = intrinsic.copy()
    expected[2], expected[7] = width - intrinsic[2], -intrinsic[7]
    np.testing.assert_allclose(flipped["camera"]["intrinsic"], expected)
    for key in ("extrinsic", "frame_pose", "width", "height"):
        np.testing.assert_array_equal(flipped["camera"][key], example["camera"][key])
    np.testing.assert_array_equal(flipped["id"], example["id"])


def test_flip_twice_is_the_identity():
    example = make_example()
    twice = flip_example(flip_example(example))
    # The heading is taken on the ground, which the rolled FRONT camera's mirror is not
    # quite perpendicular to (module docstring): it comes back within 1e-3 rad.
    np.testing.assert_allclose(twice["box_3d"][6], example["box_3d"][6], atol=1e-3)
    twice["box_3d"] = tf.concat([twice["box_3d"][:6], example["box_3d"][6:]], 0)
    def close(got, want):
        if want.dtype.is_floating:
            np.testing.assert_allclose(got, want, atol=1e-4)
        else:
            np.testing.assert_array_equal(got, want)
    tf.nest.map_structure(close, twice, example)


def test_flip_with_a_level_camera_mirrors_the_box_frame():
    """With no camera roll the mirror is vertical: in the box frame, y -> -y exactly."""
    front = rig.load_rig()["cameras"]["FRONT"]
    example = make_example(extrinsic=level(front["extrinsic"]))
    flipped = flip_example(example)
    for key, order in (("points", slice(None)), ("keypoints_3d", list(FLIP_INDEX))):
        box = geometry.vehicle_to_box(example[key], example["box_3d"]).numpy()[order]
        flipped_box = geometry.vehicle_to_box(flipped[key], flipped["box_3d"]).numpy()
        np.testing.assert_allclose(flipped_box, box * [1, -1, 1], atol=1e-4)
    np.testing.assert_allclose(flipped["box_3d"][2:6], example["box_3d"][2:6], atol=1e-5)


def test_augment_example_is_seeded_and_bounded():
    example = make_example(num_points=4000)
    seed = tf.constant([1, 2], tf.int64)
    a = augment_example(example, seed, point_jitter_m=0.05)
    b = augment_example(example, seed, point_jitter_m=0.05)
    c = augment_example(example, tf.constant([1, 3], tf.int64), point_jitter_m=0.05)
    tf.nest.map_structure(np.testing.assert_array_equal, a, b)
    assert not np.array_equal(a["points"], c["points"])
    for augmented in (a, c):
        image = augmented["image"].numpy()
        assert image.min() >= 0.0 and image.max() <= 1.0
        assert not np.allclose(image, example["image"]) and not np.allclose(
            image, example["image"].numpy()[:, ::-1])

    kept = augment_example(example, seed, flip_probability=0.0, point_jitter_m=0.05)
    noise = (kept["points"] - example["points"]).numpy()
    assert abs(noise.std() - 0.05) < 0.005 and abs(noise.mean()) < 0.005
    np.testing.assert_array_equal(kept["keypoints_2d"], example["keypoints_2d"])

    always = augment_example(example, seed, flip_probability=1.0, point_jitter_m=0.0,
                             brightness_delta=0.0, contrast_delta=0.0, saturation_delta=0.0)
    flipped = flip_example(example)
    tf.nest.map_structure(np.testing.assert_array_equal, always, flipped)
