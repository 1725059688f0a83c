"""Training batches from two endless streams of examples, the 3D-labelled and the 2D-only:
the exact per-batch mix, the sources' shares, the point buckets, and the example cache.

Mix: each stream is batched at its own size, n3 = round(frac_3d * B) (halves round up,
config.num_3d_per_batch) and B - n3, and each batch zips one of each (`mix_batches`), so
EVERY batch holds exactly n3 3D-labelled examples. The 3D examples sit in evenly spaced slots
of the batch (`mixed_order`), so the contiguous per-replica slices that tf.distribute cuts
from a global batch share them fairly.

Sources (several dataset folders): each stream draws its examples from the folders that hold
examples of its kind, example by example at random (`source_weights`: in proportion to their
counts of that kind, or by weights given), before it is batched; so the mix above holds
whatever the sources, and only the make-up of each part varies from batch to batch.

Point buckets (`point_buckets` K > 0): a batch is padded to the smallest of K point counts
(`point_bucket_sizes`) that holds its largest example, not to max_points, so that a step
costs what its points cost and tf.function sees at most K shapes. Batches are grouped by
point count BUCKET_WINDOW_BATCHES at a time: each stream draws the examples of that many
batches at once, sorts them by point count (stable) and deals them out in order, n3 and
B - n3 a batch, so batch j holds the j-th slice of each stream's sorted examples; the batches
of a window then come in a random order. Every batch keeps its exact 3D count and slots, and
a window holds the same examples, with the same sampled points, as the same number of padded
batches drawn with the same seed (only the trailing zero rows differ). tf.data's
bucket_by_sequence_length groups each stream on its own, so the 3D and 2D batches of one
bucket would come at each stream's own rate and could not be paired without a queue or
reweighting.

Example cache (`ExampleCache`): each stream is decoded once, in file order, and held in
memory; the datasets built with the same cache (one per epoch) draw from it, shuffling it in
full on each pass. It pays where decoding competes with training for the CPU
(docs/experiments.md, "The example cache"); it costs the memory of the decoded split.
"""

import tensorflow as tf

from hum3dil_tf.data import decoding, records

BUCKET_WINDOW_BATCHES = 16  # batches grouped by point count at a time (point_buckets)


