"""Own frames -> dataset (hum3dil_tf.data.own): the COCO mapping in both keypoints_2d.json
forms, the IoU matching, 3D labels, splits by sequence, the summary, bad input named (and
--strict), and the dataset read by the input pipeline; tiny frames made here."""

import json
import os

import numpy as np
import pytest
import tensorflow as tf
from conftest import tiny_model_config
from PIL import Image

from hum3dil_tf.data import pipeline, records, schema
from hum3dil_tf.data.own import (camera_keypoints_from_coco, coco_keypoints_from_camera,
                                 read_keypoints_2d, write_keypoints_2d)
from hum3dil_tf.data.own import __main__ as own_cli
from hum3dil_tf.data.own import coco, convert, folder
from hum3dil_tf.frames.boxes import Box3D, points_in_box, write_boxes
from hum3dil_tf.frames.calibration import Calibration, write_calibration
from hum3dil_tf.frames.points import write_points
from hum3dil_tf.predict import frame_rows

WIDTH, HEIGHT = 120, 90
K = np.array([[60.0, 0.0, 59.5], [0.0, 60.0, 44.5], [0.0, 0.0, 1.0]])
# Points' frame x forward, y left, z up -> OpenCV camera (x right, y down, z forward).
T_CAMERA_FROM_POINTS = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                                 [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
SIZE_M = (0.6, 0.6, 1.8)
CENTRES = {"a": (5.0, 0.0, 0.0), "b": (5.0, 1.2, 0.0), "c": (5.0, -1.2, 0.0)}
# COCO index -> the project's camera-order index, written out as docs/conventions.md says.
COCO_TO_CAMERA = {0: 0, **{5 + j: 1 + j for j in range(12)}}
FOREHEAD = 13


def coco_person(offset=0.0, unlabelled=(9,), occluded=(6, 12)):
    """COCO [x, y, v] * 17 in OpenCV px, coordinates exact in float32; eyes and ears labelled
    too (they must be ignored)."""
    values = []
    for k in range(17):
        v = 0 if k in unlabelled else 1 if k in occluded else 2
        values += [30.25 + 2.5 * k + offset, 10.75 + 3.0 * k, v]
    return values


def person_bbox(rectangle_wod, shift_px=0.0):
    """A COCO bbox [x, y, w, h] (OpenCV px) of a box's rectangle (WOD px), shifted along x."""
    x_min, y_min, x_max, y_max = rectangle_wod
    return [x_min - 0.5 + shift_px, y_min - 0.5, x_max - x_min, y_max - y_min]


def calibration():
    return Calibration(K, np.zeros(5), (WIDTH, HEIGHT), T_CAMERA_FROM_POINTS)


def boxes_of(centres):
    return [Box3D(np.array(c), np.array(SIZE_M), 0.0, box_id) for box_id, c in centres.items()]


def rectangles(centres=CENTRES):
    return dict(zip(centres, folder.box_rectangles(boxes_of(centres), calibration())))


def write_frame(path, keypoints_2d=(), form="ids", keypoints_3d=None, frame_info=None,
                centres=CENTRES, empty=(), seed=0):
    """A frame folder at path: a 120 x 90 PNG, 40 points in each box but those of empty,
    calibration.json, boxes.json, keypoints_2d.json (annotations in form, or a raw JSON
    value when form is None) and optionally keypoints_3d.json and frame.json."""
    rng = np.random.default_rng(seed)
    os.makedirs(path)
    Image.fromarray(rng.integers(0, 256, (HEIGHT, WIDTH, 3), np.uint8)).save(
        os.path.join(path, "image.png"))
    points = [np.array(c) + rng.uniform(-0.25, 0.25, (40, 3)) * [1, 1, 3]
              for box_id, c in centres.items() if box_id not in empty]
    points.append(rng.uniform(-1, 1, (10, 3)) + [12.0, 0.0, 0.0])  # a wall, in no box
    write_points(os.path.join(path, "points.npy"), np.concatenate(points))
    write_calibration(os.path.join(path, "calibration.json"), calibration())
    write_boxes(os.path.join(path, "boxes.json"), boxes_of(centres))
    if form is None:
        with open(os.path.join(path, "keypoints_2d.json"), "w") as f:
            json.dump(keypoints_2d, f)
    else:
        write_keypoints_2d(os.path.join(path, "keypoints_2d.json"), list(keypoints_2d), form)
    if keypoints_3d is not None:
        with open(os.path.join(path, "keypoints_3d.json"), "w") as f:
            json.dump(keypoints_3d, f)
    if frame_info is not None:
        with open(os.path.join(path, "frame.json"), "w") as f:
            json.dump(frame_info, f)


def read_dataset(root):
    """{id: (split, {feature: NumPy value})} of every record of the dataset folder root."""
    out = {}
    for split in schema.SPLITS:
        for path in schema.split_files(root, split):
            for serialized in tf.data.TFRecordDataset(path):
                values = {k: v.numpy() for k, v in schema.parse_example(serialized).items()}
                out[values["id"].decode()] = (split, values)
    return out


def convert_quietly(frames, out, **options):
    return convert.convert_frames(str(frames), str(out), convert.ConvertOptions(**options),
                                  progress=False)


def expected_labels(coco_values):
    """The camera-order labels of COCO values, by the table of docs/conventions.md."""
    coco_values = np.asarray(coco_values, np.float64).reshape(17, 3)
    uv, visibility = np.zeros((14, 2)), np.zeros(14, np.int64)
    for k, j in COCO_TO_CAMERA.items():
        if coco_values[k, 2] > 0:
            uv[j] = coco_values[k, :2] + 0.5
            visibility[j] = coco_values[k, 2]
    return uv, visibility


def test_both_keypoints_2d_forms_give_the_labels_given_plus_half_a_pixel(tmp_path):
    person = coco_person()
    write_frame(tmp_path / "frames" / "by_id", [{"id": "b", "keypoints": person}])
    bbox = person_bbox(rectangles()["b"])
    write_frame(tmp_path / "frames" / "detected", [{"keypoints": person, "bbox": bbox,
                                                    "score": 0.9}], form="coco")
    convert_quietly(tmp_path / "frames", tmp_path / "data")
    examples = read_dataset(tmp_path / "data")
    uv, visibility = expected_labels(person)
    for frame in ("by_id", "detected"):
        values = examples[f"own/{frame}/b"][1]
        np.testing.assert_array_equal(values["keypoints/2d"].reshape(14, 2), uv)
        np.testing.assert_array_equal(values["keypoints/2d_visibility"], visibility)
        assert values["keypoints/2d_visibility"][FOREHEAD] == 0
        assert values["keypoints/2d_visibility"][COCO_TO_CAMERA[9]] == 0  # v = 0 given
        assert set(values["keypoints/2d_visibility"][[2, 4]]) == {1, 2}  # v = 1 and 2 kept
        assert not np.any(values["keypoints/3d_visibility"])
        assert values["object/class"] == b"pedestrian"
    # The eyes and ears are not any joint: the labelled coordinates are exactly those of the
    # 13 mapped COCO keypoints, each + 0.5.
    labelled = uv[visibility > 0]
    coco_xy = np.asarray(person, np.float64).reshape(17, 3)
    assert not any(np.any(np.all(labelled == coco_xy[k, :2] + 0.5, axis=1)) for k in range(1, 5))
    assert sorted(examples) == ["own/by_id/b", "own/detected/b"]  # a and c are unlabelled


def test_project_to_coco_and_back_is_the_identity_on_the_13_mapped_joints():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-50, 1900, (14, 2))
    visibility = rng.integers(1, 3, 14)
    coco_values = coco_keypoints_from_camera(uv, visibility)
    assert len(coco_values) == 51
    assert np.all(np.asarray(coco_values).reshape(17, 3)[1:5] == 0)  # eyes, ears unlabelled
    back_uv, back_visibility = camera_keypoints_from_coco(coco_values)
    np.testing.assert_allclose(back_uv[:13], uv[:13], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back_visibility[:13], visibility[:13])
    assert back_visibility[FOREHEAD] == 0 and np.all(back_uv[FOREHEAD] == 0)
    exact = np.arange(28, dtype=np.float64).reshape(14, 2) * 1.25  # exact in binary
    assert np.array_equal(camera_keypoints_from_coco(
        coco_keypoints_from_camera(exact, np.full(14, 2)))[0][:13], exact[:13])
    coco_xy = np.asarray(coco_keypoints_from_camera(exact, np.full(14, 2))).reshape(17, 3)
    np.testing.assert_array_equal(coco_xy[5, :2], exact[1] - 0.5)  # left shoulder, OpenCV px


