"""The synthetic dataset: determinism, schema, labels, splits, sensors and conventions."""

import collections
import dataclasses
import json
import pathlib

import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import camera, geometry_np, keypoints, rig as rig_lib, rigs
from hum3dil_tf.data import schema, show
from hum3dil_tf.data.synthetic import (__main__ as cli, bicycle, body, camera_rays, ego,
                                       generator, labels, lidar, materials, raycast)

SEED = 7
NUM = 32
CONFIG = dataclasses.replace(generator.SyntheticConfig(), val_frac=0.25, test_frac=0.25,
                             examples_per_subject=4, examples_per_shard=10,
                             train_mix=(10, 3, 3))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    info = generator.generate_dataset(str(root), NUM, SEED, workers=1, config=CONFIG,
                                      progress=False)
    return root, info, _read(root)


def _read(root):
    """{split: [example as NumPy arrays]} of the dataset at root."""
    return {split: [{k: v.numpy() for k, v in schema.parse_example(r).items()}
                    for r in tf.data.TFRecordDataset(schema.split_files(str(root), split))]
            for split in schema.SPLITS}


def _all(examples):
    return [e for split in schema.SPLITS for e in examples[split]]


def _distances_m(examples):
    """[n] distance of each example's box centre from the TOP LiDAR (m, ground plane)."""
    laser_xy = rig_lib.load_rig()["lasers"]["TOP"]["extrinsic"][:2, 3]
    return np.array([np.linalg.norm(e["box/3d"][:2] - laser_xy) for e in _all(examples)])


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(pathlib.Path(root).rglob("*"))
            if p.is_file()}


def test_a_small_dataset_is_made_without_a_worker_pool(tmp_path, monkeypatch):
    asked = []

    def recorded(specs, seed, config, workers):
        asked.append(workers)
        return iter(())

    monkeypatch.setattr(generator, "serialized_examples", recorded)
    for num in (generator.POOL_MIN_EXAMPLES - 1, generator.POOL_MIN_EXAMPLES):
        generator.generate_dataset(str(tmp_path / str(num)), num, SEED, config=CONFIG,
                                   progress=False)
    assert asked == [1, 2]


def test_same_bytes_for_a_seed_whatever_the_workers(dataset, tmp_path):
    root, _, _ = dataset
    generator.generate_dataset(str(tmp_path / "two"), NUM, SEED, workers=2, config=CONFIG,
                               progress=False)
    assert _files(root) == _files(tmp_path / "two")
    generator.generate_dataset(str(tmp_path / "other"), 4, SEED + 1, workers=1,
                               config=dataclasses.replace(CONFIG, val_frac=0.0, test_frac=0.0),
                               progress=False)
    other = _files(tmp_path / "other")[pathlib.Path("train/train-00000-of-00001.tfrecord")]
    assert other != _files(root)[pathlib.Path("train/train-00000-of-00002.tfrecord")]


def test_every_field_respects_the_schema(dataset):
    root, info, examples = dataset
    for example in _all(examples):
        for name, (kind, length) in schema.FEATURES.items():
            value = example[name]
            if length is None:
                assert value.ndim == 2 and value.shape[1] == 3, name
            elif length > 1:
                assert value.shape == (length,), name
            if kind == schema.FLOAT:
                assert np.all(np.isfinite(value)), name
        width, height = example["camera/width"], example["camera/height"]
        crop, box_2d = example["image/crop_box"], example["box/2d"]
        assert 0 <= crop[0] < crop[2] <= width and 0 <= crop[1] < crop[3] <= height
        assert np.all(box_2d[:2] >= crop[:2]) and np.all(box_2d[2:] <= crop[2:])
        image = tf.io.decode_jpeg(example["image/encoded"]).numpy()
        assert image.shape[2] == 3 and max(image.shape[:2]) <= CONFIG.max_crop_side_px
        crop_aspect = (crop[2] - crop[0]) / (crop[3] - crop[1])
        assert abs(image.shape[1] / image.shape[0] - crop_aspect) < 0.1 * crop_aspect + 0.05
        for name in ("keypoints/2d_visibility", "keypoints/3d_visibility"):
            assert set(example[name]) <= {0, 1, 2}
        assert example["camera/name"] == rig_lib.CAMERA_IDS[example["id"].decode().split("/")[-1]]
        assert example["camera/timing"][0] == 0.0  # the schema re-centres times
        box = example["box/3d"]
        assert 0.2 < box[3] < 2.5 and 0.2 < box[4] < 2.5 and 0.9 < box[5] < 2.2
        points = example["lidar/points"]
        assert geometry_np.inside_box(points, box, CONFIG.box_margin_m + 1e-4).all()
    assert json.loads((root / "dataset.json").read_text())["source"] == "synthetic"
    assert info["counts"]["train"]["examples"] == len(examples["train"])


