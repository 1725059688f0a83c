"""Checks of the data: implausible labels, the record counts, and the data CLIs' one-line
errors (the synthetic generator, WOD inspect and convert)."""

import logging

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hum3dil_tf.data import pipeline, records, schema, statistics
from hum3dil_tf.data.synthetic import __main__ as synthetic_cli
from hum3dil_tf.data.wod import __main__ as wod_cli
from test_pipeline import CONFIG, make_values, write_split


def _implausible_values(rng):
    """{what is wrong: schema values}, each a make_values example with one implausible label."""
    far_2d, far_3d, far_point, flat_box = (make_values(rng, f"bad-{i}", 5) for i in range(4))
    far_2d["keypoints/2d"][3, 0] += 1e7
    far_3d["keypoints/3d"][5] += 1e6  # joint 0 is the unlabelled one
    far_point["lidar/points"][2] += 1e6
    flat_box["box/3d"][5] = 0.0
    return {"keypoints/2d": far_2d, "keypoints/3d": far_3d, "lidar/points": far_point,
            "box/3d": flat_box}


@pytest.fixture(scope="module")
def implausible_split(tmp_path_factory):
    """A train split of 5 plausible records (the first labels every 3D joint, the last has an
    unlabelled 2D keypoint far outside the image) and 4 implausible ones, in two shards;
    dataset.json declares 9."""
    root = tmp_path_factory.mktemp("implausible")
    rng = np.random.default_rng(5)
    good = [make_values(rng, f"good-{i}", 5, has_3d=i % 2 == 0) for i in range(5)]
    good[0]["keypoints/3d_visibility"][0] = 1
    good[4]["keypoints/2d_visibility"][3] = 0
    good[4]["keypoints/2d"][3, 0] += 1e7
    bad = _implausible_values(rng)
    encoded = [schema.encode_example(v) for v in good + list(bad.values())]
    paths = write_split(root, "train", [encoded[:3] + encoded[5:7], encoded[3:5] + encoded[7:]])
    schema.write_dataset_info(str(root), {"counts": {"train": {"examples": 9}}})
    return root, paths, list(bad)


def test_implausible_labels_are_counted_logged_and_refused_when_strict(implausible_split,
                                                                        caplog):
    root, (first, second), wrong = implausible_split
    with caplog.at_level(logging.WARNING, logger="hum3dil_tf.data.records"):
        count = records.count_records(root, "train", schema.read_dataset_info(str(root)))
    assert (count.read, count.with_3d, count.skipped, count.implausible) == (5, 3, 0, 4)
    assert not count.complete and count.as_dict()["implausible"] == 4
    assert count.summary() == ("train: read 5 of 9 records declared in dataset.json; "
                               "4 have implausible labels (logged above)")
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 4
    for where, field in zip([f"record 3 of {first}", f"record 4 of {first}",
                             f"record 2 of {second}", f"record 3 of {second}"], wrong):
        assert any(m.startswith(f"skipped {where}: implausible labels: {field}:")
                   for m in messages), (where, field, messages)
    with pytest.raises(schema.DatasetError, match="strict.*4 have implausible labels"):
        records.count_splits(root, ["train"], strict=True)


def test_implausible_examples_are_left_out_of_evaluation_and_training(implausible_split):
    root, _, _ = implausible_split
    bad_records = records.BadRecords()
    batches = list(pipeline.eval_dataset(root, "train", CONFIG, 16,
                                         bad_records=bad_records).as_numpy_iterator())
    assert sorted(i for _, _, m in batches for i in m["id"]) == [
        f"good-{i}".encode() for i in range(5)]
    assert (bad_records.count, bad_records.implausible) == (0, 4)
    assert bad_records.summary().endswith(f"left out 4 records with implausible labels: "
                                          f"{root}/train/train-00000-of-00002.tfrecord (2), "
                                          f"{root}/train/train-00001-of-00002.tfrecord (2)")
    dataset = pipeline.train_dataset(root, "train", CONFIG, 4, frac_3d=0.5, seed=0)
    for _, (x, y) in zip(range(3), dataset.as_numpy_iterator()):
        assert np.abs(y["keypoints_2d"]).max() < 1e4
        centre = x["box_3d"][:, None, :3]
        joints = (y["keypoints_3d"] - centre)[y["keypoints_3d_visibility"] > 0]
        points = (x["points_vehicle"] - centre)[x["points_mask"] > 0]
        assert np.abs(joints).max() < 10 and np.abs(points).max() < 10  # m from the box
        assert x["box_3d"][:, 3:6].min() > 0
    assert np.abs(statistics.mean_pose_box_m(str(root), "train")).max() < 1.0  # m


def test_synthetic_labels_are_all_plausible(synthetic_data):
    counts = records.count_splits(synthetic_data, schema.SPLITS, strict=True)
    assert all(c.complete and c.implausible == 0 for c in counts.values())


def test_more_records_than_declared_are_said_so():
    count = records.RecordCount("val", declared=3, read=20, with_3d=0, skipped=0,
                                 damaged_shards=())
    assert count.summary() == ("val: read 20 of 3 records declared in dataset.json; "
                               "17 more than declared")
    assert not count.complete