def test_write_keypoints_2d_writes_what_read_keypoints_2d_reads(tmp_path):
    person = coco_person()
    path = str(tmp_path / "kp.json")
    write_keypoints_2d(path, [{"id": "p", "keypoints": person, "extra": 1}], form="ids")
    assert json.load(open(path)) == [{"id": "p", "keypoints": person}]
    form, people = read_keypoints_2d(path)
    assert form == "ids" and people[0].box_id == "p"
    write_keypoints_2d(path, [{"keypoints": person, "bbox": [1, 2, 3, 4], "score": 0.5}], "coco")
    form, people = read_keypoints_2d(path)
    assert form == "coco" and people[0].box_id is None
    np.testing.assert_array_equal(people[0].bbox_px, [1.5, 2.5, 4.5, 6.5])
    np.testing.assert_array_equal(people[0].keypoints_2d, expected_labels(person)[0])
    with pytest.raises(ValueError, match="annotation 0: keypoints: expected 51"):
        write_keypoints_2d(path, [{"id": "p", "keypoints": person[:48]}])
    with pytest.raises(ValueError, match="form: expected one of"):
        write_keypoints_2d(path, [], form="openpose")


def test_detector_people_are_matched_greedily_by_iou_and_the_rest_counted(tmp_path):
    rect = rectangles()
    width_a = rect["a"][2] - rect["a"][0]
    people = [
        {"keypoints": coco_person(offset=0.0), "bbox": person_bbox(rect["a"], 0.1)},
        # b: shifted by 0.8 of its width, IoU 0.11: below 0.3, not matched.
        {"keypoints": coco_person(offset=1.0), "bbox": person_bbox(rect["b"],
                                                                   0.8 * width_a)},
        {"keypoints": coco_person(offset=2.0), "bbox": [100.0, 2.0, 10.0, 20.0]},  # no box
        # a again, less overlap: a goes to the first, the higher IoU.
        {"keypoints": coco_person(offset=3.0), "bbox": person_bbox(rect["a"], 0.2 * width_a)},
    ]
    write_frame(tmp_path / "frames" / "f", people, form="coco")
    summary = convert_quietly(tmp_path / "frames", tmp_path / "data")
    examples = read_dataset(tmp_path / "data")
    assert sorted(examples) == ["own/f/a"]
    np.testing.assert_array_equal(examples["own/f/a"][1]["keypoints/2d"].reshape(14, 2),
                                  expected_labels(people[0]["keypoints"])[0])
    assert summary.unmatched_2d == 3
    assert summary.unlabelled_boxes == 2  # b (its person below the IoU) and c
    # A lower threshold matches b's person.
    summary = convert_quietly(tmp_path / "frames", tmp_path / "low", match_iou=0.1)
    assert sorted(read_dataset(tmp_path / "low")) == ["own/f/a", "own/f/b"]
    assert summary.unmatched_2d == 2 and summary.unlabelled_boxes == 1


