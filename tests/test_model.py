"""The HUM3DIL model on tiny configs: shapes, ablations, save/load, padding, training."""

import dataclasses
import json
import os
import re

import keras
import numpy as np
import pytest
import tensorflow as tf

from conftest import tiny_model_config
from hum3dil_tf import summary
from hum3dil_tf.camera import CAMERA_KEYS, image_to_crop_px, project_into_image
from hum3dil_tf.config import DataConfig, ModelConfig, TrainConfig, get_preset
from hum3dil_tf.geometry import box_to_vehicle
from hum3dil_tf.model import HUM3DIL, build_model, dummy_inputs
from hum3dil_tf.rig import load_rig
from hum3dil_tf.run import RunError, load_model, load_task
from hum3dil_tf.task import HUM3DILTask

TINY = dataclasses.replace(
    get_preset("small"), crop_height_px=32, crop_width_px=16, max_points=64,
    unet_filters=(4, 8, 16), feature_dim=8, fourier_dim=16, embed_dim=16, num_layers=1,
    num_heads=2, mlp_dim=32)
BOX_SIZE_M = np.array([0.6, 0.6, 1.8])


def _front_camera(batch_size):
    """The rig's FRONT camera and its image metadata, re-centred as the schema does."""
    rig = load_rig()
    camera = rig["cameras"]["FRONT"]
    meta = camera["example_image_metadata"]
    origin = rig["frame_pose"][:3, 3]
    pose, frame_pose = meta["pose"].copy(), rig["frame_pose"].copy()
    pose[:3, 3] -= origin
    frame_pose[:3, 3] -= origin
    t0 = meta["pose_timestamp"]
    values = {
        "intrinsic": camera["intrinsic"], "extrinsic": camera["extrinsic"],
        "width": camera["width"], "height": camera["height"],
        "rolling_shutter_direction": camera["rolling_shutter_direction"],
        "pose": pose, "velocity": meta["velocity"], "pose_timestamp": 0.0,
        "shutter": meta["shutter"], "camera_trigger_time": meta["camera_trigger_time"] - t0,
        "camera_readout_done_time": meta["camera_readout_done_time"] - t0,
        "frame_pose": frame_pose}
    return {key: tf.constant(np.broadcast_to(value, (batch_size, *np.shape(value))),
                             tf.int32 if key == "rolling_shutter_direction" else tf.float32)
            for key, value in values.items()}  # the camera group (camera.CAMERA_KEYS)


def pedestrian_batch(config, num_points, batch_size=2, seed=0):
    """(inputs, labels): pedestrians about 10 m in front of the FRONT camera, num_points real
    points each (padded to config.max_points with zeros), random images, labels from random
    joints (vehicle frame)."""
    rng = np.random.default_rng(seed)
    camera = _front_camera(batch_size)
    box_3d = np.zeros([batch_size, 7])
    box_3d[:, 0] = 11.5 + rng.uniform(-1, 1, batch_size)
    box_3d[:, 1] = rng.uniform(-1, 1, batch_size)
    box_3d[:, 2] = 0.9
    box_3d[:, 3:6] = BOX_SIZE_M
    box_3d[:, 6] = rng.uniform(-np.pi, np.pi, batch_size)
    box_3d = tf.constant(box_3d, tf.float32)
    points = np.zeros([batch_size, config.max_points, 3])
    points[:, :num_points] = rng.uniform(-0.5, 0.5, [batch_size, num_points, 3]) * BOX_SIZE_M
    mask = np.zeros([batch_size, config.max_points])
    mask[:, :num_points] = 1
    corners = np.stack(np.meshgrid(*[[-0.5, 0.5]] * 3), -1).reshape(8, 3) * BOX_SIZE_M
    corners_px, _, _ = project_into_image(box_to_vehicle(
        tf.constant(np.broadcast_to(corners, [batch_size, 8, 3]), tf.float32), box_3d), camera)
    crop_box = tf.concat([tf.reduce_min(corners_px, 1) - 10, tf.reduce_max(corners_px, 1) + 10],
                         axis=-1)
    points_vehicle = box_to_vehicle(tf.constant(points, tf.float32), box_3d)
    inputs = dict(camera=camera, crop_box=crop_box, box_3d=box_3d,
                  points_vehicle=tf.where(mask[..., None] > 0, points_vehicle, 0.0),
                  points_mask=tf.constant(mask, tf.float32),
                  image=tf.constant(rng.uniform(size=[batch_size, config.crop_height_px,
                                                     config.crop_width_px, 3]), tf.float32))
    joints_box = tf.constant(rng.uniform(-0.5, 0.5, [batch_size, 14, 3]) * BOX_SIZE_M,
                             tf.float32)
    joints_vehicle = box_to_vehicle(joints_box, box_3d)
    joints_px, _, _ = project_into_image(joints_vehicle, camera)
    labels = {"keypoints_3d": joints_vehicle, "keypoints_2d": joints_px,
              "keypoints_3d_visibility": tf.fill([batch_size, 14], 2),
              "keypoints_2d_visibility": tf.fill([batch_size, 14], 2)}
    return inputs, labels