def test_visible_labelled_keypoints_lie_in_the_crop(dataset):
    """The exact keypoints (annotated ones can stray past the crop's edge)."""
    _, _, examples = dataset
    labelled = 0
    for example in _all(examples):
        visible = example["keypoints/2d_visibility_clean"] == keypoints.VISIBLE
        uv = example["keypoints/2d_clean"].reshape(14, 2)[visible]
        crop = example["image/crop_box"]
        assert np.all((uv >= crop[:2]) & (uv <= crop[2:]))
        labelled += visible.sum()
    assert labelled > 5 * len(_all(examples))


def test_keypoints_project_onto_the_body_and_points_onto_the_crop(dataset):
    """Exact 3D keypoints (where both labels exist) project to the exact 2D keypoints, and the
    LiDAR points on the person fall inside the crop: one camera model and one frame for all."""
    _, _, examples = dataset
    # traced once for any number of points: eager, the rolling-shutter solve costs seconds here
    project = tf.function(camera.project_into_image, reduce_retracing=True)
    for example in examples["val"] + examples["test"]:
        camera_inputs = show.camera_of(example)
        joints = example["keypoints/3d_clean"].reshape(14, 3)[:13].astype(np.float64)
        uv = project(joints, camera_inputs)[0].numpy()
        labelled = example["keypoints/2d_visibility_clean"][:13] > 0
        np.testing.assert_allclose(
            uv[labelled], example["keypoints/2d_clean"].reshape(14, 2)[:13][labelled], atol=0.05)
        # Points in the box proper and off the ground (the enlarged box also holds ground).
        points = example["lidar/points"].astype(np.float64)
        box = example["box/3d"]
        local = geometry_np.vehicle_to_box(points, box)
        points = points[geometry_np.inside_box(points, box) & (local[:, 2] > 0.1 - box[5] / 2)]
        uv, _, valid = (t.numpy() for t in project(points, camera_inputs))
        size = np.array([example["camera/width"], example["camera/height"]])
        uv = uv[valid]
        uv = uv[np.all((uv >= 0) & (uv < size), axis=1)]
        crop = example["image/crop_box"]
        if len(uv) >= 10:
            assert np.all((uv >= crop[:2]) & (uv <= crop[2:]), axis=1).mean() > 0.9


def test_mean_points_fall_with_distance():
    """A standing person straight ahead, ground and laser only: fewer points farther away."""
    rig = rigs.read_rig("waymo")
    rng = np.random.default_rng(0)
    posed = body.build_body(body.sample_subject(rng), body.Pose("standing", angles={}))
    grey = materials.Material("plain", np.ones((1, 3)), np.zeros((1, 4)))
    ground = raycast.GroundPlane(0.0, grey)
    counts = []
    for distance in (4.0, 8.0, 16.0, 32.0):
        person = body.placed(posed, np.pi, [distance + 4.0, 0.0, 0.0])
        box = generator._box_3d(posed, np.pi, np.array([distance + 4.0, 0.0, 0.0]))
        counts.append(len(lidar.scan(person.solids() + [ground], list(rig.lidars.values()), box,
                                     [0], 0.15)))
    assert all(a > b for a, b in zip(counts, counts[1:])), counts
    assert counts[-1] > 10


def test_points_fall_with_distance_in_the_dataset(dataset):
    _, _, examples = dataset
    distance = _distances_m(examples)
    count = np.array([len(e["lidar/points"]) for e in _all(examples)])
    near = distance < np.median(distance)
    assert count[near].mean() > 2 * count[~near].mean()
    assert 2.0 <= distance.min() and distance.max() <= 45.5


def _shoulder_pixels(heading):
    """Image u of the left and right shoulder of a person 8 m ahead of FRONT, turned to heading."""
    front = rigs.read_rig("waymo").camera("FRONT")
    posed = body.build_body(body.sample_subject(np.random.default_rng(1)),
                            body.Pose("standing", angles={}))
    person = body.placed(posed, heading, [10.0, 0.0, 0.0])
    calib = front.calibration()
    meta = ego.image_metadata(front, ego.Ego(0.0, 0.0, 0.0))
    uv, _, valid = camera.project_points(person.camera_keypoints(), calib, meta)
    assert valid.numpy().all()
    names = keypoints.CAMERA_NAMES
    return uv.numpy()[names.index("left_shoulder"), 0], uv.numpy()[names.index("right_shoulder"), 0]


