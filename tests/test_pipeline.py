"""The tf.data input pipeline and point sampling, on tiny TFRecords written here."""

import logging
import math
import os

import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import camera, rig
from hum3dil_tf.config import ModelConfig, num_3d_per_batch
from hum3dil_tf.data import batching, pipeline, records, schema
from hum3dil_tf.data.points import sample_points
from hum3dil_tf.model import INPUT_KEYS

CONFIG = ModelConfig(crop_height_px=16, crop_width_px=8, max_points=16)


def make_values(rng, example_id, num_points, has_3d=True, has_2d=True):
    """Schema values of a pedestrian a few metres in front of the FRONT camera."""
    front = rig.load_rig()["cameras"]["FRONT"]
    meta = front["example_image_metadata"]
    extrinsic = front["extrinsic"]
    centre = extrinsic[:3, 3] + rng.uniform(4.0, 8.0) * extrinsic[:3, 0]
    centre = centre + [0.0, rng.uniform(-1.0, 1.0), 0.9 - centre[2]]
    heading = rng.uniform(-math.pi, math.pi)
    box_3d = np.array([*centre, 0.8, 0.6, 1.8, heading])
    rotation = np.array([[math.cos(heading), -math.sin(heading), 0],
                         [math.sin(heading), math.cos(heading), 0], [0, 0, 1]])
    half_size = np.array([0.4, 0.3, 0.9])
    points = rng.uniform(-half_size, half_size, (num_points, 3)) @ rotation.T + centre
    joints = rng.uniform(-half_size, half_size, (14, 3)) @ rotation.T + centre
    calibration = {key: front[key] for key in camera.CALIBRATION_KEYS}
    uv_px, _, _ = camera.project_points(joints, calibration)
    uv_px = uv_px.numpy()
    crop_box = np.concatenate([uv_px.min(0) - 5, uv_px.max(0) + 5])
    image = rng.integers(0, 256, (int(rng.integers(10, 30)), int(rng.integers(6, 20)), 3))
    visibility_3d = rng.integers(1, 3, 14) if has_3d else np.zeros(14, int)
    visibility_2d = rng.integers(1, 3, 14) if has_2d else np.zeros(14, int)
    if has_3d:
        visibility_3d[0] = 0  # one unlabelled joint
    return {
        "id": example_id, "subject_id": "subject", "camera/name": 1,
        "image/encoded": tf.io.encode_jpeg(tf.constant(image, tf.uint8)).numpy(),
        "image/crop_box": crop_box,
        "camera/intrinsic": front["intrinsic"], "camera/extrinsic": extrinsic,
        "camera/width": front["width"], "camera/height": front["height"],
        "camera/rolling_shutter_direction": front["rolling_shutter_direction"],
        "camera/pose": meta["pose"], "camera/velocity": meta["velocity"],
        "camera/timing": [meta["pose_timestamp"], meta["shutter"], meta["camera_trigger_time"],
                          meta["camera_readout_done_time"]],
        "frame/pose": rig.load_rig()["frame_pose"],
        "lidar/points": points, "box/3d": box_3d, "box/2d": crop_box,
        "keypoints/3d": joints, "keypoints/3d_visibility": visibility_3d,
        "keypoints/2d": uv_px, "keypoints/2d_visibility": visibility_2d,
    }


def write_split(root, split, shards):
    """Writes shards (lists of serialized records) as root/split/*.tfrecord; returns paths."""
    (root / split).mkdir(parents=True, exist_ok=True)
    paths = []
    for index, serialized in enumerate(shards):
        path = schema.shard_path(str(root / split), split, index, len(shards))
        with tf.io.TFRecordWriter(path) as writer:
            for record in serialized:
                writer.write(record)
        paths.append(path)
    return paths