def test_pedestrian_points_project_into_the_crop():
    inputs, _ = pedestrian_batch(TINY, 40)
    model = HUM3DIL(TINY)
    uv_px, _, valid = model.camera_projection(inputs["points_vehicle"], inputs["camera"])
    crop_px = image_to_crop_px(uv_px, inputs["crop_box"], TINY.crop_width_px,
                               TINY.crop_height_px).numpy()[:, :40]
    assert np.all(valid.numpy()[:, :40])
    assert np.all((crop_px >= 0) & (crop_px <= [TINY.crop_width_px, TINY.crop_height_px]))


@pytest.mark.parametrize("changes", [
    {}, {"use_rgb": False}, {"use_depth": False}, {"use_rff": False},
    {"backbone": "pointnet"}, {"backbone": "pointnet++"}], ids=str)
def test_output_shapes_of_each_ablation(changes):
    config = dataclasses.replace(TINY, **changes)
    inputs, _ = pedestrian_batch(config, 40)
    outputs = HUM3DIL(config)(inputs)
    assert outputs["keypoints_3d_box"].shape == (2, 14, 3)
    assert outputs["keypoints_3d"].shape == (2, 14, 3)
    assert outputs["keypoints_2d"].shape == (2, 14, 2)
    assert outputs["keypoints_2d_valid"].dtype == tf.bool
    for value in outputs.values():
        assert np.all(np.isfinite(tf.cast(value, tf.float32).numpy()))
    np.testing.assert_allclose(
        outputs["keypoints_3d"].numpy(),
        box_to_vehicle(outputs["keypoints_3d_box"], inputs["box_3d"]).numpy(), atol=1e-5)


def test_bad_configs_and_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="use_rgb and use_depth"):
        HUM3DIL(dataclasses.replace(TINY, use_rgb=False, use_depth=False))
    with pytest.raises(ValueError, match="crop_width_px: 20 is not divisible by 8"):
        HUM3DIL(dataclasses.replace(TINY, crop_width_px=20))  # 2^3: three U-Net widths
    model = build_model(TINY)
    inputs = dummy_inputs(TINY, 1)
    with pytest.raises(ValueError, match="missing keys.*box_3d"):
        model({k: v for k, v in inputs.items() if k != "box_3d"})
    no_pose = {k: v for k, v in inputs["camera"].items() if k != "pose"}
    with pytest.raises(ValueError, match=r"inputs\['camera'\]: missing keys \['pose'\]"):
        model(dict(inputs, camera=no_pose))
    with pytest.raises(ValueError, match=r"image: expected shape \[B, 32, 16, 3\]"):
        model(dict(inputs, image=tf.zeros([1, 16, 16, 3])))
    with pytest.raises(tf.errors.InvalidArgumentError, match="crop_box"):
        model(dict(inputs, crop_box=tf.constant([[10.0, 10.0, 10.0, 50.0]])))