def test_match_by_iou_takes_the_highest_pairs_first():
    iou = np.array([[0.5, 0.6], [0.9, 0.0], [0.2, 0.25]])
    assert coco.match_by_iou(iou, 0.3) == {1: 0, 0: 1}
    assert coco.match_by_iou(iou, 0.7) == {1: 0}
    assert coco.match_by_iou(np.zeros((2, 0)), 0.3) == {}
    np.testing.assert_allclose(coco.rectangle_iou([[0, 0, 2, 2]], [[1, 0, 3, 2], [5, 5, 6, 6]]),
                               [[1 / 3, 0.0]])


def test_3d_labels_make_3d_examples_and_box_2d_is_the_projected_outline(tmp_path):
    rng = np.random.default_rng(1)
    joints = (np.array(CENTRES["c"]) + rng.uniform(-0.3, 0.3, (14, 3))).tolist()
    visibility = [2] * 12 + [1, 0]
    write_frame(tmp_path / "frames" / "f", [{"id": "a", "keypoints": coco_person()}],
                keypoints_3d=[{"id": "c", "keypoints": joints, "visibility": visibility}])
    summary = convert_quietly(tmp_path / "frames", tmp_path / "data")
    examples = read_dataset(tmp_path / "data")
    values = examples["own/f/c"][1]
    np.testing.assert_allclose(values["keypoints/3d"].reshape(14, 3), joints, atol=1e-6)
    np.testing.assert_array_equal(values["keypoints/3d_visibility"], visibility)
    assert not np.any(values["keypoints/2d_visibility"])
    assert summary.total("with_3d") == 1 and summary.total("with_2d") == 1
    # box/2d: the pinhole projection of the 8 corners (no distortion), + 0.5 px.
    corners = np.array([[x, y, z] for x in (4.7, 5.3) for y in (-1.5, -0.9) for z in (-0.9, 0.9)])
    u = K[0, 2] + K[0, 0] * (-corners[:, 1]) / corners[:, 0] + 0.5
    v = K[1, 2] + K[1, 1] * (-corners[:, 2]) / corners[:, 0] + 0.5
    np.testing.assert_allclose(values["box/2d"], [u.min(), v.min(), u.max(), v.max()],
                               atol=1e-4)
    box = boxes_of({"c": CENTRES["c"]})[0]
    np.testing.assert_array_equal(values["image/crop_box"],
                                  frame_rows.crop_of_box(box, calibration()))
    crop = values["image/crop_box"].astype(int)
    image = tf.io.decode_jpeg(values["image/encoded"]).numpy()
    assert image.shape == (crop[3] - crop[1], crop[2] - crop[0], 3)
    assert len(values["lidar/points"]) == 40
    points = np.load(tmp_path / "frames" / "f" / "points.npy")
    np.testing.assert_array_equal(  # predict's points, from the whole cloud
        values["lidar/points"],
        points[points_in_box(points, box, frame_rows.BOX_MARGIN_M)].astype(np.float32))
    np.testing.assert_array_equal(values["camera/pose"], np.eye(4).reshape(-1))
    np.testing.assert_array_equal(values["camera/timing"], np.zeros(4))
    assert values["camera/rolling_shutter_direction"] == 5
    np.testing.assert_allclose(values["camera/intrinsic"][:4], [60, 60, 60, 45])
    assert values["subject_id"] == b"own/f/c"


