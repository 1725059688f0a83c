"""A folder of one's own frames -> a dataset folder of the example schema (docs/CONTRACTS.md).

FRAMES/<frame>/ holds one frame each (hum3dil_tf.data.own.folder). Every 3D box becomes one
example as predict.py makes its input (predict.frame_rows.rows_for_boxes): the crop cut from
the box's projected corners, the points in the box grown by BOX_MARGIN_M, the camera as a
still, global-shutter WOD camera in the points' frame (which plays the vehicle frame: identity
poses, zero velocity and times); box/2d is the rectangle of the projected corners (WOD px).
Labels: the 2D keypoints matched to the box (COCO -> camera order, + 0.5 px) and its 3D
keypoints (laser order, the points' frame). A box predict.py would skip (behind the camera,
off the image, no point) is skipped and counted by its reason; a box with neither label is
counted as unlabelled and gives no example.

Splits: by sequence (folder.FrameFolder.sequence), never cutting one: the sequences, sorted by
name and shuffled with the seed, go to test until it holds ceil(test_frac x frames) frames,
then to val until ceil(val_frac x frames), the rest to train (assign_splits).

A bad frame (a missing or unreadable file, an unknown box id, ...: FrameInputError) is skipped
and counted with its one-line reason, or with strict raises. The dataset is written into a
hidden sibling folder `.<name>-*` and renamed to its place when whole, so that an error or an
interrupt leaves nothing at the output path.
"""

import collections
import dataclasses
import io
import math
import os
import shutil
import tempfile

import numpy as np
import tensorflow as tf
import tqdm
from PIL import Image

from hum3dil_tf.data import schema
from hum3dil_tf.data.own import folder as folder_lib
from hum3dil_tf.data.wod.examples import ExampleOptions
from hum3dil_tf.frames import FrameInputError
from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.predict import frame_rows

SOURCE = "own_frames"
SPLIT_BY = ("sequence",)
CAMERA_NAME = 0  # WOD's CameraName UNKNOWN: one's own camera is none of WOD's five
OBJECT_CLASS = "pedestrian"


class ConversionError(ValueError):
    """Frames that cannot become a dataset as asked: an output folder in use, no frame folder,
    no example, or (strict) a bad frame. The message is one line."""


@dataclasses.dataclass(frozen=True)
class ConvertOptions:
    """val_frac, test_frac: shares of the frames for val and test (each in [0, 1), together
    < 1); seed: of the split; match_iou: the least IoU at which a COCO annotation is matched
    to a box; strict: a bad frame is an error instead of skipped; jpeg_quality: of the crops;
    examples_per_shard: records a shard holds at most."""

    val_frac: float = 0.1
    test_frac: float = 0.1
    seed: int = 0
    match_iou: float = 0.3
    strict: bool = False
    jpeg_quality: int = ExampleOptions.jpeg_quality
    examples_per_shard: int = 1024

    def __post_init__(self):
        for name in ("val_frac", "test_frac"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name}: expected a number in [0, 1), got {getattr(self, name)}")
        if self.val_frac + self.test_frac >= 1.0:
            raise ValueError(f"test_frac: expected val_frac + test_frac < 1, got "
                             f"{self.val_frac + self.test_frac}")
        if not 0.0 < self.match_iou <= 1.0:
            raise ValueError(f"match_iou: expected a number in (0, 1], got {self.match_iou}")
        if self.examples_per_shard < 1:
            raise ValueError(f"examples_per_shard: expected >= 1, got {self.examples_per_shard}")