def test_paper_preset_parameter_count_matches_the_paper():
    counts = summary.component_params(build_model(get_preset("paper")))
    assert counts["unet"] == summary.PAPER_PARAMS["unet"]
    assert counts["head"] == summary.PAPER_PARAMS["head"]
    for name in ("transformer", "total"):
        assert abs(counts[name] / summary.PAPER_PARAMS[name] - 1) < 0.005
    assert counts["point_tokens"] == 3 * 128 // 2  # the fixed Fourier frequencies B
    assert counts["pose_prior"] == 14 * 3
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")


def test_summary_json(capsys):
    summary.main(["--preset", "paper", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert report["preset"] == "paper" and report["backbone"] == "transformer"
    assert report["unet_params"] == report["paper_unet_params"] == 2_095_392
    assert report["paper_head_params"] == 771
    assert report["paper_transformer_params"] == 3_229_696
    assert abs(report["transformer_params"] / 3_229_696 - 1) < 0.005
    assert report["paper_total_params"] == 5_325_859
    assert abs(report["total_params"] / 5_325_859 - 1) < 0.005
    components = report["components"]
    names = ("unet", "point_tokens", "transformer", "head", "pose_prior")
    assert set(components) == {*names, "total"}
    assert report["total_params"] == components["total"]["params"] == sum(
        report[f"{name}_params"] for name in names)
    assert components["unet"]["relative_difference"] == 0.0
    for name in ("unet", "transformer", "head"):
        assert components[name]["params"] == report[f"{name}_params"]
        assert components[name]["paper_params"] == report[f"paper_{name}_params"]
    assert components["point_tokens"]["paper_params"] is None


def test_summary_json_of_another_backbone(capsys):
    summary.main(["--preset", "small", "--backbone", "pointnet", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert report["backbone"] == "pointnet" and "transformer_params" not in report
    assert report["total_params"] == sum(
        report[f"{name}_params"] for name in ("unet", "point_tokens", "pointnet", "head",
                                              "pose_prior"))


def test_keras_save_load_round_trip(tmp_path):
    model = build_model(TINY)
    inputs, _ = pedestrian_batch(TINY, 40)
    path = tmp_path / "model.keras"
    model.save(path)
    loaded = keras.models.load_model(path)
    assert type(loaded) is HUM3DIL and loaded.config == TINY and not loaded.compiled
    expected, got = model(inputs), loaded(inputs)
    for key in expected:
        np.testing.assert_array_equal(got[key].numpy(), expected[key].numpy())


def test_task_save_load_round_trip(tmp_path):
    task = HUM3DILTask(build_model(TINY), lambda_2d=0.5)
    task.compile(optimizer=keras.optimizers.Adam(1e-3))
    inputs, _ = pedestrian_batch(TINY, 40)
    path = tmp_path / "task.keras"
    task.save(path)
    loaded = keras.models.load_model(path)
    assert type(loaded.network) is HUM3DIL and loaded.network.config == TINY
    assert loaded.lambda_2d == 0.5 and loaded.training_loss.lambda_2d == 0.5
    # compile built the optimizer of the built task (not its first step), so its state is
    # saved and loads whole.
    assert len(loaded.optimizer.variables) == len(task.optimizer.variables) > 2
    expected, got = task(inputs), loaded(inputs)
    for key in expected:
        np.testing.assert_array_equal(got[key].numpy(), expected[key].numpy())


@pytest.mark.parametrize("argument", ["loss", "loss_weights", "metrics", "weighted_metrics"])
def test_task_compile_refuses_a_loss_or_metrics_of_its_own(argument):
    task = HUM3DILTask(build_model(TINY))
    with pytest.raises(ValueError, match=f"{argument}: a HUM3DILTask's loss and metrics"):
        task.compile(optimizer="adam", **{argument: ["mae"]})


def test_configs_round_trip_through_json():
    for config in (TINY, get_preset("paper"), TrainConfig(lambda_2d=0.5),
                   DataConfig(frac_3d=0.5, augment=True)):
        assert type(config).from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with pytest.raises(ValueError, match="num_joints: not a field of ModelConfig"):
        ModelConfig.from_dict(dict(TINY.to_dict(), num_joints=14))


def test_padding_does_not_change_the_joints():
    config_512 = dataclasses.replace(TINY, max_points=512)
    config_1024 = dataclasses.replace(TINY, max_points=1024)
    model_512, model_1024 = build_model(config_512), build_model(config_1024)
    model_1024.set_weights(model_512.get_weights())
    inputs_512, _ = pedestrian_batch(config_512, 300)
    inputs_1024, _ = pedestrian_batch(config_1024, 300)
    np.testing.assert_array_equal(inputs_512["points_vehicle"].numpy(),
                                  inputs_1024["points_vehicle"].numpy()[:, :512])
    joints_512 = model_512(inputs_512)["keypoints_3d_box"].numpy()
    joints_1024 = model_1024(inputs_1024)["keypoints_3d_box"].numpy()
    np.testing.assert_allclose(joints_1024, joints_512, atol=1e-5)
    # Nor what the padding rows hold: the model zeroes them in the box frame.
    mask = inputs_512["points_mask"][..., None] > 0
    elsewhere = dict(inputs_512, points_vehicle=tf.where(
        mask, inputs_512["points_vehicle"], tf.constant([11.0, 0.5, 1.0])))
    np.testing.assert_array_equal(model_512(elsewhere)["keypoints_3d_box"].numpy(), joints_512)


def test_every_trainable_weight_gets_a_gradient():
    model = build_model(TINY)
    inputs, labels = pedestrian_batch(TINY, 40)
    with tf.GradientTape() as tape:
        terms = HUM3DILTask(model).training_loss.terms(labels, model(inputs, training=True))
    gradients = tape.gradient(terms["loss"], model.trainable_variables)
    for variable, gradient in zip(model.trainable_variables, gradients):
        assert gradient is not None, variable.path
        largest = np.abs(gradient.numpy()).max()
        if variable.path.endswith("attention/key/bias"):
            # Softmax ignores a shift shared by all keys, and q . b_key is one: the key bias
            # has no gradient but rounding noise.
            assert largest < 1e-6, variable.path
        elif re.search(r"unet/(stem_conv|(down|up)_\d+_conv_\d+)/bias$", variable.path):
            # These convolutions feed a BatchNorm, which subtracts the batch mean in training:
            # their biases (there for the paper's parameter count) get rounding noise only.
            assert largest < 1e-6, variable.path
        else:
            assert largest > 1e-6, variable.path


def test_training_lowers_the_loss_and_test_step_reports_mpjpe():
    keras.utils.set_random_seed(0)  # the initial weights (else those of the tests before)
    task = HUM3DILTask(build_model(TINY))
    task.compile(optimizer=keras.optimizers.Adam(3e-3))
    inputs, labels = pedestrian_batch(TINY, 40, batch_size=4)
    history = task.fit(inputs, labels, batch_size=4, epochs=20, verbose=0).history
    assert set(history) == {"loss", "loss_3d", "loss_2d", "mpjpe_3d_cm"}
    assert history["loss"][-1] < 0.7 * history["loss"][0]
    task.reset_metrics()
    results = task.test_step((inputs, labels))
    outputs = task.network(inputs)
    errors_m = np.linalg.norm(outputs["keypoints_3d"].numpy()
                              - labels["keypoints_3d"].numpy(), axis=-1)
    np.testing.assert_allclose(results["mpjpe_3d_cm"].numpy(), 100 * errors_m.mean(), rtol=1e-4)
    np.testing.assert_allclose(results["loss_3d"].numpy(), errors_m.mean(), rtol=1e-4)


def test_train_step_scales_the_loss_for_a_loss_scale_optimizer():
    # The LossScaleOptimizer divides the gradients by its scale: the same step as plain SGD
    # only when train_step scaled the loss (optimizer.scale_loss) before the gradients.
    # Eager steps: the arithmetic of one step is what is tested, not its tracing (the test
    # above trains in graph mode).
    inputs, labels = pedestrian_batch(TINY, 40)
    weights = []
    for optimizer in (keras.optimizers.SGD(0.1),
                      keras.optimizers.LossScaleOptimizer(keras.optimizers.SGD(0.1))):
        keras.utils.set_random_seed(0)
        task = HUM3DILTask(build_model(TINY))
        task.compile(optimizer=optimizer, run_eagerly=True)
        task.train_on_batch(inputs, labels)
        weights.append(task.network.get_weights())
    for plain, scaled in zip(*weights):
        np.testing.assert_allclose(scaled, plain, rtol=1e-5, atol=1e-7)


# Written by the training code before the network and its task were apart (commit 6e846f6):
# tiny_model_config(), seed 0, HUM3DIL compiled with Adam(1e-3) and HUM3DILLoss(0.3), two
# train_on_batch steps on pedestrian_batch(config, 40); the .npz holds that batch (x/, y/), the
# model's outputs on it (out/) and the optimizer's iterations.
BEFORE_TASK = os.path.join(os.path.dirname(__file__), "data", "checkpoint_before_task")


def _stored(stored, prefix):
    """The tensors of the .npz `stored` whose names start with prefix, by the rest of the name."""
    return {key[len(prefix):]: tf.constant(stored[key]) for key in stored.files
            if key.startswith(prefix)}


def _current_inputs(stored):
    """The stored batch, written in the inputs and labels of its version (points and 3D
    joints in the box frame, the camera keys beside the others), in those of this one."""
    x, y = _stored(stored, "x/"), _stored(stored, "y/")
    mask = x["points_mask"][..., None] > 0
    points_vehicle = tf.where(mask, box_to_vehicle(x.pop("points_box"), x["box_3d"]), 0.0)
    x = dict({key: x[key] for key in ("image", "crop_box", "box_3d", "points_mask")},
             points_vehicle=points_vehicle, camera={key: x[key] for key in CAMERA_KEYS})
    y["keypoints_3d"] = box_to_vehicle(y.pop("keypoints_3d_box"), x["box_3d"])
    return x, y


def test_a_checkpoint_written_before_the_task_loads_as_its_network_with_its_outputs():
    stored = np.load(BEFORE_TASK + ".npz")
    network = load_model(BEFORE_TASK + ".keras")
    assert type(network) is HUM3DIL and network.config == tiny_model_config()
    outputs = network(_current_inputs(stored)[0])
    # The points reach the model in the vehicle frame now: the same outputs but for float32
    # rounding of the frame change (about 1 um at 10 m).
    for key, atol in (("keypoints_3d_box", 1e-5), ("keypoints_3d", 1e-5),
                      ("keypoints_2d", 1e-3)):
        np.testing.assert_allclose(outputs[key].numpy(), stored[f"out/{key}"], rtol=0, atol=atol)
    np.testing.assert_array_equal(outputs["keypoints_2d_valid"], stored["out/keypoints_2d_valid"])


def test_a_checkpoint_written_before_the_task_resumes_with_its_lambda_and_optimizer():
    stored = np.load(BEFORE_TASK + ".npz")
    task = load_task(BEFORE_TASK + ".keras")
    assert type(task) is HUM3DILTask and task.lambda_2d == 0.3
    assert int(task.optimizer.iterations.numpy()) == int(stored["iterations"]) == 2
    fresh = HUM3DILTask(build_model(tiny_model_config()))
    fresh.compile(optimizer=keras.optimizers.Adam(1e-3))
    assert len(task.optimizer.variables) == len(fresh.optimizer.variables) > 2
    assert any(np.abs(np.asarray(v)).max() > 0 for v in task.optimizer.variables[2:])  # moments
    x, y = _current_inputs(stored)
    logs = task.train_on_batch(x, y, return_dict=True)
    assert int(task.optimizer.iterations.numpy()) == 3 and np.isfinite(logs["loss"])


def test_a_network_file_cannot_resume_a_run(tmp_path):
    path = str(tmp_path / "network.keras")
    build_model(TINY).save(path)
    assert type(load_model(path)) is HUM3DIL
    with pytest.raises(RunError, match="network.keras: holds a network without its training "
                                       "state"):
        load_task(path)
