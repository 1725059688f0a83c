"""Masked point-set ops in TensorFlow: farthest point sampling, ball query, grouping, max-pool.

Sets are batched and padded: points [B, N, 3] (m) with a mask [B, N] (1 real, 0 padding).
Every op ignores padded points, and breaks ties by the lowest index, so results do not depend on
how much padding there is or where it sits (only on the order of the real points).
"""

import tensorflow as tf


def _first_index(condition):
    """Lowest index along the last axis where `condition` [..., N] holds; N where it never does."""
    n = tf.shape(condition)[-1]
    return tf.reduce_min(tf.where(condition, tf.range(n), n), axis=-1)


def squared_distances(a_xyz, b_xyz):
    """[B, S, N] squared distances between a_xyz [B, S, 3] and b_xyz [B, N, 3].

    Summed one coordinate at a time, (dx^2 + dy^2) + dz^2: the same values as reducing a
    [B, S, N, 3] difference over its last axis, without making that tensor. Not
    |a|^2 + |b|^2 - 2ab, which is cheaper still but rounds differently
    near the ball's boundary.
    """
    terms = [tf.square(a_xyz[:, :, None, i] - b_xyz[:, None, :, i]) for i in range(3)]
    return (terms[0] + terms[1]) + terms[2]


def farthest_point_sample(points_xyz, mask, num_centroids):
    """Indices [B, S] int32 of S = num_centroids real points spread by farthest point sampling.

    Starts from the first real point; each next pick is the real point farthest from those
    already picked. Padded points are never picked. When a set has fewer real points than S,
    every real point is picked once and the remaining picks repeat picked points (they are at
    distance 0). A set with no real point gets index 0 throughout (callers mask it out).
    No gradient flows through the choice.
    """
    points_xyz = tf.stop_gradient(points_xyz)
    is_real = mask > 0
    first = _first_index(is_real)
    first = tf.where(first == tf.shape(mask)[-1], tf.zeros_like(first), first)
    # Squared distance to the nearest picked point; -1 keeps padding below every real point.
    nearest_d2 = tf.where(is_real, tf.constant(float("inf"), points_xyz.dtype),
                          tf.constant(-1.0, points_xyz.dtype))
    picks = tf.TensorArray(tf.int32, size=num_centroids)

    def pick(i, last, nearest_d2, picks):
        picks = picks.write(i, last)
        last_xyz = tf.gather(points_xyz, last, batch_dims=1)  # [B, 3]
        d2 = squared_distances(last_xyz[:, None, :], points_xyz)[:, 0]
        nearest_d2 = tf.minimum(nearest_d2, d2)  # padding stays at -1
        # Ties (repeats, duplicate points) go to the lowest index: tf.argmax leaves them open.
        farthest = _first_index(nearest_d2 == tf.reduce_max(nearest_d2, axis=-1, keepdims=True))
        return i + 1, farthest, nearest_d2, picks

    _, _, _, picks = tf.while_loop(
        lambda i, *_: i < num_centroids, pick, (tf.constant(0), first, nearest_d2, picks))
    return tf.transpose(picks.stack())


def ball_query(points_xyz, mask, centroid_indices, radius_m, num_samples):
    """Indices [B, S, K] int32 of the first K = num_samples real points within radius_m.

    points_xyz [B, N, 3] (m), mask [B, N], centroid_indices [B, S] into the points. "First" is
    in index order. A ball with fewer than K points is filled with its first point; a ball with
    none (only when the centroid is a padded point) is filled with the centroid itself.
    """
    centroids_xyz = tf.gather(points_xyz, centroid_indices, batch_dims=1)  # [B, S, 3]
    d2 = squared_distances(centroids_xyz, points_xyz)
    inside = (d2 <= radius_m ** 2) & (mask[:, None, :] > 0)  # [B, S, N]
    n = tf.shape(points_xyz)[1]
    candidates = tf.where(inside, tf.range(n), n)
    # Sentinels make room for K picks when N < K.
    sentinels = tf.fill(tf.concat([tf.shape(candidates)[:2], [num_samples]], 0), n)
    smallest_negated, _ = tf.math.top_k(-tf.concat([candidates, sentinels], -1), k=num_samples)
    indices = -smallest_negated  # ascending: real points first, then sentinels
    fill = tf.where(indices[..., :1] == n, centroid_indices[..., None], indices[..., :1])
    return tf.where(indices == n, fill, indices)


def group_points(points_xyz, features, centroid_indices, group_indices):
    """Groups [B, S, K, 3 + C]: offsets from the centroid (m) concatenated with the features.

    points_xyz [B, N, 3], features [B, N, C], centroid_indices [B, S], group_indices [B, S, K].
    The offsets are computed in the points' dtype, then cast to the features'.
    """
    centroids_xyz = tf.gather(points_xyz, centroid_indices, batch_dims=1)
    offsets_xyz = tf.gather(points_xyz, group_indices, batch_dims=1) - centroids_xyz[:, :, None]
    grouped = tf.gather(features, group_indices, batch_dims=1)
    return tf.concat([tf.cast(offsets_xyz, grouped.dtype), grouped], axis=-1)


def masked_max_pool(features, mask):
    """Max over the real points: features [B, N, C], mask [B, N] -> [B, C].

    Padding never wins the max. A set with no real point pools to zeros.
    """
    is_real = mask[..., None] > 0
    lowest = tf.fill(tf.shape(features), features.dtype.min)
    pooled = tf.reduce_max(tf.where(is_real, features, lowest), axis=-2)
    return tf.where(tf.reduce_any(is_real, axis=-2), pooled, tf.zeros_like(pooled))