@dataclasses.dataclass
class Summary:
    """What became of the frames: frames found; frames_skipped [one line each]; boxes (of the
    frames read); boxes_skipped {reason: n} (those predict.py skips); unlabelled_boxes
    (neither a 2D nor a 3D label: no example); unmatched_2d (COCO annotations matched to no
    box); counts {split: {examples, with_2d, with_3d, with_both, frames, sequences}}."""

    frames: int = 0
    frames_skipped: list = dataclasses.field(default_factory=list)
    boxes: int = 0
    boxes_skipped: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    unlabelled_boxes: int = 0
    unmatched_2d: int = 0
    counts: dict = dataclasses.field(default_factory=lambda: {
        split: {"examples": 0, "with_2d": 0, "with_3d": 0, "with_both": 0, "frames": 0,
                "sequences": 0} for split in schema.SPLITS})

    def total(self, key):
        """The sum over the splits of counts[split][key] ("examples", "with_2d", ...)."""
        return sum(count[key] for count in self.counts.values())

    def lines(self):
        """The summary as lines of text, for the CLI."""
        lines = [f"frames: {self.frames} ({len(self.frames_skipped)} skipped)",
                 f"boxes: {self.boxes} ({sum(self.boxes_skipped.values())} skipped, "
                 f"{self.unlabelled_boxes} unlabelled)",
                 f"examples: {self.total('examples')}, with 2D {self.total('with_2d')}, with "
                 f"3D {self.total('with_3d')}, with both {self.total('with_both')}",
                 f"unmatched 2D people (no 3D box): {self.unmatched_2d}",
                 "splits: " + ", ".join(f"{split} {c['examples']} examples (frames "
                                        f"{c['frames']}, sequences {c['sequences']})"
                                        for split, c in self.counts.items())]
        lines += [f"skipped box: {reason}: {n}" for reason, n in sorted(self.boxes_skipped.items())]
        lines += [f"skipped frame: {line}" for line in self.frames_skipped]
        return lines

    def as_json(self):
        """Everything but counts, JSON-ready (dataset.json's "summary")."""
        return {"frames": self.frames, "frames_skipped": list(self.frames_skipped),
                "boxes": self.boxes, "boxes_skipped": dict(sorted(self.boxes_skipped.items())),
                "unlabelled_boxes": self.unlabelled_boxes, "unmatched_2d": self.unmatched_2d}


def check_out_dir(out_dir):
    """ConversionError unless out_dir can take the dataset: absent, or an empty folder."""
    if os.path.exists(os.path.join(out_dir, "dataset.json")):
        raise ConversionError(f"{out_dir}: already holds a dataset (dataset.json); write to a "
                              "new or empty folder")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ConversionError(f"{out_dir}: exists and is not a folder")
    if os.path.isdir(out_dir) and os.listdir(out_dir):
        raise ConversionError(f"{out_dir}: holds files; write to a new or empty folder")


def list_frames(frames_dir, strict):
    """(FrameFolders of the sub-folders of frames_dir in name order, [one line per frame
    whose frame.json is bad]); hidden folders are left out. Raises ConversionError when
    there is no frame folder, or for a bad frame.json when strict."""
    if not os.path.isdir(frames_dir):
        raise ConversionError(f"{frames_dir}: expected a folder of frame folders, got no such "
                              "folder")
    names = sorted(name for name in os.listdir(frames_dir)
                   if not name.startswith(".") and os.path.isdir(os.path.join(frames_dir, name)))
    if not names:
        raise ConversionError(f"{frames_dir}: expected one sub-folder per frame, got none")
    folders, bad = [], []
    for name in names:
        try:
            folders.append(folder_lib.frame_folder(os.path.join(frames_dir, name)))
        except FrameInputError as error:
            if strict:
                raise ConversionError(str(error)) from None
            bad.append(str(error))
    return folders, bad


def assign_splits(frame_folders, val_frac, test_frac, seed):
    """{sequence: split} (module docstring): deterministic for the frames and the seed."""
    frames = collections.Counter(f.sequence for f in frame_folders)
    sequences = sorted(frames)
    np.random.default_rng(seed).shuffle(sequences)
    total = sum(frames.values())
    targets = {"test": math.ceil(test_frac * total), "val": math.ceil(val_frac * total)}
    held = {"test": 0, "val": 0}
    splits = {}
    for sequence in sequences:
        split = next((s for s in ("test", "val") if held[s] < targets[s]), "train")
        held[split] = held.get(split, 0) + frames[sequence]
        splits[sequence] = split
    return splits


def _frame_order(frame_folder):
    """Frames by sequence, then timestamp (frames without one last), then folder name."""
    return (frame_folder.sequence, frame_folder.timestamp is None, frame_folder.timestamp or 0.0,
            frame_folder.name)


def _skip_reason(box, skipped):
    """The reason of a Skipped (frame_rows' text without the box and the details)."""
    return skipped.reason.removeprefix(f"box {box.id}: ").split(" (")[0]