def test_left_and_right_are_the_persons_own():
    """Seen from behind, a person's left is on the image's left; from the front, on its right."""
    left, right = _shoulder_pixels(heading=0.0)  # facing away from the car
    assert left < right - 10
    left, right = _shoulder_pixels(heading=np.pi)  # facing the car
    assert left > right + 10


def test_left_and_right_in_the_dataset(dataset):
    _, _, examples = dataset
    checked = 0
    names = keypoints.CAMERA_NAMES
    left, right = names.index("left_shoulder"), names.index("right_shoulder")
    for example in _all(examples):  # the exact labels
        if not (example["keypoints/2d_visibility_clean"][[left, right]] > 0).all():
            continue
        box = example["box/3d_clean"]
        to_camera = example["camera/extrinsic"].reshape(4, 4)[:2, 3] - box[:2]
        facing = np.array([np.cos(box[6]), np.sin(box[6])]) @ to_camera / np.linalg.norm(to_camera)
        uv = example["keypoints/2d_clean"].reshape(14, 2)
        if facing < -0.7:  # seen from behind
            assert uv[left, 0] < uv[right, 0]
            checked += 1
        elif facing > 0.7:  # seen from the front
            assert uv[left, 0] > uv[right, 0]
            checked += 1
    assert checked >= 3


def test_label_mix_and_splits_by_subject(dataset):
    _, info, examples = dataset
    subjects = {split: {e["subject_id"] for e in examples[split]} for split in schema.SPLITS}
    assert not subjects["train"] & subjects["val"]
    assert not subjects["train"] & subjects["test"]
    assert not subjects["val"] & subjects["test"]
    for split in ("val", "test"):
        for example in examples[split]:
            assert example["keypoints/2d_visibility"].any()
            assert example["keypoints/3d_visibility"].any()
    kinds = collections.Counter((bool(e["keypoints/2d_visibility"].any()),
                                 bool(e["keypoints/3d_visibility"].any()))
                                for e in examples["train"])
    counts = info["counts"]["train"]
    assert kinds[(True, False)] == counts["with_2d"] - counts["with_both"]
    assert kinds[(False, True)] == counts["with_3d"] - counts["with_both"]
    assert kinds[(True, True)] == counts["with_both"] > 0
    for example in examples["train"]:
        if not example["keypoints/3d_visibility"].any():
            assert not example["keypoints/3d"].any()


def test_default_mix_is_whkp():
    specs = labels.plan(149_683, 0, 0.0, 0.0, 8)
    counts = labels.counts(specs)["train"]
    assert counts == {"examples": 149_683, "with_2d": 144_866, "with_3d": 9_472,
                      "with_both": 4_655, "cyclists": 0}
    small = labels.counts(labels.plan(20, 0, 0.1, 0.1, 4))
    assert small["train"]["with_3d"] >= 2 and small["train"]["with_both"] >= 1
    assert small["val"]["with_both"] == small["val"]["examples"] == 2


def test_pixel_rays_invert_project_points():
    rig = rigs.read_rig("waymo")
    rng = np.random.default_rng(0)
    motion = ego.Ego(speed_mps=15.0, yaw_rate_rad_s=0.3, heading_rad=0.4)
    for name in ("FRONT", "SIDE_LEFT"):
        calib = rig.camera(name).calibration()
        meta = ego.to_global(ego.image_metadata(rig.camera(name), motion),
                             ego.sample_global_offset(rng))
        u = rng.uniform(0, calib["width"], 50)
        v = rng.uniform(0, calib["height"], 50)
        origins, directions = camera_rays.pixel_rays(u, v, calib, meta)
        depth = rng.uniform(2.0, 40.0, 50)
        uv, depth_m, valid = camera.project_points(origins + depth[:, None] * directions, calib,
                                                   meta)
        assert valid.numpy().all()
        np.testing.assert_allclose(uv.numpy(), np.stack([u, v], -1), atol=1e-3)
        np.testing.assert_allclose(depth_m.numpy(), depth, rtol=1e-6)