def test_near_boxes_keeps_every_point_of_a_turned_box():
    rng = np.random.default_rng(2)
    points = rng.uniform(-3, 3, (20000, 3))
    boxes = [Box3D(np.array([0.5, -0.2, 0.1]), np.array([2.0, 0.5, 1.0]), heading, "p")
             for heading in (0.0, 0.7, -2.1)]
    for box in boxes:
        near = convert.near_boxes(points, [box], 0.15)
        inside = points_in_box(points, box, 0.15)
        assert inside.sum() > 100 and np.all(near[inside]) and near.sum() < 4 * inside.sum()


def test_splits_never_cut_a_sequence_and_are_deterministic(tmp_path):
    lengths = {"s0": 5, "s1": 3, "s2": 2, "s3": 4, "s4": 1, "s5": 3}
    folders = [folder.FrameFolder(f"/x/{s}-{i}", f"{s}-{i}", s, float(i))
               for s, n in lengths.items() for i in range(n)]
    folders += [folder.FrameFolder(f"/x/{name}", name, name) for name in ("lone0", "lone1")]
    seen = set()
    for seed in range(20):
        splits = convert.assign_splits(folders, 0.2, 0.2, seed)
        assert splits == convert.assign_splits(folders, 0.2, 0.2, seed)
        assert set(splits) == set(lengths) | {"lone0", "lone1"}
        frames = {s: sum(lengths.get(q, 1) for q, t in splits.items() if t == s)
                  for s in schema.SPLITS}
        assert frames["test"] >= 4 and frames["val"] >= 4 and frames["train"] >= 1  # 0.2 of 20
        seen.add(tuple(sorted(splits.items())))
    assert len(seen) > 1  # the seed matters
    # Through the files: every example of a sequence lands in its sequence's split.
    for s, n in (("run1", 3), ("run2", 2), ("run3", 2)):
        for i in range(n):
            write_frame(tmp_path / "frames" / f"{s}-{i}", [{"id": "a", "keypoints": coco_person()}],
                        frame_info={"sequence": s, "timestamp": 10.0 + i}, seed=i)
    write_frame(tmp_path / "frames" / "alone", [{"id": "a", "keypoints": coco_person()}])
    summary = convert_quietly(tmp_path / "frames", tmp_path / "data", val_frac=0.2,
                              test_frac=0.2, seed=4)
    by_sequence = {}
    for split, values in read_dataset(tmp_path / "data").values():
        sequence = values["subject_id"].decode().split("/")[1]
        by_sequence.setdefault(sequence, set()).add(split)
    assert sorted(by_sequence) == ["alone", "run1", "run2", "run3"]
    assert all(len(splits) == 1 for splits in by_sequence.values())
    assert sum(c["sequences"] for c in summary.counts.values()) == 4
    assert sum(c["frames"] for c in summary.counts.values()) == 8