def make_split(root, split, num_3d, num_2d, num_shards=2, seed=0, points=(0, 5, 40)):
    """num_3d 3D-labelled then num_2d 2D-only examples, dealt to shards in turn; returns the
    values of each shard in file order."""
    rng = np.random.default_rng(seed)
    values = [make_values(rng, f"{split}-{i}", points[i % len(points)], has_3d=i < num_3d)
              for i in range(num_3d + num_2d)]
    shards = [values[i::num_shards] for i in range(num_shards)]
    write_split(root, split, [[schema.encode_example(v) for v in shard] for shard in shards])
    return shards


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory):
    """6 3D-labelled and 10 2D-only training examples, 7 test examples."""
    root = tmp_path_factory.mktemp("mixed")
    make_split(root, "train", num_3d=6, num_2d=10)
    shards = make_split(root, "test", num_3d=3, num_2d=4, seed=1)
    return root, shards


def first_batches(dataset, count):
    return list(dataset.take(count).as_numpy_iterator())


def has_3d_labels(y):
    return (y["keypoints_3d_visibility"] > 0).any(axis=1)


# ---------------------------------------------------------------------------------------
# sample_points

@pytest.mark.parametrize("num_points", [0, 5, 16, 40])
def test_sample_points_trims_or_pads_with_a_mask(num_points):
    points = np.random.default_rng(0).normal(size=(num_points, 3)).astype(np.float32)
    sampled, mask = sample_points(points, 16, seed=[1, 2])
    sampled, mask = sampled.numpy(), mask.numpy()
    kept = min(num_points, 16)
    assert sampled.shape == (16, 3) and mask.shape == (16,)
    np.testing.assert_array_equal(mask, [1.0] * kept + [0.0] * (16 - kept))
    np.testing.assert_array_equal(sampled[kept:], 0.0)
    # The real rows are distinct rows of the input.
    rows = {tuple(row) for row in points}
    assert all(tuple(row) in rows for row in sampled[:kept])
    assert len({tuple(row) for row in sampled[:kept]}) == kept


