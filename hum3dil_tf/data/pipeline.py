"""The tf.data input pipeline: TFRecord shards -> the batches of docs/CONTRACTS.md: (x, y)
for training (`train_dataset`), (x, y, metadata) for evaluation (`eval_dataset`); x holds the
model's inputs and nothing else.

Order, as in tensorflow/models: files -> parallel interleave over the shards -> shuffle ->
map(decode, AUTOTUNE) -> batch -> prefetch. The records that do not parse or have implausible
labels are dropped on the way (records); decoding makes an example and its model inputs
(decoding); training batches mix two streams exactly (batching).

Training: two streams, the examples with 3D labels (any keypoints/3d_visibility > 0) and the
others (2D-only), each shuffled, repeated on its own and batched at its own size, then mixed
so that every batch holds exactly round(frac_3d * B) 3D-labelled examples, optionally in
point buckets (batching). The batches never end (use steps_per_epoch); a stream that a batch
needs but that holds no example raises an InvalidArgumentError naming it (after one pass over
the split finds none). Optional augmentation (`augment.augment_example`). Random choices are
stateless, drawn from `seed`: datasets built with the same seed give the same batches
(iterating one dataset object a second time reshuffles, as tf.data does). With an
ExampleCache (batching) each stream is decoded once and drawn from memory, then points are
sampled and augmented as above.

Several sources (a list of dataset folders): each of the two streams draws its examples from
the folders' streams of its kind (one per folder, as above, seeded apart) at random in
proportion to their sizes or to weights given (tf.data's sample_from_datasets;
batching.source_weights), then is batched: every batch keeps its exact 3D share. With one
folder the batches are those of a single dataset, draw for draw. `source_names` names the
folders for the reports.

Evaluation: one pass in a fixed order (a record from each shard in turn, shards in file
order; the shards of several folders one list, folder after folder), no shuffle, no
augmentation; the last batch may be smaller. Its batches are
(x, y, metadata), metadata {`id` (string [B]), `class` (string [B], "pedestrian" or
"cyclist"), `num_points` (int32 [B], the points of the record before trimming), `box_2d`
(float32 [B, 4], the camera box, px), `box_3d` (float32 [B, 7], the labelled box, whatever
box noise gave the model), and the exact labels (decoding.to_model_inputs)}. Points are trimmed
with a seed drawn from the example's id, so an example is always sampled alike.
"""

import functools
import os
import re

import tensorflow as tf

from hum3dil_tf.config import DataConfig, num_3d_per_batch
from hum3dil_tf.data import batching, decoding, records, schema
from hum3dil_tf.data.augment import augment_example