def point_bucket_sizes(max_points, num_buckets):
    """The point counts a bucketed training batch is padded to: ceil(i * max_points / K) for
    i = 1..K (K = num_buckets), ending at max_points. ValueError unless 1 <= K <= max_points."""
    if not 1 <= num_buckets <= max_points:
        raise ValueError(f"point_buckets: expected 1 to max_points ({max_points}) buckets, got "
                         f"{num_buckets}")
    return tuple(-(-i * max_points // num_buckets) for i in range(1, num_buckets + 1))


def source_weights(counts, weights=()):
    """The share of each source in the stream of one kind (3D-labelled or 2D-only): counts[i]
    is source i's number of examples of that kind, weights (DataConfig.data_weights) its
    weight, or () for weights in proportion to the counts. A source without such an example
    gets 0 and the others are renormalised to sum to 1; all 0 when no source with such an
    example has a weight above 0."""
    raw = [float(weight) if count > 0 else 0.0
           for count, weight in zip(counts, weights or counts)]
    total = sum(raw)
    return [weight / total if total > 0 else 0.0 for weight in raw]


def mixed_order(num_3d, batch_size):
    """Index into concat([3D batch, 2D batch]) for each slot; 3D at slots floor(i B / n3)."""
    slots_3d = {i * batch_size // num_3d: i for i in range(num_3d)}
    others = iter(range(num_3d, batch_size))
    return [slots_3d[slot] if slot in slots_3d else next(others) for slot in range(batch_size)]


def mix_batches(streams, num_3d, batch_size, bucket_sizes=None, seed=None):
    """Endless batches (x, y) [B, ...] of the streams (one or two datasets of (x, y) batches,
    the 3D-labelled first; padded to max_points), mixed by mixed_order.

    bucket_sizes None: each stream yields batches of its share (n3, B - n3). Otherwise
    (point_bucket_sizes) each yields BUCKET_WINDOW_BATCHES times its share at once, dealt by
    point count into that many batches, each cut to its bucket (module docstring); seed (an
    int or None) then orders the batches of each window."""
    order = mixed_order(num_3d, batch_size) if len(streams) == 2 else list(range(batch_size))
    if bucket_sizes is None:
        if len(streams) == 1:
            return streams[0]
        return tf.data.Dataset.zip(tuple(streams)).map(
            lambda *parts: _mix(parts, order), num_parallel_calls=tf.data.AUTOTUNE)
    window = BUCKET_WINDOW_BATCHES
    window_seeds = tf.data.Dataset.random(seed=seed).batch(2)
    windows = tf.data.Dataset.zip((tuple(streams), window_seeds)).map(
        lambda parts, window_seed: _batches_by_points(parts, window, order, window_seed),
        num_parallel_calls=tf.data.AUTOTUNE)
    return windows.unbatch().map(lambda x, y: _pad_to_bucket(x, y, bucket_sizes),
                                 num_parallel_calls=tf.data.AUTOTUNE)


def _mix(parts, order):
    """One batch (x, y) from a batch of each stream: concatenated, then gathered by order."""
    return tf.nest.map_structure(lambda *tensors: tf.gather(tf.concat(tensors, 0), order),
                                 *parts)


def _batches_by_points(parts, window, order, seed):
    """(x, y) of `window` batches [window, B, ...] from each stream's draw of window * n
    examples: each stream's examples sorted by point count and dealt n a batch (batch j gets
    the j-th n of each), the batches mixed by order, then shuffled with the stateless seed."""
    def deal(part):
        ranks = tf.argsort(tf.reduce_sum(part[0]["points_mask"], axis=-1), stable=True)
        return tf.nest.map_structure(
            lambda t: tf.reshape(tf.gather(t, ranks), [window, -1, *t.shape[1:]]), part)

    dealt = [deal(part) for part in parts]
    batches = tf.nest.map_structure(
        lambda *tensors: tf.gather(tf.concat(tensors, 1), order, axis=1), *dealt)
    shuffled = tf.random.experimental.stateless_shuffle(tf.range(window), seed)
    return tf.nest.map_structure(lambda t: tf.gather(t, shuffled), batches)


def _pad_to_bucket(x, y, bucket_sizes):
    """A batch whose points are padded to max_points -> the same padded to the smallest of
    bucket_sizes that holds its largest point count (only zero rows are cut)."""
    largest = tf.cast(tf.reduce_max(tf.reduce_sum(x["points_mask"], axis=-1)), tf.int32)
    sizes = tf.constant(bucket_sizes, tf.int32)
    size = sizes[tf.searchsorted(sizes, largest[None])[0]]
    return dict(x, points_vehicle=x["points_vehicle"][:, :size],
                points_mask=x["points_mask"][:, :size]), y


class ExampleCache:
    """The decoded examples of training splits, held in memory and shared by every training
    dataset built with this cache (pipeline.train_dataset(..., cache=...)), e.g. one per
    epoch: a record's parsing, JPEG decoding and resizing run once per process, not at every
    draw.

    Point sampling and augmentation still draw anew each time (they come after the cache);
    a stream's examples are shuffled in full on each pass, from a fixed first order (the
    shards in file order), so datasets built with the same seed give the same batches. A
    stream is decoded in one pass on its first use. Memory: each example's crop
    (H x W x 3 float32) and its points (N x 3 float32) plus small fields (summary()).
    """

    def __init__(self):
        self._streams = {}
        self.count = 0  # examples held
        self.nbytes = 0  # of their crops and points, bytes

    def summary(self):
        """One line, e.g. 'held 4800 decoded examples in memory (their crops and points: 150
        MB)'."""
        return (f"held {self.count} decoded examples in memory (their crops and points: "
                f"{self.nbytes / 1e6:.0f} MB)")

    def stream(self, files, has_3d, config):
        """(the cached dataset of decoded examples, their count) of the records of files
        with (has_3d) or without 3D labels, decoded at the crop size of config."""
        key = (tuple(files), has_3d, config.crop_height_px, config.crop_width_px)
        if key not in self._streams:
            checked = records.checked_records(files, shuffle_files=False, seed=None,
                                              reporter=None)
            checked = checked.filter(lambda serialized, is_3d: is_3d == has_3d)
            decode = decoding.decoder(config.crop_height_px, config.crop_width_px)
            examples = checked.map(lambda serialized, is_3d: decode(serialized),
                                   num_parallel_calls=tf.data.AUTOTUNE).cache()
            # One full pass fills the cache (a later pass reads it) and counts the stream.
            count, nbytes = (int(n) for n in examples.reduce(
                (tf.constant(0, tf.int64),) * 2, _add_example_bytes))
            self._streams[key] = examples, count
            self.count += count
            self.nbytes += nbytes
        return self._streams[key]


def _add_example_bytes(total, example):
    """Running (count, bytes of the crop and the points) over decoded examples."""
    nbytes = 4 * (tf.size(example["image"], tf.int64) + tf.size(example["points"], tf.int64))
    return total[0] + 1, total[1] + nbytes