def test_summary_counts_skipped_and_unlabelled_boxes(tmp_path, capsys):
    centres = {**CENTRES, "behind": (-5.0, 0.0, 0.0), "off": (5.0, 12.0, 0.0),
               "empty": (5.0, 2.6, 0.0)}
    labels = [{"id": box_id, "keypoints": coco_person()}
              for box_id in ("a", "behind", "off", "empty")]
    write_frame(tmp_path / "frames" / "f0", labels, centres=centres, empty=("empty",))
    write_frame(tmp_path / "frames" / "f1", [{"id": "a", "keypoints": coco_person()}])
    os.remove(tmp_path / "frames" / "f1" / "calibration.json")
    own_cli.main(["--frames", str(tmp_path / "frames"), "--out", str(tmp_path / "data"),
                  "--no-progress"])
    out = capsys.readouterr().out
    info = schema.read_dataset_info(str(tmp_path / "data"))
    assert info["source"] == "own_frames"
    summary = info["summary"]
    assert summary["frames"] == 2 and len(summary["frames_skipped"]) == 1
    assert summary["boxes"] == 6
    assert summary["boxes_skipped"] == {"behind the camera": 1, "no LiDAR point in it": 1,
                                        "outside the image": 1}
    assert summary["unlabelled_boxes"] == 2 and summary["unmatched_2d"] == 0
    assert sum(schema.declared_examples(info, s) for s in schema.SPLITS) == 1
    assert "frames: 2 (1 skipped)" in out
    assert "boxes: 6 (3 skipped, 2 unlabelled)" in out
    assert "examples: 1, with 2D 1, with 3D 0" in out
    assert "unmatched 2D people (no 3D box): 0" in out
    assert "skipped box: behind the camera: 1" in out
    assert f"skipped frame: {tmp_path / 'frames' / 'f1' / 'calibration.json'}" in out


def _two_points_files(path):
    write_points(os.path.join(path, "points.bin"), np.zeros((3, 4)))


def _no_image(path):
    os.remove(os.path.join(path, "image.png"))


def _no_keypoints(path):
    os.remove(os.path.join(path, "keypoints_2d.json"))


def _long_box(path):
    write_boxes(os.path.join(path, "boxes.json"),
                [Box3D(np.array(CENTRES["a"]), np.array([12.0, 0.6, 1.8]), 0.0, "a")])


def _keypoints_2d(annotations):
    def write(path):
        with open(os.path.join(path, "keypoints_2d.json"), "w") as f:
            json.dump(annotations, f)
    return write