def train_dataset(root, split, config, batch_size, *, frac_3d=DataConfig.frac_3d,
                  point_buckets=0, augment=False, seed=None, shuffle_buffer=1024, cache=None,
                  data_weights=(), counts=None):
    """Endless training batches (x, y) of split `split` of the dataset folder `root` (or of
    several), each with exactly round(frac_3d * batch_size) 3D-labelled examples (module
    docstring).

    Args:
      root: dataset folder (DIR/{train,val,test}/*.tfrecord), or a list of them: the sources.
      split: "train", "val" or "test".
      config: a ModelConfig (or anything with max_points, crop_height_px, crop_width_px).
      batch_size: B.
      frac_3d: share of 3D-labelled examples in each batch (0 and 1 allowed).
      point_buckets: 0 pads every batch to max_points; K > 0 pads each to the smallest of
        batching.point_bucket_sizes(max_points, K) that holds its points, in batches grouped
        by point count (batching).
      augment: flip, point jitter and colour jitter (augment.augment_example).
      seed: None, or an int that makes shuffling, sampling and augmentation repeatable.
      shuffle_buffer: records held by each shuffle buffer (without a cache).
      cache: None decodes every record at each draw; a batching.ExampleCache decodes each
        once and holds it (the streams then shuffle in full on each pass).
      data_weights: with several folders, the weight of each in the 3D and in the 2D part of
        a batch, () for in proportion to its examples of the kind (batching.source_weights).
      counts: with several folders, the records.RecordCount of split of each (None: counted
        here, one pass over each); one folder needs neither.

    Raises:
      FileNotFoundError: no shards in root/split.
      ValueError: batch_size < 1, frac_3d outside [0, 1], point_buckets outside
        [0, max_points].
    """
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    if not 0.0 <= frac_3d <= 1.0:
        raise ValueError(f"frac_3d: expected a fraction in [0, 1], got {frac_3d}")
    bucket_sizes = (batching.point_bucket_sizes(config.max_points, point_buckets)
                    if point_buckets else None)
    roots = folders(root)
    files = [records.shard_files(folder, split) for folder in roots]
    if len(roots) > 1 and counts is None:
        counts = [records.count_records(folder, split, schema.read_dataset_info(folder))
                  for folder in roots]
    num_3d = num_3d_per_batch(frac_3d, batch_size)
    window = batching.BUCKET_WINDOW_BATCHES if point_buckets else 1
    streams = []
    for has_3d, size in ((True, num_3d), (False, batch_size - num_3d)):
        if not size:
            continue
        kind = "3D-labelled" if has_3d else "2D-only"
        where = (f"{roots[0]}/{split} has" if len(roots) == 1 else
                 f"none of {', '.join(f'{folder}/{split}' for folder in roots)} has")
        missing = (f"{where} no usable {kind} examples, but frac_3d={frac_3d} puts "
                   f"{size} of them in every batch of {batch_size}")
        if len(roots) == 1:
            stream_seed = None if seed is None else seed + int(has_3d)
            stream = _training_stream(files[0], has_3d, config, augment, stream_seed,
                                      shuffle_buffer, missing, cache)
        else:
            kind_counts = [count.with_3d if has_3d else count.read - count.with_3d
                           for count in counts]
            stream = _sources_stream(files, has_3d, batching.source_weights(
                kind_counts, data_weights), config, augment, seed, shuffle_buffer, missing,
                cache)
        streams.append(stream.batch(size * window, drop_remainder=True))
    batches = batching.mix_batches(streams, num_3d, batch_size, bucket_sizes,
                                   seed=None if seed is None else seed + 2)
    return batches.prefetch(tf.data.AUTOTUNE)


def folders(root):
    """[root] for one dataset folder, the list of them for several (a list or tuple)."""
    return list(root) if isinstance(root, (list, tuple)) else [root]


def source_names(roots):
    """A short name for each dataset folder of roots, for reports and history columns
    (val_<name>_mpjpe_3d_cm): its folder's name, each character but letters, digits and _
    replaced by _; where two would be alike, the names of the folders above are put before
    each (a/data, b/data: a_data, b_data), and failing that (names alike all the way up) the
    whole path's and its position (a_x_y_1, a_x_y_2 for a/x-y and a/x_y)."""
    parts = [[re.sub(r"\W", "_", part) for part in os.path.abspath(root).split(os.sep) if part]
             or ["root"] for root in roots]
    for depth in range(1, max(len(p) for p in parts) + 1):
        names = ["_".join(p[-depth:]) for p in parts]
        if len(set(names)) == len(names):
            return names
    return [f"{'_'.join(p)}_{i + 1}" for i, p in enumerate(parts)]