def test_values_past_float32_are_refused_and_huge_points_are_implausible():
    values = make_values(np.random.default_rng(0), "huge", 4)
    values["lidar/points"][1, 2] = 3e38  # finite in float32: written, then flagged on reading
    failed = schema.implausible_labels(schema.parse_example(schema.encode_example(values)))
    assert [c for c, f in zip(schema.PLAUSIBILITY_CHECKS, failed.numpy()) if f] == [
        "lidar/points: a point farther from the box centre than the box's diagonal + 1 m"]
    values["lidar/points"][1, 2] = 1e39
    with pytest.raises(ValueError, match=r"^lidar/points: expected finite float32 values "
                                         r"\(magnitude <= 3.4e\+38\), got 1e\+39$"):
        schema.encode_example(values)
    values["lidar/points"][1, 2] = np.nan
    with pytest.raises(ValueError, match="lidar/points: expected finite float32 values.*nan"):
        schema.encode_example(values)


def _fails(main, argv, capsys):
    """The one error line of a CLI that must exit with status 2."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    return lines[-1]


@pytest.mark.parametrize("flag, value, expected", [
    ("--num", "0", "expected an integer >= 1"),
    ("--num", "-5", "expected an integer >= 1"),
    ("--workers", "0", "expected an integer >= 1"),
    ("--seed", "-1", "expected an integer >= 0"),
    ("--val-frac", "1.5", "expected a number in [0, 1)"),
    ("--test-frac", "nan", "expected a number in [0, 1)"),
    ("--min-distance-m", "nan", "expected a number > 0"),
    ("--mean-distance-m", "inf", "expected a number > 0"),
    ("--max-distance-m", "-3", "expected a number > 0"),
    ("--examples-per-subject", "0", "expected an integer >= 1"),
    ("--examples-per-shard", "x", "expected an integer >= 1"),
    ("--max-crop-side-px", "8", "expected an integer >= 16"),
])
def test_synthetic_cli_names_each_bad_flag(tmp_path, capsys, flag, value, expected):
    argv = ["--out", str(tmp_path / "out"), "--num", "4", "--no-progress", flag, value]
    line = _fails(synthetic_cli.main, argv, capsys)
    assert line.startswith(f"python -m hum3dil_tf.data.synthetic: error: argument {flag}: "
                           f"{expected}")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, expected", [
    (["--val-frac", "0.5", "--test-frac", "0.5"],
     "argument --test-frac: expected --val-frac + --test-frac < 1, got 1.0"),
    (["--min-distance-m", "20"],
     "argument --min-distance-m: expected --min-distance-m < --mean-distance-m < "
     "--max-distance-m, got 20.0, 14.5, 45.0"),
    (["--train-mix", "1", "nan", "1"], "argument --train-mix: expected a number >= 0"),
    (["--train-mix", "0", "0", "0"], "argument --train-mix: expected a positive total"),
])
def test_synthetic_cli_checks_flags_together(tmp_path, capsys, argv, expected):
    line = _fails(synthetic_cli.main, ["--out", str(tmp_path / "out"), "--num", "4", *argv],
                  capsys)
    assert expected in line


def test_synthetic_cli_refuses_an_existing_dataset_or_a_file(synthetic_data, tmp_path, capsys):
    line = _fails(synthetic_cli.main, ["--out", synthetic_data, "--num", "4"], capsys)
    assert line == (f"python -m hum3dil_tf.data.synthetic: error: argument --out: "
                    f"{synthetic_data} already holds a dataset (dataset.json); write to a new "
                    "or empty folder")
    (tmp_path / "file").write_text("")
    line = _fails(synthetic_cli.main, ["--out", str(tmp_path / "file"), "--num", "4"], capsys)
    assert line.endswith(f"argument --out: {tmp_path / 'file'}: exists and is not a folder")


def test_wod_inspect_refuses_what_is_not_wod_v2(tmp_path):
    folder = tmp_path / "wod"
    folder.mkdir()
    pq.write_table(pa.table({"a": [1, 2]}), folder / "table.parquet")
    with pytest.raises(SystemExit) as exit_:
        wod_cli.main(["inspect", str(folder / "table.parquet")])
    assert exit_.value.code == (
        f"error: {folder / 'table.parquet'}: not a WOD v2 component file: expected it in a "
        f"folder named after its component ({', '.join(wod_cli.v2.COMPONENTS)})")
    with pytest.raises(SystemExit) as exit_:
        wod_cli.main(["inspect", str(folder), "--format", "v2"])
    assert exit_.value.code == (
        f"error: {folder}: not a WOD v2 root, component folder or component file: expected "
        f"component folders ({', '.join(wod_cli.v2.COMPONENTS)})")


@pytest.mark.parametrize("data_format", ["v1", "v2"])
def test_wod_convert_says_that_a_missing_input_does_not_exist(tmp_path, data_format):
    missing = tmp_path / "nowhere"
    with pytest.raises(SystemExit) as exit_:
        wod_cli.main(["convert", "--format", data_format, "--input", str(missing),
                      "--output", str(tmp_path / "out")])
    assert exit_.value.code == f"error: {missing}: no such file or folder"
    assert not (tmp_path / "out").exists()