def test_ray_casting_hits_the_analytic_surfaces():
    material = materials.Material("plain", np.ones((1, 3)), np.zeros((1, 4)))
    solids = [raycast.Capsule(np.array([5.0, 0, -1]), np.array([5.0, 0, 1]), 0.5, material),
              raycast.Ellipsoid(np.array([10.0, 3, 0]), np.eye(3), np.array([1.0, 2, 3]), material),
              raycast.Box(np.array([20.0, -3, 0]), np.eye(3), np.array([1.0, 1, 1]), material)]
    origins = np.zeros((1, 4, 3))
    directions = np.array([[[1.0, 0, 0], [10.0, 3, 0], [20.0, -3, 0], [0, 0, 1.0]]])
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    distance, index = raycast.first_hit(solids, origins, directions)
    expected = [4.5, np.hypot(10, 3) - _ellipsoid_offset(), np.hypot(20, 3) * 19 / 20]
    np.testing.assert_allclose(distance[0, :3], expected, rtol=1e-9)
    assert list(index[0]) == [0, 1, 2, -1] and np.isinf(distance[0, 3])


def _ellipsoid_offset():
    """Centre-to-surface distance of the ellipsoid above (radii 1, 2) along (10, 3, 0)."""
    direction = np.array([10.0, 3.0]) / np.hypot(10, 3)
    return 1.0 / np.hypot(direction[0] / 1.0, direction[1] / 2.0)


def test_cli_and_show(tmp_path):
    out = tmp_path / "cli"
    cli.main(["--out", str(out), "--num", "4", "--seed", "1", "--workers", "1",
              "--val-frac", "0.25", "--test-frac", "0.25", "--no-progress"])
    info = schema.read_dataset_info(str(out))
    assert info["seed"] == 1 and info["generator_version"] == generator.GENERATOR_VERSION
    assert sum(c["examples"] for c in info["counts"].values()) == 4
    far = tmp_path / "far"
    cli.main(["--out", str(far), "--num", "4", "--seed", "1", "--workers", "1",
              "--min-distance-m", "30", "--mean-distance-m", "35", "--max-distance-m", "40",
              "--no-progress"])
    assert schema.read_dataset_info(str(far))["config"]["min_distance_m"] == 30.0
    far_m = _distances_m(_read(far))
    assert len(far_m) == 4 and far_m.min() >= 29.5 and far_m.max() <= 40.5
    png = tmp_path / "samples.png"
    show.main([str(out), "--split", "train", "--n", "2", "--out", str(png)])
    assert png.stat().st_size > 10_000


def test_bad_arguments_are_named(dataset):
    root, _, _ = dataset
    with pytest.raises(FileExistsError, match="already holds shards"):
        generator.generate_dataset(str(root), 4, SEED, workers=1, config=CONFIG, progress=False)
    with pytest.raises(ValueError, match="val_frac"):
        labels.split_sizes(10, 1.5, 0.1)
    with pytest.raises(ValueError, match="mean_distance_m"):
        generator.SyntheticConfig(mean_distance_m=50.0)
    with pytest.raises(ValueError, match="workers"):
        list(generator.serialized_examples([], 0, CONFIG, workers=0))
    with pytest.raises(ValueError, match="kind"):
        materials.Material("glass", np.ones((1, 3)), np.zeros((1, 4)))


def _run_python(script, timeout_s=240):
    """Runs script in a fresh interpreter (the generator's worker pool needs a real __main__)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=timeout_s, cwd=str(pathlib.Path(__file__).parents[1]))


def test_two_workers_when_the_caller_started_tensorflow_first(tmp_path):
    # train.py has TensorFlow running before it generates the default data: the workers,
    # which import the caller's main module, must still start (they used to die for ever).
    out = tmp_path / "data"
    result = _run_python(f"""
import tensorflow as tf
tf.constant(1.0) + 1  # the TensorFlow runtime is initialised here, in the caller
from hum3dil_tf.data.synthetic import generator
if __name__ == "__main__":
    generator.generate_dataset({str(out)!r}, 6, 5, workers=2, progress=False)