def _jpeg(crop, quality):
    buffer = io.BytesIO()
    Image.fromarray(crop).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def _values(frame, box, row, box_2d, labels_2d, labels_3d, jpeg_quality):
    """The schema values of one box's example (module docstring)."""
    keypoints_2d, visibility_2d = labels_2d.get(
        box.id, (np.zeros((NUM_JOINTS, 2)), np.zeros(NUM_JOINTS, np.int64)))
    keypoints_3d, visibility_3d = labels_3d.get(
        box.id, (np.zeros((NUM_JOINTS, 3)), np.zeros(NUM_JOINTS, np.int64)))
    name, sequence = frame.folder.name, frame.folder.sequence
    return {
        "id": f"own/{name}/{box.id}",
        "subject_id": f"own/{sequence}/{box.id}",
        "image/encoded": _jpeg(row["image"], jpeg_quality),
        "image/crop_box": row["crop_box"],
        "camera/name": CAMERA_NAME,
        "camera/intrinsic": row["intrinsic"],
        "camera/extrinsic": row["extrinsic"],
        "camera/width": row["width"],
        "camera/height": row["height"],
        "camera/rolling_shutter_direction": row["rolling_shutter_direction"],
        "camera/pose": row["pose"],
        "camera/velocity": row["velocity"],
        "camera/timing": np.array([row[name] for name in schema.TIMING], np.float64),
        "frame/pose": row["frame_pose"],
        "lidar/points": row["points_vehicle"],
        "box/3d": row["box_3d"],
        "box/2d": box_2d,
        "keypoints/3d": keypoints_3d,
        "keypoints/3d_visibility": visibility_3d,
        "keypoints/2d": keypoints_2d,
        "keypoints/2d_visibility": visibility_2d,
        "object/class": OBJECT_CLASS,
    }


def near_boxes(points, boxes, margin_m):
    """bool [N]: points [N, >= 3] within the axis-aligned bounds (a square about z, the height)
    of any of boxes grown by margin_m: every point of frames.boxes.points_in_box(points, box,
    margin_m) and few others. Comparisons only: a sweep of 150k points costs about 1 ms a box
    this way, against 20 to 40 ms for the box-frame transform of every point (2-core AMD EPYC,
    2026-12-25), so rows_for_boxes is given these points alone."""
    near = np.zeros(len(points), bool)
    for box in boxes:
        reach_xy_m = 0.5 * np.hypot(box.size[0], box.size[1]) + margin_m
        reach = np.array([reach_xy_m, reach_xy_m, 0.5 * box.size[2] + margin_m])
        near |= np.all(np.abs(points[:, :3] - box.center) <= reach, axis=1)
    return near


def frame_examples(frame, summary, jpeg_quality):
    """[(serialized example, has_2d, has_3d)] of one OwnFrame, in box order; counts its boxes
    into summary."""
    points = frame.points[near_boxes(frame.points, frame.boxes, frame_rows.BOX_MARGIN_M)]
    rows = frame_rows.rows_for_boxes(frame.image, points, frame.calibration, frame.boxes)
    summary.boxes += len(frame.boxes)
    summary.unmatched_2d += frame.unmatched_2d
    examples = []
    for (box, row), box_2d in zip(rows, frame.rectangles):
        if isinstance(row, frame_rows.Skipped):
            summary.boxes_skipped[_skip_reason(box, row)] += 1
            continue
        has_2d = box.id in frame.labels_2d and bool(np.any(frame.labels_2d[box.id][1] > 0))
        has_3d = box.id in frame.labels_3d and bool(np.any(frame.labels_3d[box.id][1] > 0))
        if not (has_2d or has_3d):
            summary.unlabelled_boxes += 1
            continue
        values = _values(frame, box, row, box_2d, frame.labels_2d, frame.labels_3d,
                         jpeg_quality)
        examples.append((schema.encode_example(values), has_2d, has_3d))
    return examples


class _SplitShards:
    """The shards of one split, each of at most per_shard records, named when closed; a split
    without a record gets one empty shard (train.py and eval.py read every split)."""

    def __init__(self, directory, split, per_shard):
        self.directory, self.split, self.per_shard = directory, split, per_shard
        self.count, self.temporaries, self.writer = 0, [], None
        os.makedirs(directory)

    def write(self, serialized):
        if self.count % self.per_shard == 0:
            self._next_shard()
        self.writer.write(serialized)
        self.count += 1

    def _next_shard(self):
        if self.writer is not None:
            self.writer.close()
        self.temporaries.append(os.path.join(self.directory,
                                             f".{self.split}-{len(self.temporaries):05d}.partial"))
        self.writer = tf.io.TFRecordWriter(self.temporaries[-1])

    def close(self):
        if self.writer is None:
            self._next_shard()
        self.writer.close()
        for index, temporary in enumerate(self.temporaries):
            os.rename(temporary, schema.shard_path(self.directory, self.split, index,
                                                   len(self.temporaries)))