FAR = coco_person()
FAR[10 * 3] = -2000.0  # COCO 10, the right wrist, 2000 px left of the image
BAD_FRAMES = {
    "missing image": (_no_image, "bad: image: expected exactly one image.* file"),
    "missing keypoints_2d.json": (_no_keypoints, "bad/keypoints_2d.json: expected an existing "
                                                 "file"),
    "two points files": (_two_points_files, "bad: points: expected exactly one points.* file "
                                            "(.npy, .npz, .bin, .pcd, .ply), got points.bin, "
                                            "points.npy"),
    "a box 12 m long": (_long_box, "bad/boxes.json: box 0: size: expected at most 10 m a side "
                                   "(a person), got [12.0, 0.6, 1.8]"),
    "unknown box id": (_keypoints_2d([{"id": "zz", "keypoints": coco_person()}]),
                       "bad/keypoints_2d.json: annotation 0: id: expected the id of a box of "
                       "boxes.json ('a', 'b', 'c'), got \"zz\""),
    "16 keypoints": (_keypoints_2d([{"id": "a", "keypoints": coco_person()[:48]}]),
                     "bad/keypoints_2d.json: annotation 0: keypoints: expected 51 finite "
                     "numbers (17 COCO keypoints as x, y, v), got 48 numbers"),
    "a point far outside": (_keypoints_2d([{"id": "a", "keypoints": coco_person()},
                                           {"id": "b", "keypoints": FAR}]),
                            "bad/keypoints_2d.json: annotation 1: keypoints: expected labelled "
                            "points at most 1000 px outside the 120 x 90 image, got right_wrist "
                            "at (-2000, 40.75)"),
}


@pytest.mark.parametrize("case", sorted(BAD_FRAMES))
def test_a_bad_frame_is_named_and_skipped_or_with_strict_an_error(case, tmp_path, capsys):
    spoil, message = BAD_FRAMES[case]
    frames = tmp_path / "frames"
    write_frame(frames / "good", [{"id": "a", "keypoints": coco_person()}])
    write_frame(frames / "bad", [{"id": "a", "keypoints": coco_person()}])
    spoil(str(frames / "bad"))
    summary = convert_quietly(frames, tmp_path / "data")
    assert len(summary.frames_skipped) == 1
    assert message in summary.frames_skipped[0], summary.frames_skipped[0]
    assert sorted(read_dataset(tmp_path / "data")) == ["own/good/a"]
    with pytest.raises(SystemExit) as exit_info:
        own_cli.main(["--frames", str(frames), "--out", str(tmp_path / "strict"), "--strict",
                      "--no-progress"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == ["data", "frames"]  # nothing written, no leftover


def test_an_output_folder_that_holds_a_dataset_is_refused_before_any_work(tmp_path, capsys):
    write_frame(tmp_path / "frames" / "f", [{"id": "a", "keypoints": coco_person()}])
    convert_quietly(tmp_path / "frames", tmp_path / "data")
    before = sorted(os.listdir(tmp_path / "data"))
    with pytest.raises(SystemExit) as exit_info:
        own_cli.main(["--frames", str(tmp_path / "frames"), "--out", str(tmp_path / "data")])
    assert exit_info.value.code == 2
    assert "already holds a dataset" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path / "data")) == before


def test_the_input_pipeline_reads_the_dataset_with_its_labels(tmp_path):
    joints = (np.array(CENTRES["b"]) + np.linspace(-0.3, 0.3, 42).reshape(14, 3)).tolist()
    for i in range(4):
        write_frame(tmp_path / "frames" / f"f{i}", [{"id": "a", "keypoints": coco_person(i)}],
                    keypoints_3d=[{"id": "b", "keypoints": joints, "visibility": [2] * 14}],
                    seed=i)
    convert_quietly(tmp_path / "frames", tmp_path / "data", val_frac=0.25, test_frac=0.25)
    root = str(tmp_path / "data")
    counts = records.count_splits(root, schema.SPLITS, strict=True)
    assert [counts[s].read for s in schema.SPLITS] == [4, 2, 2]
    assert all(count.complete for count in counts.values())
    x, y, metadata = next(iter(pipeline.eval_dataset(root, "val", tiny_model_config(), 2)))
    assert x["image"].shape == (2, 32, 16, 3)
    ids = [i.decode() for i in metadata["id"].numpy()]
    assert len(ids) == 2 and ids[0].split("/")[1] == ids[1].split("/")[1]
    for row, example_id in enumerate(ids):
        if example_id.endswith("/a"):
            frame = int(example_id.split("/")[1][1:])
            uv, visibility = expected_labels(coco_person(frame))
            np.testing.assert_array_equal(y["keypoints_2d"][row].numpy(), uv)
            np.testing.assert_array_equal(y["keypoints_2d_visibility"][row].numpy(), visibility)
        else:
            np.testing.assert_allclose(y["keypoints_3d"][row].numpy(), joints, atol=1e-6)
            assert np.all(y["keypoints_3d_visibility"][row].numpy() == 2)
