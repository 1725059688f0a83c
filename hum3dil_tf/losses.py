"""The HUM3DIL training losses (pure TensorFlow, masked by visibility).

Both terms are mean Euclidean distances over the labelled joints of the batch (visibility > 0,
DESIGN.md §3), with EPSILON inside the square root so that the gradient at a zero distance is
finite. Joints that are not labelled contribute nothing whatever their coordinates, an example
without labels of a kind contributes nothing to that term, and a batch without any gives 0.
"""

import tensorflow as tf

from hum3dil_tf.keypoints import NUM_JOINTS, SHARED_2D_3D

EPSILON = 1e-8  # m² or px², inside the square root
# [14] bool: the joints that L2D compares (both orders share them).
SHARED_JOINTS = tf.constant([joint in SHARED_2D_3D for joint in range(NUM_JOINTS)])


def joint_distances(predicted, target, labelled, epsilon=EPSILON):
    """Euclidean distance per joint [B, J]: predicted, target [B, J, D]; labelled [B, J] bool;
    epsilon (unit²) is added inside the square root (0 for an exact metric).

    Unlabelled targets are replaced by zeros first, so that whatever they hold (even NaN)
    cannot leak into a masked sum or its gradient."""
    target = tf.where(labelled[..., None], target, tf.zeros_like(target))
    return tf.sqrt(tf.reduce_sum(tf.square(predicted - target), axis=-1) + epsilon)


def masked_mean(values, weights):
    """sum(values * weights) / sum(weights), 0 when the weights sum to 0."""
    weights = tf.cast(weights, values.dtype)
    return tf.math.divide_no_nan(tf.reduce_sum(values * weights), tf.reduce_sum(weights))


def loss_3d(keypoints_3d, target_3d, visibility_3d):
    """L3D (m): keypoints_3d, target_3d [B, 14, 3] in one frame (laser order), visibility_3d
    [B, 14] (0 not labelled)."""
    labelled = visibility_3d > 0
    return masked_mean(joint_distances(keypoints_3d, target_3d, labelled), labelled)


def loss_2d(keypoints_2d, keypoints_2d_valid, target_2d, visibility_2d):
    """L2D (px) over the 13 shared joints (index 13 is the head centre in the prediction, the
    forehead in the labels): keypoints_2d [B, 14, 2] projected predictions (full-image px),
    keypoints_2d_valid [B, 14] bool (projection valid), target_2d [B, 14, 2] (camera order),
    visibility_2d [B, 14]."""
    counted = (visibility_2d > 0) & keypoints_2d_valid & SHARED_JOINTS[None]
    return masked_mean(joint_distances(keypoints_2d, target_2d, counted), counted)
