"""The records of a dataset split: which of them parse, and how many.

A record that does not parse (garbage bytes, a feature of the wrong size or not finite, an
image that is not a JPEG) is skipped. The check runs on every record without raising:
parsing runs in a nested one-element dataset with `ignore_errors`, and only a failure takes
the slow Python path that logs it. A shard whose TFRecord framing is damaged (truncated, bad
checksum, not a TFRecord file) ends at the damage. A record that parses but whose labels are
implausible (schema.implausible_labels: a box of no size, keypoints or points far outside
the image or the box) is skipped alike, by the same vectorised check, and counted on its own.

Counting: `count_records` makes one pass over a split and returns a `RecordCount`: the
records read, those skipped (each logged once, with its file, index and reason; those with
implausible labels apart), the shards that end early, against the count dataset.json
declares. It is the one place that counts: training streams drop bad records silently (they
repeat and read ahead, so they would count a record many times), and an evaluation pass
counts into a `BadRecords` only when given one.
"""

import collections
import dataclasses
import logging
import os
import re
import threading

import tensorflow as tf

from hum3dil_tf.data import schema

SHARDS_READ_AT_ONCE = 8
REASON_CHARS = 200

_log = logging.getLogger(__name__)


class BadRecords:
    """The records skipped because they do not parse or have implausible labels
    (schema.implausible_labels): a count per file of each (thread-safe).

    Each bad record is logged (a warning) the first time it is skipped and counted every
    time; reset() starts a new count (e.g. each epoch).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._per_file = collections.Counter()
        self._implausible_per_file = collections.Counter()
        self._logged = set()

    @property
    def count(self):
        """Records skipped because they do not parse, since the last reset()."""
        with self._lock:
            return sum(self._per_file.values())

    @property
    def implausible(self):
        """Records skipped for implausible labels, since the last reset()."""
        with self._lock:
            return sum(self._implausible_per_file.values())

    def add(self, path, index, reason, implausible=False):
        """Counts record `index` (0-based) of file `path` as skipped, because it does not
        parse or (implausible) for its labels; logs why, once."""
        with self._lock:
            (self._implausible_per_file if implausible else self._per_file)[path] += 1
            first_time = (path, index) not in self._logged
            self._logged.add((path, index))
        if first_time:
            _log.warning("skipped record %d of %s: %s", index, path, reason)

    def summary(self):
        """One line with the counts and the files, e.g. for the end of an epoch; '' if none."""
        parts = []
        with self._lock:
            for per_file, what in ((self._per_file, "skipped {} records that do not parse"),
                                   (self._implausible_per_file,
                                    "left out {} records with implausible labels")):
                if per_file:
                    files = ", ".join(f"{path} ({n})" for path, n in sorted(per_file.items()))
                    parts.append(f"{what.format(sum(per_file.values()))}: {files}")
        return "; ".join(parts)

    def reset(self):
        with self._lock:
            self._per_file.clear()
            self._implausible_per_file.clear()


@dataclasses.dataclass(frozen=True)
class RecordCount:
    """One pass over a split (count_records).

    declared: examples that dataset.json declares for the split, or None.
    read: records that parse and whose labels are plausible (the examples training or
    evaluation uses); with_3d: those of them with 3D labels. skipped: records that do not
    parse. damaged_shards: shards whose framing ends early (their remaining records cannot be
    read or counted). implausible: records that parse but whose labels are implausible
    (schema.implausible_labels), left out like those that do not parse.
    """

    split: str
    declared: object  # int or None
    read: int
    with_3d: int
    skipped: int
    damaged_shards: tuple
    implausible: int = 0

    @property
    def complete(self):
        """Every declared record was read, none skipped, none implausible, no shard damaged."""
        return (self.read == self.declared and not self.skipped and not self.implausible
                and not self.damaged_shards)

    def summary(self):
        """One line, e.g. 'test: read 12 of 20 records declared in dataset.json; ...'."""
        if self.declared is None:
            line = (f"{self.split}: read {self.read} records (dataset.json declares no count "
                    f"for {self.split})")
        else:
            line = f"{self.split}: read {self.read} of {self.declared} records declared in " \
                   "dataset.json"
        problems = []
        if self.skipped:
            problems.append(f"{self.skipped} did not parse (logged above)")
        if self.implausible:
            problems.append(f"{self.implausible} have implausible labels (logged above)")
        missing = (None if self.declared is None
                   else self.declared - self.read - self.skipped - self.implausible)
        if self.damaged_shards:
            problems.append("damaged shards end early: " + ", ".join(self.damaged_shards))
        elif missing is not None and missing > 0:
            problems.append(f"{missing} missing")
        elif missing is not None and missing < 0:
            problems.append(f"{-missing} more than declared")
        return "; ".join([line] + problems)

    def as_dict(self):
        """The counts as JSON values (split, declared, read, skipped, implausible,
        damaged_shards)."""
        return {"split": self.split, "declared": self.declared, "read": self.read,
                "skipped": self.skipped, "implausible": self.implausible,
                "damaged_shards": list(self.damaged_shards)}


def total(counts):
    """The RecordCount of one split over several dataset folders, from each folder's: the
    sums (declared None when a folder declares none), damaged shards of them all."""
    declared = [count.declared for count in counts]
    return RecordCount(counts[0].split, None if None in declared else sum(declared),
                       sum(count.read for count in counts),
                       sum(count.with_3d for count in counts),
                       sum(count.skipped for count in counts),
                       tuple(shard for count in counts for shard in count.damaged_shards),
                       sum(count.implausible for count in counts))


TFRECORD_FRAMING_BYTES = 16  # per record: length (8), its CRC (4), the data's CRC (4)


def count_splits(root, splits, strict=False):
    """{split: RecordCount} of the dataset folder root (count_records).

    Raises FileNotFoundError (no dataset.json, a split without shards), schema.DatasetError
    for an invalid dataset.json and, when strict, for a split that is not complete."""
    info = schema.read_dataset_info(root)
    counts = {split: count_records(root, split, info) for split in splits}
    for count in counts.values():
        if strict and not count.complete:
            raise schema.DatasetError(f"{root}/{count.split}: not every declared record was "
                                      f"read (strict): {count.summary()}")
    return counts


def count_records(root, split, info):
    """The RecordCount of split under the dataset folder root, in one pass over its shards;
    info is its dataset.json (schema.read_dataset_info). Each bad record is logged once.
    A shard is damaged when its records' framed sizes do not add up to the file's size.
    Raises FileNotFoundError when the split has no shards."""
    files = shard_files(root, split)
    bad_records = BadRecords()
    check = _record_checker(bad_records)
    read = with_3d = 0
    damaged = []
    for path in files:
        checked = _read_shard(path).map(check, num_parallel_calls=tf.data.AUTOTUNE)
        shard_read, shard_3d, framed_bytes = (int(n) for n in checked.reduce(
            (tf.constant(0, tf.int64),) * 3, _add_record))
        read, with_3d = read + shard_read, with_3d + shard_3d
        if framed_bytes != os.path.getsize(path):
            damaged.append(os.path.basename(path))
    return RecordCount(split, schema.declared_examples(info, split), read, with_3d,
                       bad_records.count, tuple(damaged), bad_records.implausible)


def _add_record(total, record):
    """Running (read, with_3d, framed bytes) over checked records (serialized, ok, has_3d)."""
    serialized, ok, has_3d = record
    return (total[0] + tf.cast(ok, tf.int64), total[1] + tf.cast(ok & has_3d, tf.int64),
            total[2] + tf.cast(tf.strings.length(serialized), tf.int64) + TFRECORD_FRAMING_BYTES)


def shard_files(root, split):
    """The shards root/split/*.tfrecord in file order; FileNotFoundError when there are none."""
    files = schema.split_files(root, split)
    if not files:
        raise FileNotFoundError(f"{root}/{split}: no *.tfrecord shards (expected "
                                f"DIR/{split}/*.tfrecord, see docs/CONTRACTS.md)")
    return files


def _read_shard(path):
    """(path, index, serialized) for each record of one shard; a damaged shard ends early."""
    records = tf.data.TFRecordDataset(path).ignore_errors(log_warning=False)
    return records.enumerate().map(lambda index, serialized: (path, index, serialized))


def usable_records(files):
    """The serialized records of files that parse and have plausible labels (those training
    and evaluation use), shards read as in evaluation; the others are dropped silently."""
    return checked_records(files, shuffle_files=False, seed=None, reporter=None).map(
        lambda serialized, has_3d: serialized)


def checked_records(files, shuffle_files, seed, reporter):
    """(serialized, has_3d) of the records of files that parse and have plausible labels.

    Shards are read SHARDS_READ_AT_ONCE at a time, in parallel, a record from each in turn
    (in file order unless shuffle_files). The other records are dropped, and counted and
    logged by `reporter` (a BadRecords) unless it is None.
    """
    paths = tf.data.Dataset.from_tensor_slices(files)
    if shuffle_files:
        paths = paths.shuffle(len(files), seed=seed, reshuffle_each_iteration=True)
    records = paths.interleave(_read_shard, cycle_length=min(len(files), SHARDS_READ_AT_ONCE),
                               num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
    checked = records.map(_record_checker(reporter), num_parallel_calls=tf.data.AUTOTUNE)
    checked = checked.filter(lambda serialized, ok, has_3d: ok)
    return checked.map(lambda serialized, ok, has_3d: (serialized, has_3d))


def _record_checker(reporter):
    """(path, index, serialized) -> (serialized, ok, has_3d), ok when the record parses and
    its labels are plausible; a bad record is counted and logged by reporter (a BadRecords)
    unless it is None."""
    def check(path, index, serialized):
        ok, has_3d = _parses(serialized)
        if reporter is not None:
            ok = tf.cond(ok, lambda: ok, lambda: tf.reshape(tf.py_function(
                lambda *args: _report(reporter, *args), [path, index, serialized], tf.bool),
                []))
        return serialized, ok, has_3d
    return check


@tf.function  # traced once per process: tf.data would trace it anew for every dataset
def _parses(serialized):
    """(ok, has_3d) of one serialized record: ok when it parses, holds a JPEG and has
    plausible labels; False, not an error, where _inspect raises."""
    parsed = tf.data.Dataset.from_tensors(serialized).map(_inspect).ignore_errors(
        log_warning=False)
    return parsed.concatenate(
        tf.data.Dataset.from_tensors((False, False))).take(1).get_single_element()


def _inspect(serialized):
    """(ok, has_3d) of a record that parses: ok when it holds a JPEG and its labels are
    plausible (schema.implausible_labels); raises for a record that does not parse."""
    ok, has_3d, _ = _inspect_labels(serialized)
    return ok, has_3d


def _inspect_labels(serialized):
    """_inspect's (ok, has_3d) and the plausibility checks failed (bool [checks])."""
    features = schema.parse_example(serialized)
    jpeg_shape = tf.io.extract_jpeg_shape(features["image/encoded"])
    failed = schema.implausible_labels(features)
    return (tf.reduce_all(jpeg_shape > 0) & ~tf.reduce_any(failed),
            tf.reduce_any(features["keypoints/3d_visibility"] > 0), failed)


def _report(reporter, path, index, serialized):
    """The slow path for a bad record: logs it with the reason; returns False (not ok)."""
    implausible = False
    try:
        ok, _, failed = _inspect_labels(serialized)
        checks = [check for check, fails in zip(schema.PLAUSIBILITY_CHECKS, failed) if fails]
        implausible = bool(checks)
        reason = ("implausible labels: " + "; ".join(checks) if implausible
                  else "empty JPEG" if not ok else "unknown error")
    except tf.errors.OpError as error:
        message = re.sub(r"\{\{function_node [^}]*\}\}|\[Op:\w+\]( name:.*)?", "",
                         error.message).strip()
        reason = message.splitlines()[0][:REASON_CHARS]
    reporter.add(path.numpy().decode(), int(index.numpy()), reason, implausible)
    return False
