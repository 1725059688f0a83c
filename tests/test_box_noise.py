"""Box noise (hum3dil_tf.data.box_noise): the perturbation's statistics and seeding, and the
evaluation inputs re-taken with the perturbed box, on tiny TFRecords written here."""

import math

import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import camera, geometry_np
from hum3dil_tf.config import ModelConfig
from hum3dil_tf.data import box_noise, pipeline, schema
from hum3dil_tf.data.box_noise import BoxNoise
from hum3dil_tf.data.synthetic.generator import SyntheticConfig
from test_pipeline import make_values, write_split

CONFIG = ModelConfig(crop_height_px=16, crop_width_px=8, max_points=256)
LEVEL = BoxNoise(centre_m=0.3, heading_deg=30.0, size_frac=0.2)


@pytest.fixture(scope="module")
def noisy_root(tmp_path_factory):
    """8 test examples whose points fill the labelled box grown by the writers' margin (as the
    converters keep them), so that a perturbed box leaves some out; their values by id."""
    root = tmp_path_factory.mktemp("box_noise")
    rng = np.random.default_rng(4)
    values = {}
    for i in range(8):
        example = make_values(rng, f"test-{i}", 0)
        box = example["box/3d"]
        local = rng.uniform(-1, 1, (120, 3)) * (box[3:6] / 2 + box_noise.BOX_MARGIN_M)
        example["lidar/points"] = local @ geometry_np.rotation_z(box[6]).T + box[:3]
        values[example["id"]] = example
    write_split(root, "test", [[schema.encode_example(v) for v in values.values()]])
    return root, values


def _one_batch(root, noise, batch_size=16):
    batches = list(pipeline.eval_dataset(root, "test", CONFIG, batch_size, box_noise=noise)
                   .as_numpy_iterator())
    return {part: tf.nest.map_structure(lambda *values: np.concatenate(values),
                                        *[batch[i] for batch in batches])
            for i, part in enumerate(("x", "y", "metadata"))}


def test_a_zero_level_gives_exactly_the_records_inputs(noisy_root, tmp_path):
    root, _ = noisy_root
    plain, zero = _one_batch(root, None), _one_batch(root, BoxNoise(0.0, 0.0, 0.0))
    for part in plain:
        tf.nest.map_structure(np.testing.assert_array_equal, plain[part], zero[part])


def test_the_model_gets_the_stored_points_inside_the_perturbed_box(noisy_root):
    root, values = noisy_root
    noisy = _one_batch(root, LEVEL)
    x, metadata = noisy["x"], noisy["metadata"]
    dropped = 0
    for row, example_id in enumerate(metadata["id"].astype(str)):
        stored = values[example_id]["lidar/points"].astype(np.float32).astype(np.float64)
        perturbed = x["box_3d"][row].astype(np.float64)
        np.testing.assert_allclose(metadata["box_3d"][row], values[example_id]["box/3d"],
                                   rtol=1e-6)  # the metrics keep the labelled box
        assert not np.allclose(perturbed, values[example_id]["box/3d"], atol=1e-3)
        margin_m = box_noise.BOX_MARGIN_M + box_noise.POINT_SLACK_M
        expected = stored[geometry_np.inside_box(stored, perturbed, margin_m)]
        mask = x["points_mask"][row] > 0
        given = x["points_vehicle"][row][mask]
        assert metadata["num_points"][row] == len(expected) == mask.sum()
        np.testing.assert_allclose(np.sort(given, axis=0), np.sort(expected, axis=0),
                                   atol=1e-4)
        dropped += len(stored) - len(expected)
    assert dropped > 0  # the perturbed boxes do leave stored points out


def _projected_rect(box, camera_inputs):
    """The rectangle of box's 8 projected corners: x_min, y_min, x_max, y_max (px)."""
    uv, _, valid = camera.project_into_image(
        geometry_np.box_corners(np.asarray(box, np.float64)).astype(np.float32), camera_inputs)
    assert np.all(valid)
    return np.concatenate([uv.numpy().min(0), uv.numpy().max(0)])


def test_the_crop_follows_the_perturbed_box_projection(noisy_root):
    root, values = noisy_root
    noisy = _one_batch(root, LEVEL)
    x, metadata = noisy["x"], noisy["metadata"]
    for row, example_id in enumerate(metadata["id"].astype(str)):
        record = values[example_id]
        camera_inputs = {key: value[row] for key, value in x["camera"].items()}
        before, after = (_projected_rect(box, camera_inputs)
                         for box in (record["box/3d"], x["box_3d"][row]))
        crop = np.asarray(record["image/crop_box"], np.float64)
        # The crop is to the perturbed box's rectangle what the stored one is to the label's,
        image_size = np.array([camera_inputs["width"], camera_inputs["height"]])
        scale = np.tile((after[2:] - after[:2]) / (before[2:] - before[:2]), 2)
        expected = after[[0, 1, 0, 1]] + (crop - before[[0, 1, 0, 1]]) * scale
        expected = np.clip(expected, np.tile(np.minimum(crop[:2], 0), 2),
                           np.tile(np.maximum(crop[2:], image_size), 2))
        # rounded outwards to whole pixels of the stored crop (less than one on each side).
        stored_size = tf.io.decode_jpeg(record["image/encoded"]).shape[1::-1]
        stored_px = np.tile((crop[2:] - crop[:2]) / stored_size, 2)
        outwards = (x["crop_box"][row] - expected) * [-1, -1, 1, 1]
        assert np.all(outwards > -0.01) and np.all(outwards < stored_px + 0.01), outwards
        assert not np.allclose(x["crop_box"][row], crop, atol=1.0)
        assert x["image"][row].shape == (CONFIG.crop_height_px, CONFIG.crop_width_px, 3)