""")
    assert result.returncode == 0, result.stderr[-2000:]
    one = tmp_path / "one"
    generator.generate_dataset(str(one), 6, 5, workers=1, progress=False)
    for split in ("train", "val", "test"):
        assert _split_bytes(out, split) == _split_bytes(one, split)


def _split_bytes(root, split):
    return [path.read_bytes() for path in sorted((root / split).glob("*.tfrecord"))]


def test_a_failing_example_ends_the_generation_with_its_cause(tmp_path):
    config = generator.SyntheticConfig()
    object.__setattr__(config, "box_margin_m", "wide")  # not a number: every example fails
    with pytest.raises(generator.GenerationError,
                       match=r"synthetic example 0 \(train, seed 5\) failed: \w*TypeError"):
        generator.generate_dataset(str(tmp_path / "data"), 6, 5, workers=2, config=config,
                                   progress=False)
    assert not (tmp_path / "data" / "dataset.json").exists()


def test_a_worker_that_cannot_start_reports_why(monkeypatch):
    def broken_rig(name):
        raise OSError(f"{name}: unreadable")

    monkeypatch.setattr(generator, "_INIT_ERROR", None)
    monkeypatch.setattr(generator, "load_rig", broken_rig)
    generator._init_worker("wod_rig.json")
    spec = generator.plan(1, 0, CONFIG)[0]
    with pytest.raises(generator.GenerationError,
                       match="worker failed to start: OSError: wod_rig.json: unreadable"):
        generator._encode((spec, 0, CONFIG))


# ---- cyclists ----

def test_a_rider_sits_on_the_saddle_with_hands_on_the_grips_and_feet_on_the_pedals():
    for seed in range(4):
        rng = np.random.default_rng(seed)
        subject = body.sample_subject(rng, child_fraction=0.5)
        pose = body.sample_riding_pose(rng)
        rider = body.build_body(subject, pose)
        skeleton = body._Skeleton(subject)
        bike = bicycle.fitted(subject.height_m, skeleton.thigh + skeleton.shank,
                              skeleton.ankle_height, pose.angles["crank"], None)
        joints = rider.points
        np.testing.assert_allclose((joints["left_hip"] + joints["right_hip"]) / 2, bike.hip_m,
                                   atol=1e-9)
        for side in body.SIDES:
            assert np.linalg.norm(joints[f"{side}_wrist"] - bike.grips_m[side]) < 0.06
            foot = bike.pedals_m[side] + [-0.05 * subject.height_m, 0, skeleton.ankle_height]
            np.testing.assert_allclose(joints[f"{side}_ankle"], foot, atol=1e-6)
        lo, hi = rider.extent()
        assert lo[2] > -0.01 and hi[0] - lo[0] > 1.0  # on its wheels; the bicycle's length
        assert len(rider.props) == len(bike.solids)  # frame, handlebar, saddle, tyres


def test_cyclist_frac_1_makes_labelled_cyclists_boxed_with_their_bicycle(tmp_path):
    config = dataclasses.replace(
        CONFIG, cyclist_frac=1.0, occluder_prob=0.0, clutter_prob=0.0, child_fraction=0.0,
        min_distance_m=4.0, mean_distance_m=7.0, max_distance_m=10.0, val_frac=0.0,
        test_frac=0.0, train_mix=(0, 0, 1))
    info = generator.generate_dataset(str(tmp_path), 2, SEED, workers=1, config=config,
                                      progress=False)
    assert info["counts"]["train"]["cyclists"] == 2
    assert schema.read_dataset_info(str(tmp_path))["config"]["cyclist_frac"] == 1.0
    for example in _read(tmp_path)["train"]:
        assert example["object/class"] == b"cyclist"
        box = example["box/3d"]
        assert box[3] > 1.3  # length: rider and bicycle, as WOD's cyclist boxes
        joints = example["keypoints/3d"].reshape(14, 3)
        assert geometry_np.inside_box(joints, box, 0.0).all()
        points = geometry_np.vehicle_to_box(example["lidar/points"], box)
        # Points past the rider's reach (hands at the handlebar): the LiDAR hits the wheels.
        assert np.sum(np.abs(points[:, 0]) > 0.6) > 5, "no LiDAR return off the wheels"


def test_the_class_draw_changes_no_other_example(tmp_path):
    none = dataclasses.replace(CONFIG, cyclist_frac=0.0)
    half = dataclasses.replace(CONFIG, cyclist_frac=0.5)
    specs_none, specs_half = generator.plan(NUM, SEED, none), generator.plan(NUM, SEED, half)
    assert {s.object_class for s in specs_none} == {"pedestrian"}
    assert 0 < sum(s.object_class == "cyclist" for s in specs_half) < NUM
    assert [dataclasses.replace(s, object_class="pedestrian") for s in specs_half] == specs_none
    index = next(s.index for s in specs_half if s.object_class == "pedestrian")
    assert schema.encode_example(generator.make_example(specs_half[index], SEED, half)) == \
        schema.encode_example(generator.make_example(specs_none[index], SEED, none))


def test_cli_cyclist_frac(tmp_path, capsys):
    cli.main(["--out", str(tmp_path / "riders"), "--num", "2", "--seed", "1", "--workers", "1",
              "--val-frac", "0", "--test-frac", "0", "--cyclist-frac", "1", "--no-progress"])
    assert [e["object/class"] for e in _read(tmp_path / "riders")["train"]] == [b"cyclist"] * 2
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--out", str(tmp_path / "bad"), "--num", "2", "--cyclist-frac", "1.5"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(
        "error: argument --cyclist-frac: expected a number in [0, 1], got '1.5'")