def eval_dataset(root, split, config, batch_size, *, seed=None, bad_records=None,
                 box_noise=None):
    """One ordered pass of batches (x, y, metadata) over split `split` of the dataset folder
    `root` (module docstring); root (one folder or several), split, config and batch_size as
    train_dataset's.

    seed: None or an int: an example's point sample depends only on it and the example's id.
    bad_records: a records.BadRecords that counts and logs the skipped records (None: they
    are dropped silently; records.count_records counts a split).
    box_noise: None, or a box_noise.BoxNoise: each box perturbed as a detector's, its points
    and crop re-taken from the record with it (box_noise.perturb_example).

    Raises FileNotFoundError (no shards in root/split), ValueError (batch_size < 1).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    files = [path for folder in folders(root) for path in records.shard_files(folder, split)]
    checked = records.checked_records(files, shuffle_files=False, seed=None,
                                      reporter=bad_records)
    decode = decoding.evaluation_decoder(config.crop_height_px, config.crop_width_px,
                                         config.max_points, seed or 0, box_noise)
    examples = checked.map(lambda serialized, is_3d: decode(serialized),
                           num_parallel_calls=tf.data.AUTOTUNE)
    return examples.batch(batch_size).prefetch(tf.data.AUTOTUNE)


def _training_stream(files, has_3d, config, augment, seed, shuffle_buffer, missing, cache):
    """Endless (x, y) examples with (has_3d) or without 3D labels; with an ExampleCache,
    drawn from its decoded examples (a full shuffle on each pass)."""
    decode = decoding.decoder(config.crop_height_px, config.crop_width_px)
    # repeat() ends only when the stream is empty; then the next element raises.
    raising = _raising(missing).map(decode)
    if cache is None:
        checked = records.checked_records(files, shuffle_files=True, seed=seed, reporter=None)
        checked = checked.filter(lambda serialized, is_3d: is_3d == has_3d)
        serialized = checked.map(lambda serialized, is_3d: serialized)
        serialized = serialized.shuffle(shuffle_buffer, seed=seed, reshuffle_each_iteration=True)
        examples = serialized.repeat().map(decode, num_parallel_calls=tf.data.AUTOTUNE)
    else:
        examples, count = cache.stream(files, has_3d, config)
        examples = examples.shuffle(max(count, 1), seed=seed, reshuffle_each_iteration=True)
        examples = examples.repeat()
    seeds = tf.data.Dataset.random(seed=seed).batch(2)
    to_inputs = _training_inputs(config.max_points, augment)
    return tf.data.Dataset.zip((examples.concatenate(raising), seeds)).map(
        to_inputs, num_parallel_calls=tf.data.AUTOTUNE)


# Several sources: source i's stream of a kind is seeded seed + (1 if 3D else 0)
# + SOURCE_SEED_STRIDE * i, the draw among them seed + 3 + (1 if 3D else 0) (seed + 2 orders
# the bucket windows): no two alike.
SOURCE_SEED_STRIDE = 5


def _sources_stream(files, has_3d, weights, config, augment, seed, shuffle_buffer, missing,
                    cache):
    """Endless (x, y) examples of one kind drawn from the sources (files: the shards of each)
    with weights (batching.source_weights), each source's stream that of _training_stream;
    a source of weight 0 is left out, and with every weight 0 each source's stream raises
    `missing` at its first draw."""
    chosen = [i for i, weight in enumerate(weights) if weight > 0] or range(len(files))
    streams = [_training_stream(files[i], has_3d, config, augment,
                                None if seed is None else seed + int(has_3d)
                                + SOURCE_SEED_STRIDE * i, shuffle_buffer, missing, cache)
               for i in chosen]
    if len(streams) == 1:
        return streams[0]
    shares = [weights[i] for i in chosen] if any(weights) else None
    return tf.data.Dataset.sample_from_datasets(
        streams, shares, seed=None if seed is None else seed + 3 + int(has_3d))


@functools.lru_cache(maxsize=None)  # traced once per process and setting (decoding.decoder)
def _training_inputs(max_points, augment):
    """A tf.function (example, example_seed [2] int64) -> (x, y) of a training example."""
    @tf.function
    def to_inputs(example, example_seed):
        sample_seed, augment_seed = tf.unstack(
            tf.random.experimental.stateless_split(example_seed, 2))
        if augment:
            example = augment_example(example, augment_seed)
        x, y, _ = decoding.to_model_inputs(example, max_points, sample_seed)
        return x, y
    return to_inputs


def _raising(message):
    """A dataset of serialized records whose first element raises InvalidArgumentError."""
    def fail(_):
        with tf.control_dependencies([tf.debugging.Assert(False, [message])]):
            return tf.constant(b"")
    return tf.data.Dataset.from_tensors(0).map(fail)