def dataset_info(frames_dir, options, summary):
    """The dataset.json contents of a converted folder."""
    return {
        "source": SOURCE,
        "frames": os.path.abspath(frames_dir),
        "counts": summary.counts,
        "seed": options.seed,
        "val_frac": options.val_frac,
        "test_frac": options.test_frac,
        "split_rule": "by sequence (frame.json, else the frame folder): sequences sorted by "
                      "name, shuffled with numpy's default_rng(seed), to test until it holds "
                      "ceil(test_frac x frames) frames, then to val alike, the rest to train",
        "match_iou": options.match_iou,
        "crop_margin": frame_rows.CROP_MARGIN,
        "box_margin_m": frame_rows.BOX_MARGIN_M,
        "jpeg_quality": options.jpeg_quality,
        "keypoints_2d": "COCO 17 -> camera order (docs/conventions.md), OpenCV px + 0.5",
        "summary": summary.as_json(),
    }


def _write(frame_folders, splits, out_dir, options, summary, progress):
    """Writes the examples of every frame into out_dir (a new folder), counting into summary."""
    shards = {split: _SplitShards(os.path.join(out_dir, split), split,
                                  options.examples_per_shard) for split in schema.SPLITS}
    sequences = {split: set() for split in schema.SPLITS}
    for frame_folder in tqdm.tqdm(frame_folders, desc="own frames", unit="frame",
                                  disable=not progress):
        try:
            frame = folder_lib.read_frame(frame_folder, options.match_iou)
        except FrameInputError as error:
            if options.strict:
                raise ConversionError(str(error)) from None
            summary.frames_skipped.append(str(error))
            continue
        split = splits[frame_folder.sequence]
        count = summary.counts[split]
        for serialized, has_2d, has_3d in frame_examples(frame, summary, options.jpeg_quality):
            shards[split].write(serialized)
            count["examples"] += 1
            count["with_2d"] += has_2d
            count["with_3d"] += has_3d
            count["with_both"] += has_2d and has_3d
        count["frames"] += 1
        sequences[split].add(frame_folder.sequence)
    for split, split_shards in shards.items():
        split_shards.close()
        summary.counts[split]["sequences"] = len(sequences[split])


def convert_frames(frames_dir, out_dir, options=None, progress=True):
    """Converts the frames of frames_dir into the dataset folder out_dir (module docstring):
    out_dir/{train,val,test}/*.tfrecord and out_dir/dataset.json. Returns the Summary.

    Raises ConversionError (one line) when out_dir is not absent or empty, frames_dir holds no
    frame folder or no frame gives an example, and with options.strict for the first bad
    frame; then nothing is left at out_dir."""
    options = options or ConvertOptions()
    check_out_dir(out_dir)
    frame_folders, bad = list_frames(frames_dir, options.strict)
    summary = Summary(frames=len(frame_folders) + len(bad), frames_skipped=bad)
    splits = assign_splits(frame_folders, options.val_frac, options.test_frac, options.seed)
    frame_folders = sorted(frame_folders, key=_frame_order)
    parent, name = os.path.split(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    partial = tempfile.mkdtemp(prefix=f".{name}-", dir=parent)
    try:
        _write(frame_folders, splits, partial, options, summary, progress)
        if not summary.total("examples"):
            raise ConversionError(f"{frames_dir}: no example in {summary.frames} frames "
                                  f"({len(summary.frames_skipped)} skipped, "
                                  f"{sum(summary.boxes_skipped.values())} boxes skipped, "
                                  f"{summary.unlabelled_boxes} unlabelled)")
        schema.write_dataset_info(partial, dataset_info(frames_dir, options, summary))
        check_out_dir(out_dir)  # another process may have written there meanwhile
        if os.path.isdir(out_dir):
            os.rmdir(out_dir)
        os.rename(partial, out_dir)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return summary
