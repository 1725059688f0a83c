"""The WOD conversion as an Apache Beam pipeline on the DirectRunner (optional extra)."""

import dataclasses

import pytest

import wod_fixtures as F
from hum3dil_tf.data import schema
from hum3dil_tf.data.wod import __main__ as cli
from hum3dil_tf.data.wod import examples

pytest.importorskip("apache_beam")


def test_direct_runner_converts_training_and_validation(tmp_path, capsys):
    training, validation = tmp_path / "training", tmp_path / "validation"
    training.mkdir()
    validation.mkdir()
    segment = F.make_segment()
    twin = dataclasses.replace(segment, name="seg_two")
    F.write_v1(training / "seg_one.tfrecord", segment)
    (training / "broken.tfrecord").write_bytes(b"not a tfrecord")
    F.write_v1(validation / "seg_two.tfrecord", twin)
    cli.main(["convert", "--format", "v1", "--input", str(training), "--input", str(validation),
              "--output", str(tmp_path / "out"), "--runner", "DirectRunner"])
    found = F.read_converted(tmp_path / "out")
    per_segment = 3 * len(segment.frames)
    splits = {}
    for example_id, (split, example) in found.items():
        F.assert_example_matches_truth(segment if example_id.startswith("seg_one") else twin,
                                       example)
        wod_split = "training" if example_id.startswith("seg_one") else "validation"
        assert split == examples.assign_split(wod_split, example["subject_id"].decode(), 0)
        splits[split] = splits.get(split, 0) + 1
    assert splits["train"] == per_segment and splits.get("val", 0) + splits["test"] == per_segment
    kept = {s: splits.get(s, 0) for s in schema.SPLITS}
    dropped = {r: F.EXPECTED_PER_FRAME[r] * 2 * len(segment.frames) for r in examples.DROP_REASONS}
    dropped["corrupt"] = 1
    info = schema.read_dataset_info(str(tmp_path / "out"))
    assert info["counts"] == kept and info["dropped"] == dropped
    printed = capsys.readouterr()
    assert f"kept 12: train 6, val {kept['val']}, test {kept['test']}" in printed.out
    assert "  corrupt 1:" in printed.out
    for name in schema.split_files(str(tmp_path / "out"), "train"):
        assert name.rsplit("/", 1)[1].startswith("train-0000") and "-of-" in name
