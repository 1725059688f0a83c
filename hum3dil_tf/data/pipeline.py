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

Evaluation: one pass in a fixed order (a record from each shard in turn, shards in file
order), no shuffle, no augmentation; the last batch may be smaller. Its batches are
(x, y, metadata), metadata {`id` (string [B]), `class` (string [B], "pedestrian" or
"cyclist"), `num_points` (int32 [B], the points of the record before trimming), `box_2d`
(float32 [B, 4], the camera box, px), `box_3d` (float32 [B, 7], the labelled box, whatever
box noise gave the model), and the exact labels (decoding.to_model_inputs)}. Points are trimmed
with a seed drawn from the example's id, so an example is always sampled alike.
"""

import functools

import tensorflow as tf

from hum3dil_tf.config import DataConfig, num_3d_per_batch
from hum3dil_tf.data import batching, decoding, records
from hum3dil_tf.data.augment import augment_example




def train_dataset(root, split, config, batch_size, *, frac_3d=DataConfig.frac_3d,
                  point_buckets=0, augment=False, seed=None, shuffle_buffer=1024, cache=None):
    """Endless training batches (x, y) of split `split` of the dataset folder `root`, each
    with exactly round(frac_3d * batch_size) 3D-labelled examples (module docstring).

    Args:
      root: dataset folder (DIR/{train,val,test}/*.tfrecord).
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
    files = records.shard_files(root, split)
    num_3d = num_3d_per_batch(frac_3d, batch_size)
    window = batching.BUCKET_WINDOW_BATCHES if point_buckets else 1
    streams = []
    for has_3d, size in ((True, num_3d), (False, batch_size - num_3d)):
        if not size:
            continue
        kind = "3D-labelled" if has_3d else "2D-only"
        missing = (f"{root}/{split} has no usable {kind} examples, but frac_3d={frac_3d} puts "
                   f"{size} of them in every batch of {batch_size}")
        stream_seed = None if seed is None else seed + int(has_3d)
        streams.append(_training_stream(files, has_3d, size * window, config, augment,
                                        stream_seed, shuffle_buffer, missing, cache))
    batches = batching.mix_batches(streams, num_3d, batch_size, bucket_sizes,
                                   seed=None if seed is None else seed + 2)
    return batches.prefetch(tf.data.AUTOTUNE)


def eval_dataset(root, split, config, batch_size, *, seed=None, bad_records=None,
                 box_noise=None):
    """One ordered pass of batches (x, y, metadata) over split `split` of the dataset folder
    `root` (module docstring); root, split, config and batch_size as train_dataset's.

    seed: None or an int: an example's point sample depends only on it and the example's id.
    bad_records: a records.BadRecords that counts and logs the skipped records (None: they
    are dropped silently; records.count_records counts a split).
    box_noise: None, or a box_noise.BoxNoise: each box perturbed as a detector's, its points
    and crop re-taken from the record with it (box_noise.perturb_example).

    Raises FileNotFoundError (no shards in root/split), ValueError (batch_size < 1).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    files = records.shard_files(root, split)
    checked = records.checked_records(files, shuffle_files=False, seed=None,
                                      reporter=bad_records)
    decode = decoding.evaluation_decoder(config.crop_height_px, config.crop_width_px,
                                         config.max_points, seed or 0, box_noise)
    examples = checked.map(lambda serialized, is_3d: decode(serialized),
                           num_parallel_calls=tf.data.AUTOTUNE)
    return examples.batch(batch_size).prefetch(tf.data.AUTOTUNE)


def _training_stream(files, has_3d, size, config, augment, seed, shuffle_buffer, missing,
                     cache):
    """Endless batches of `size` examples with (has_3d) or without 3D labels; with an
    ExampleCache, drawn from its decoded examples (a full shuffle on each pass)."""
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
    examples = tf.data.Dataset.zip((examples.concatenate(raising), seeds)).map(
        to_inputs, num_parallel_calls=tf.data.AUTOTUNE)
    return examples.batch(size, drop_remainder=True)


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