def test_recut_pads_outside_the_stored_crop_with_zeros():
    image = tf.reshape(tf.range(1, 4 * 5 * 3 + 1, dtype=tf.int32) % 250 + 1, [4, 5, 3])
    image = tf.cast(image, tf.uint8)  # 5 x 4 stored px for a crop of 10 x 8 full-image px
    crop_box = tf.constant([100.0, 200.0, 110.0, 208.0])
    cut, cut_box = box_noise.recut(image, crop_box, tf.constant([97.0, 203.0, 105.0, 212.0]))
    # In stored px: x from floor(-1.5) = -2 to ceil(2.5) = 3, y from floor(1.5) = 1 to 6.
    np.testing.assert_array_equal(cut_box, [96.0, 202.0, 106.0, 212.0])
    expected = np.zeros((5, 5, 3), np.uint8)
    expected[:3, 2:] = image.numpy()[1:4, 0:3]
    np.testing.assert_array_equal(cut, expected)
    same, same_box = box_noise.recut(image, crop_box, crop_box)
    np.testing.assert_array_equal(same, image)
    np.testing.assert_array_equal(same_box, crop_box)


def _draws(ids, seed):
    """unit_draws [len(ids), NUM_DRAWS] of each id, in one graph."""
    @tf.function
    def draw(ids):
        return tf.map_fn(lambda i: box_noise.unit_draws(i, seed), ids,
                         fn_output_signature=tf.float32, parallel_iterations=64)
    return draw(tf.constant(ids)).numpy()


def test_the_perturbation_has_the_levels_statistics():
    n = 4000
    draws = _draws([f"segment/frame/{i}/FRONT" for i in range(n)], seed=0)
    box = np.array([10.0, -3.0, 0.9, 0.8, 0.6, 1.8, 0.5], np.float32)
    level = BoxNoise(centre_m=0.2, heading_deg=10.0, size_frac=0.05)
    perturbed = box_noise.perturb_box(np.tile(box, [n, 1]), level, draws).numpy()
    tolerance = 4 / math.sqrt(n)  # of a std, for means and relative stds
    offsets = {"centre x (m)": (perturbed[:, 0] - box[0], level.centre_m),
               "centre y (m)": (perturbed[:, 1] - box[1], level.centre_m),
               "heading (rad)": (perturbed[:, 6] - box[6], math.radians(level.heading_deg))}
    for axis, index in (("length", 3), ("width", 4), ("height", 5)):
        offsets[axis] = (perturbed[:, index] / box[index] - 1, level.size_frac)
    for name, (values, std) in offsets.items():
        assert abs(values.mean()) < tolerance * std, name
        assert abs(values.std() / std - 1) < 2 * tolerance, name
    correlation = np.corrcoef(np.stack([v for v, _ in offsets.values()]))
    assert np.abs(correlation - np.eye(6)).max() < 0.1
    # Vertically the box keeps its bottom: its centre moves by half the height error.
    np.testing.assert_allclose(perturbed[:, 2] - perturbed[:, 5] / 2, box[2] - box[5] / 2,
                               atol=1e-5)
    # A level scaled by f moves every box f times as far (the same draws).
    half = box_noise.perturb_box(np.tile(box, [n, 1]), level.scaled(0.5), draws).numpy()
    np.testing.assert_allclose(half - box, (perturbed - box) / 2, atol=1e-5)


def test_the_same_seed_and_id_give_the_same_boxes(noisy_root):
    ids = [f"id-{i}" for i in range(20)]
    first, again = _draws(ids, 7), _draws(list(reversed(ids)), 7)[::-1]
    np.testing.assert_array_equal(first, again)  # whatever else is drawn, in any order
    assert not np.allclose(first, _draws(ids, 8))
    assert len({tuple(row) for row in first}) == len(ids)
    root, _ = noisy_root
    batched = _one_batch(root, LEVEL, batch_size=3)
    whole = _one_batch(root, LEVEL)
    np.testing.assert_array_equal(batched["x"]["box_3d"], whole["x"]["box_3d"])
    other_seed = _one_batch(root, BoxNoise(0.3, 30.0, 0.2, seed=1))
    assert not np.allclose(other_seed["x"]["box_3d"], whole["x"]["box_3d"])


@pytest.mark.parametrize("text", ["1,2", "1,2,3,4", "a,b,c", "-0.1,0,0", "0,nan,0",
                                  "0,0,inf", "", "0.1;5;0.05"])
def test_bad_levels_are_refused(text):
    with pytest.raises(ValueError, match="expected three non-negative finite numbers "
                                         "CENTRE_M,HEADING_DEG,SIZE_FRAC, got "):
        BoxNoise.parse(text)


def test_a_level_parses_and_checks_its_fields():
    assert BoxNoise.parse(" 0.1, 5,0.05", seed=3) == BoxNoise(0.1, 5.0, 0.05, seed=3)
    with pytest.raises(ValueError, match="heading_deg: expected a finite number >= 0"):
        BoxNoise(0.1, -1.0, 0.0)


def test_the_writers_keep_points_with_the_margin_that_box_noise_uses():
    assert SyntheticConfig().box_margin_m == box_noise.BOX_MARGIN_M