def test_sample_points_is_deterministic_when_seeded():
    points = np.random.default_rng(0).normal(size=(40, 3)).astype(np.float32)
    a, _ = sample_points(points, 16, seed=[3, 4])
    b, _ = sample_points(points, 16, seed=[3, 4])
    c, _ = sample_points(points, 16, seed=[3, 5])
    d, _ = sample_points(points, 16, seed=7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(d, sample_points(points, 16, seed=7)[0])
    unseeded, mask = sample_points(points, 16)
    assert unseeded.shape == (16, 3) and mask.numpy().sum() == 16


def test_sample_points_works_in_a_graph_with_unknown_count():
    sample = tf.function(lambda p: sample_points(p, 8, seed=[0, 1]),
                         input_signature=[tf.TensorSpec([None, 3], tf.float32)])
    sampled, mask = sample(tf.zeros([0, 3]))
    assert sampled.shape == (8, 3) and mask.numpy().sum() == 0


def test_sample_points_rejects_bad_input():
    with pytest.raises(ValueError, match=r"points: expected shape \[N, 3\]"):
        sample_points(np.zeros((4, 2)), 8)
    with pytest.raises(ValueError, match="max_points"):
        sample_points(np.zeros((4, 3)), 0)


# ---------------------------------------------------------------------------------------
# decoding and the contract

def test_training_batches_follow_the_contract(mixed_root):
    root, _ = mixed_root
    x, y = first_batches(pipeline.train_dataset(root, "train", CONFIG, 4, seed=0), 1)[0]
    float_shapes = {
        "image": (4, 16, 8, 3), "crop_box": (4, 4), "points_vehicle": (4, 16, 3),
        "points_mask": (4, 16), "box_3d": (4, 7)}
    camera_float_shapes = {
        "intrinsic": (4, 9), "extrinsic": (4, 4, 4), "width": (4,), "height": (4,),
        "pose": (4, 4, 4), "velocity": (4, 6), "pose_timestamp": (4,), "shutter": (4,),
        "camera_trigger_time": (4,), "camera_readout_done_time": (4,), "frame_pose": (4, 4, 4)}
    assert set(x) == set(float_shapes) | {"camera"}
    assert set(x["camera"]) == set(camera_float_shapes) | {"rolling_shutter_direction"}
    for values, shapes in ((x, float_shapes), (x["camera"], camera_float_shapes)):
        for key, shape in shapes.items():
            assert values[key].dtype == np.float32 and values[key].shape == shape, key
    assert x["camera"]["rolling_shutter_direction"].dtype == np.int32
    assert x["camera"]["rolling_shutter_direction"].shape == (4,)
    assert 0.0 <= x["image"].min() and x["image"].max() <= 1.0
    assert {key: (v.dtype, v.shape) for key, v in y.items()} == {
        "keypoints_3d": (np.float32, (4, 14, 3)),
        "keypoints_3d_visibility": (np.int32, (4, 14)),
        "keypoints_2d": (np.float32, (4, 14, 2)),
        "keypoints_2d_visibility": (np.int32, (4, 14))}


def test_evaluation_examples_match_their_records(mixed_root):
    root, shards = mixed_root
    config = ModelConfig(crop_height_px=16, crop_width_px=8, max_points=64)
    x, y, metadata = first_batches(pipeline.eval_dataset(root, "test", config, 16),
                                   1)[0]
    assert set(x) == set(INPUT_KEYS) and set(metadata) == {
        "id", "class", "num_points", "box_2d", "box_3d", "box_3d_clean", "keypoints_3d_clean",
        "keypoints_2d_clean", "keypoints_2d_visibility_clean"}
    by_id = {v["id"]: v for shard in shards for v in shard}
    for i, example_id in enumerate(metadata["id"]):
        values = by_id[example_id.decode()]
        box_3d = values["box/3d"]
        count = len(values["lidar/points"])
        assert metadata["num_points"][i] == count
        assert metadata["class"][i] == b"pedestrian"  # make_values gives no class: the default
        np.testing.assert_allclose(metadata["box_2d"][i], values["box/2d"], rtol=1e-6)
        np.testing.assert_array_equal(x["points_mask"][i], [1] * count + [0] * (64 - count))
        np.testing.assert_array_equal(x["points_vehicle"][i, count:], 0.0)
        # Points and joints stay in the vehicle frame, as the record has them.
        expected = np.asarray(values["lidar/points"], np.float32)
        got = x["points_vehicle"][i, :count]
        np.testing.assert_array_equal(got[np.lexsort(got.T)], expected[np.lexsort(expected.T)])
        labelled = values["keypoints/3d_visibility"] > 0
        np.testing.assert_array_equal(y["keypoints_3d"][i][labelled],
                                      np.asarray(values["keypoints/3d"], np.float32)[labelled])
        np.testing.assert_array_equal(y["keypoints_3d"][i][~labelled], 0.0)
        np.testing.assert_array_equal(y["keypoints_3d_visibility"][i],
                                      values["keypoints/3d_visibility"])
        np.testing.assert_allclose(y["keypoints_2d"][i], values["keypoints/2d"], rtol=1e-6)
        # Records without clean labels: the clean ones are the annotated ones.
        np.testing.assert_allclose(metadata["keypoints_3d_clean"][i][labelled],
                                   np.reshape(values["keypoints/3d"], (14, 3))[labelled],
                                   rtol=1e-6)
        np.testing.assert_array_equal(metadata["keypoints_2d_visibility_clean"][i],
                                      values["keypoints/2d_visibility"])
        np.testing.assert_allclose(metadata["box_3d_clean"][i], box_3d, rtol=1e-6)
        camera_i = {key: value[i] for key, value in x["camera"].items()}
        np.testing.assert_allclose(camera_i["extrinsic"], values["camera/extrinsic"], atol=1e-6)
        np.testing.assert_allclose(x["box_3d"][i], box_3d, rtol=1e-6)
        np.testing.assert_array_equal(metadata["box_3d"][i], x["box_3d"][i])
        timing = np.asarray(values["camera/timing"])
        np.testing.assert_allclose(
            [camera_i[k] for k in ("pose_timestamp", "shutter", "camera_trigger_time",
                                   "camera_readout_done_time")],
            [0.0, timing[1], timing[2] - timing[0], timing[3] - timing[0]], atol=1e-6)
        assert camera_i["width"] == values["camera/width"]
        assert camera_i["rolling_shutter_direction"] == values["camera/rolling_shutter_direction"]


def test_evaluation_order_is_stable_and_complete(mixed_root):
    root, shards = mixed_root
    written = [v["id"].encode() for shard in shards for v in shard]  # file order

    def one_pass():
        batches = list(pipeline.eval_dataset(root, "test", CONFIG, 3, seed=5)
                       .as_numpy_iterator())
        return batches, [i for _, _, metadata in batches for i in metadata["id"]]

    batches, ids = one_pass()
    again, ids_again = one_pass()
    assert sorted(ids) == sorted(written) and len(ids) == 7
    assert ids == ids_again
    # Shards are read a record from each in turn.
    assert ids[:2] == [shards[0][0]["id"].encode(), shards[1][0]["id"].encode()]
    assert [len(metadata["id"]) for _, _, metadata in batches] == [3, 3, 1]
    for (x, _, _), (x_again, _, _) in zip(batches, again):
        np.testing.assert_array_equal(x["points_vehicle"], x_again["points_vehicle"])


# ---------------------------------------------------------------------------------------
# the exact 2D:3D ratio

@pytest.mark.parametrize("frac_3d", [0.0, 0.375, 1.0])
def test_every_batch_holds_the_exact_3d_share(mixed_root, frac_3d):
    root, _ = mixed_root
    dataset = pipeline.train_dataset(root, "train", CONFIG, 8, frac_3d=frac_3d, seed=1)
    expected = round(frac_3d * 8)
    seen = set()
    for x, y in dataset.take(50).as_numpy_iterator():
        labelled = has_3d_labels(y)
        assert labelled.sum() == expected
        if 0 < expected < 8:  # evenly spaced slots
            np.testing.assert_array_equal(np.flatnonzero(labelled),
                                          np.arange(expected) * 8 // expected)
        seen.update(map(tuple, x["box_3d"].round(4)))
    assert len(seen) == {0: 10, 8: 6}.get(expected, 16)  # both streams repeat


# ---------------------------------------------------------------------------------------
# point buckets

BUCKETS = 4  # CONFIG.max_points 16: batches of 4, 8, 12 or 16 points (mixed_root: 0, 5 or 16)


def bucketed_and_padded(root, config, batch_size, frac_3d, seed):
    """The first BUCKET_WINDOW_BATCHES batches of the bucketed and the padded datasets."""
    count = batching.BUCKET_WINDOW_BATCHES
    return [first_batches(pipeline.train_dataset(root, "train", config, batch_size,
                                                 frac_3d=frac_3d, point_buckets=buckets,
                                                 augment=True, seed=seed), count)
            for buckets in (BUCKETS, 0)]


def padded_to(x, max_points):
    """x with points_vehicle and points_mask zero-padded to max_points rows."""
    extra = max_points - x["points_mask"].shape[1]
    return dict(x, points_vehicle=np.pad(x["points_vehicle"], [(0, 0), (0, extra), (0, 0)]),
                points_mask=np.pad(x["points_mask"], [(0, 0), (0, extra)]))


def test_point_bucket_sizes_end_at_max_points():
    assert batching.point_bucket_sizes(1024, 8) == (128, 256, 384, 512, 640, 768, 896, 1024)
    assert batching.point_bucket_sizes(16, 3) == (6, 11, 16)
    assert batching.point_bucket_sizes(16, 1) == (16,)
    for buckets in (0, 17):
        with pytest.raises(ValueError, match="point_buckets: expected 1 to max_points"):
            batching.point_bucket_sizes(16, buckets)


@pytest.mark.parametrize("frac_3d", [0.0, 0.375, 1.0])
def test_bucketed_batches_hold_the_exact_3d_share_at_bucket_sizes(mixed_root, frac_3d):
    root, _ = mixed_root
    dataset = pipeline.train_dataset(root, "train", CONFIG, 8, frac_3d=frac_3d,
                                     point_buckets=BUCKETS, seed=1)
    assert dataset.element_spec[0]["points_vehicle"].shape.as_list() == [8, None, 3]
    expected = round(frac_3d * 8)
    sizes = batching.point_bucket_sizes(CONFIG.max_points, BUCKETS)
    seen_sizes = set()
    for x, y in dataset.take(3 * batching.BUCKET_WINDOW_BATCHES).as_numpy_iterator():
        labelled = has_3d_labels(y)
        assert labelled.sum() == expected
        if 0 < expected < 8:
            np.testing.assert_array_equal(np.flatnonzero(labelled),
                                          np.arange(expected) * 8 // expected)
        size = x["points_vehicle"].shape[1]
        assert x["points_mask"].shape == (8, size)
        # The smallest bucket that holds the batch's largest example.
        largest = x["points_mask"].sum(axis=1).max()
        assert size == min(s for s in sizes if s >= largest)
        seen_sizes.add(size)
    assert seen_sizes == {4, 8, 16}  # windows group the 0-, 5- and 16-point examples


def test_bucketed_batches_hold_the_padded_batches_examples_and_points(mixed_root):
    root, _ = mixed_root
    bucketed, padded = bucketed_and_padded(root, CONFIG, 8, 0.375, seed=2)

    def examples(batches):
        """Each example of batches as bytes of all its values, points padded to max_points."""
        rows = []
        for x, y in batches:
            x = padded_to(x, CONFIG.max_points)
            for i in range(len(x["points_mask"])):
                rows.append(b"".join(np.ascontiguousarray(value[i]).tobytes()
                                     for value in tf.nest.flatten((x, y))))
        return sorted(rows)

    assert examples(bucketed) == examples(padded)
    assert any(x["points_mask"].shape[1] < CONFIG.max_points for x, _ in bucketed)


def _bucketed_loss_config(**overrides):
    from conftest import tiny_model_config

    return tiny_model_config(crop_height_px=16, crop_width_px=8, max_points=16, **overrides)


@pytest.fixture(scope="module")
def fewest_points_batch(mixed_root):
    """The bucketed training batch of mixed_root with the fewest point rows (x, y), made once
    for every backbone (the batches do not depend on it)."""
    root, _ = mixed_root
    batches = first_batches(pipeline.train_dataset(
        root, "train", _bucketed_loss_config(), 8, frac_3d=0.375, point_buckets=BUCKETS,
        augment=True, seed=3), batching.BUCKET_WINDOW_BATCHES)
    return min(batches, key=lambda batch: batch[0]["points_mask"].shape[1])


@pytest.mark.parametrize("backbone", ["transformer", "pointnet", "pointnet++"])
def test_a_model_gives_the_same_loss_on_a_bucketed_batch(fewest_points_batch, backbone):
    from hum3dil_tf.model import build_model
    from hum3dil_tf.task import HUM3DILTask

    config = _bucketed_loss_config(backbone=backbone)
    x, y = fewest_points_batch
    assert x["points_mask"].shape[1] < config.max_points
    model = build_model(config)
    loss = HUM3DILTask(model).training_loss
    outputs = [model(inputs, training=True) for inputs in (x, padded_to(x, config.max_points))]
    for key in ("keypoints_3d_box", "keypoints_3d", "keypoints_2d"):
        np.testing.assert_allclose(outputs[0][key], outputs[1][key], rtol=1e-5, atol=1e-5)
    terms = [loss.terms(y, output) for output in outputs]
    for key in terms[0]:
        np.testing.assert_allclose(terms[0][key], terms[1][key], rtol=1e-5, atol=1e-6)


def test_num_3d_per_batch_rounds_halves_up():
    assert num_3d_per_batch(0.25, 16) == 4
    assert num_3d_per_batch(0.5, 3) == 2
    assert num_3d_per_batch(0.1, 16) == 2
    assert num_3d_per_batch(0.0, 16) == 0


def test_a_needed_stream_that_is_empty_raises(tmp_path):
    make_split(tmp_path, "train", num_3d=0, num_2d=4, num_shards=1)
    with pytest.raises(tf.errors.InvalidArgumentError, match="no usable 3D-labelled"):
        first_batches(pipeline.train_dataset(tmp_path, "train", CONFIG, 4), 1)
    (x, y), = first_batches(pipeline.train_dataset(tmp_path, "train", CONFIG, 4,
                                                   frac_3d=0.0), 1)
    assert not has_3d_labels(y).any()


def test_same_seed_gives_the_same_batches(mixed_root):
    root, _ = mixed_root

    def batches(seed):
        return first_batches(pipeline.train_dataset(root, "train", CONFIG, 4,
                                                    augment=True, seed=seed), 2)

    a, b, c = batches(3), batches(3), batches(4)
    for (xa, ya), (xb, yb) in zip(a, b):
        tf.nest.map_structure(np.testing.assert_array_equal, (xa, ya), (xb, yb))
    assert any(not np.array_equal(xa["points_vehicle"], xc["points_vehicle"])
               for (xa, _), (xc, _) in zip(a, c))


# ---------------------------------------------------------------------------------------
# the example cache

def by_box(batches):
    """{box_3d rounded: (image, points_vehicle) of each draw} over (x, y) batches."""
    draws = {}
    for x, _ in batches:
        for box, image, points in zip(x["box_3d"], x["image"], x["points_vehicle"]):
            draws.setdefault(tuple(box.round(4)), []).append((image, points))
    return draws


def test_cached_streams_decode_once_and_pass_over_every_example(mixed_root):
    root, _ = mixed_root
    cache = batching.ExampleCache()

    def cached(seed):  # 3 of the 6 3D-labelled and 5 of the 10 2D-only examples a batch
        return pipeline.train_dataset(root, "train", CONFIG, 8, frac_3d=0.375,
                                      seed=seed, cache=cache)

    first = first_batches(cached(0), 6)
    assert (cache.count, len(cache._streams)) == (16, 2)
    second = first_batches(cached(1), 2)  # e.g. the next epoch: no second decoding
    assert cache.count == 16 and "held 16 decoded examples" in cache.summary()
    for batches in (first, second):
        # The first two batches are one pass over each stream: every example once.
        boxes = {tuple(b.round(4)) for x, _ in batches[:2] for b in x["box_3d"]}
        assert len(boxes) == 16
        for _, y in batches:
            np.testing.assert_array_equal(np.flatnonzero(has_3d_labels(y)), [0, 2, 5])

    uncached = by_box(first_batches(pipeline.train_dataset(
        root, "train", CONFIG, 8, frac_3d=0.375, seed=0), 6))
    draws = by_box(first)
    assert set(draws) == set(uncached)
    for box, images_points in draws.items():
        for image, _ in images_points:  # the same decoded crop
            np.testing.assert_array_equal(image, uncached[box][0][0])
    # An example with 40 points (more than max_points 16) gets a new sample at each draw.
    trimmed = [pairs for pairs in draws.values() if pairs[0][1].any(axis=1).all()]
    assert trimmed and all(not np.array_equal(pairs[0][1], pairs[1][1]) for pairs in trimmed)


def test_cached_batches_repeat_with_the_seed_and_keep_buckets(mixed_root):
    root, _ = mixed_root

    def batches(seed, cache):
        return first_batches(pipeline.train_dataset(
            root, "train", CONFIG, 4, point_buckets=BUCKETS, augment=True, seed=seed,
            cache=cache), 4)

    cache = batching.ExampleCache()
    a, b, c = batches(3, cache), batches(3, batching.ExampleCache()), batches(4, cache)
    for (xa, ya), (xb, yb) in zip(a, b):
        tf.nest.map_structure(np.testing.assert_array_equal, (xa, ya), (xb, yb))
    assert any(not np.array_equal(xa["box_3d"], xc["box_3d"]) for (xa, _), (xc, _) in zip(a, c))
    for x, y in a + c:
        assert has_3d_labels(y).sum() == 1
        assert x["points_vehicle"].shape[1] in batching.point_bucket_sizes(16, BUCKETS)


def test_an_empty_cached_stream_raises(tmp_path):
    make_split(tmp_path, "train", num_3d=0, num_2d=4, num_shards=1)
    with pytest.raises(tf.errors.InvalidArgumentError, match="no usable 3D-labelled"):
        first_batches(pipeline.train_dataset(tmp_path, "train", CONFIG, 4,
                                             cache=batching.ExampleCache()), 1)


# ---------------------------------------------------------------------------------------
# bad data

def corrupt_records(rng):
    """Garbage bytes, and records with 41 values in keypoints/3d, a NaN in box/3d and an
    image that is not a JPEG."""
    serialized = schema.encode_example(make_values(rng, "bad", 3))
    wrong_size, not_finite, not_jpeg = (tf.train.Example.FromString(serialized)
                                        for _ in range(3))
    del wrong_size.features.feature["keypoints/3d"].float_list.value[-1]
    not_finite.features.feature["box/3d"].float_list.value[2] = float("nan")
    not_jpeg.features.feature["image/encoded"].bytes_list.value[0] = b"PNG?"
    return [b"\x00garbage\xff" * 5] + [e.SerializeToString()
                                       for e in (wrong_size, not_finite, not_jpeg)]


def test_bad_records_are_skipped_counted_and_reported(tmp_path, caplog):
    rng = np.random.default_rng(2)
    good = [make_values(rng, f"good-{i}", 5, has_3d=i % 2 == 0) for i in range(4)]
    garbage, wrong_size, not_finite, not_jpeg = corrupt_records(rng)
    encoded = [schema.encode_example(v) for v in good]
    bad_path, other_path = write_split(
        tmp_path, "test", [[encoded[0], garbage, encoded[1], wrong_size, not_finite],
                           [encoded[2], not_jpeg, encoded[3]]])
    bad_records = records.BadRecords()
    with caplog.at_level(logging.WARNING, logger="hum3dil_tf.data.records"):
        batches = list(pipeline.eval_dataset(tmp_path, "test", CONFIG, 8,
                                              bad_records=bad_records).as_numpy_iterator())
    assert sorted(i for _, _, m in batches for i in m["id"]) == [b"good-0", b"good-1",
                                                                b"good-2", b"good-3"]
    assert bad_records.count == 4
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 4
    assert any(f"record 1 of {bad_path}: Could not parse example" in m for m in messages)
    assert any(f"record 3 of {bad_path}: keypoints/3d: expected 42 values" in m
               for m in messages)
    assert any(f"record 4 of {bad_path}: box/3d: expected finite values" in m
               for m in messages)
    assert any(f"record 1 of {other_path}:" in m for m in messages)
    assert bad_records.summary() == (
        f"skipped 4 records that do not parse: {bad_path} (3), {other_path} (1)")
    bad_records.reset()
    assert bad_records.count == 0 and bad_records.summary() == ""

    # Training skips them too and keeps going; its streams repeat and read ahead, so they
    # count nothing (count_records does) and log nothing.
    (tmp_path / "train").symlink_to(tmp_path / "test")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="hum3dil_tf.data.records"):
        batches = first_batches(pipeline.train_dataset(tmp_path, "train", CONFIG, 4,
                                                       frac_3d=0.5, seed=0), 6)
    assert all(has_3d_labels(y).sum() == 2 for _, y in batches)
    assert not caplog.records

    # One counting pass: each bad record once, against dataset.json's count.
    info = {"counts": {"train": {"examples": 8}}}
    with caplog.at_level(logging.WARNING, logger="hum3dil_tf.data.records"):
        count = records.count_records(tmp_path, "train", info)
    assert count == records.RecordCount("train", declared=8, read=4, with_3d=2, skipped=4,
                                         damaged_shards=())
    assert len(caplog.records) == 4 and not count.complete
    assert count.summary() == ("train: read 4 of 8 records declared in dataset.json; "
                               "4 did not parse (logged above)")
    assert records.count_records(tmp_path, "train", {}).summary() == (
        "train: read 4 records (dataset.json declares no count for train); "
        "4 did not parse (logged above)")


def test_count_records_finds_damaged_shards_and_missing_records(tmp_path):
    rng = np.random.default_rng(4)
    encoded = [schema.encode_example(make_values(rng, f"e-{i}", 4)) for i in range(4)]
    whole, damaged = write_split(tmp_path, "val", [encoded[:2], encoded[2:]])
    assert records.count_records(tmp_path, "val", {"counts": {"val": 4}}).complete
    missing = records.count_records(tmp_path, "val", {"counts": {"val": 5}})
    assert not missing.complete and missing.summary().endswith("; 1 missing")
    data = open(damaged, "rb").read()
    with open(damaged, "wb") as f:  # cut inside the second record
        f.write(data[:len(data) - len(encoded[3]) // 2])
    count = records.count_records(tmp_path, "val", {"counts": {"val": {"examples": 4}}})
    assert (count.read, count.skipped) == (3, 0)
    assert count.damaged_shards == (os.path.basename(damaged),)
    assert count.summary() == ("val: read 3 of 4 records declared in dataset.json; damaged "
                               f"shards end early: {os.path.basename(damaged)}")
    with pytest.raises(schema.DatasetError, match="strict"):
        (tmp_path / "dataset.json").write_text('{"counts": {"val": 4}}')
        records.count_splits(tmp_path, ["val"], strict=True)


def test_a_damaged_shard_ends_early_without_stopping(tmp_path):
    rng = np.random.default_rng(3)
    encoded = [schema.encode_example(make_values(rng, f"e-{i}", 4)) for i in range(4)]
    damaged, _ = write_split(tmp_path, "val", [encoded[:3], encoded[3:]])
    data = open(damaged, "rb").read()
    with open(damaged, "wb") as f:  # cut inside the third record
        f.write(data[:len(data) - len(encoded[2]) // 2])
    batches = list(pipeline.eval_dataset(tmp_path, "val", CONFIG, 8)
                   .as_numpy_iterator())
    assert sorted(i for _, _, m in batches for i in m["id"]) == [b"e-0", b"e-1", b"e-3"]


def test_bad_arguments_get_clear_errors(tmp_path, mixed_root):
    root, _ = mixed_root
    with pytest.raises(FileNotFoundError, match="val: no .*tfrecord shards"):
        pipeline.train_dataset(tmp_path, "val", CONFIG, 4)
    with pytest.raises(ValueError, match="batch_size"):
        pipeline.train_dataset(root, "train", CONFIG, 0)
    with pytest.raises(ValueError, match="frac_3d"):
        pipeline.train_dataset(root, "train", CONFIG, 4, frac_3d=1.5)
    with pytest.raises(ValueError, match="point_buckets"):
        pipeline.train_dataset(root, "train", CONFIG, 4, point_buckets=17)
    with pytest.raises(FileNotFoundError, match="val: no .*tfrecord shards"):
        pipeline.eval_dataset(tmp_path, "val", CONFIG, 4)
    with pytest.raises(ValueError, match="batch_size"):
        pipeline.eval_dataset(root, "test", CONFIG, 0)
