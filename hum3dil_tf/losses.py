"""The HUM3DIL training losses (pure TensorFlow, masked by visibility).

Both terms are as the paper writes them: per sample, the mean Euclidean distance over that
sample's labelled joints (visibility > 0), (1/N_j) Σ_j ||ŷ_j − y_j||, then the mean over the
samples of the batch that have such labels. So every labelled sample weighs the same whatever
its number of labelled joints, and the L3D:L2D balance does not move with the batch's 3D
fraction. EPSILON sits inside the square root so that the gradient at a zero distance is
finite. Joints that are not labelled contribute nothing whatever their coordinates, a sample
without labels of a kind contributes nothing to that term, and a batch without any gives 0.
"""

import numpy as np
import tensorflow as tf

from hum3dil_tf.keypoints import NUM_JOINTS, SHARED_2D_3D

EPSILON = 1e-8  # m² or px², inside the square root
# [14] bool: the joints that L2D compares (both orders share them). NumPy, so that importing
# this module does not start the TensorFlow runtime.
SHARED_JOINTS = np.array([joint in SHARED_2D_3D for joint in range(NUM_JOINTS)])


def joint_distances(predicted, target, labelled, epsilon=EPSILON):
    """Euclidean distance per joint [B, J]: predicted, target [B, J, D]; labelled [B, J] bool;
    epsilon (unit²) is added inside the square root (0 for an exact metric).

    Unlabelled targets are replaced by zeros first, so that whatever they hold (even NaN)
    cannot leak into a masked sum or its gradient."""
    target = tf.where(labelled[..., None], target, tf.zeros_like(target))
    return tf.sqrt(tf.reduce_sum(tf.square(predicted - target), axis=-1) + epsilon)


def per_sample_mean(distances, labelled):
    """Mean over each sample's labelled joints, then over the samples with any: distances
    [B, J], labelled [B, J] bool -> scalar (0 when nothing is labelled)."""
    weights = tf.cast(labelled, distances.dtype)
    per_sample = tf.math.divide_no_nan(tf.reduce_sum(distances * weights, axis=-1),
                                       tf.reduce_sum(weights, axis=-1))
    has_labels = tf.cast(tf.reduce_any(labelled, axis=-1), distances.dtype)
    return tf.math.divide_no_nan(tf.reduce_sum(per_sample * has_labels),
                                 tf.reduce_sum(has_labels))


def loss_3d(keypoints_3d, target_3d, visibility_3d):
    """L3D (m): keypoints_3d, target_3d [B, 14, 3] in one frame (laser order), visibility_3d
    [B, 14] (0 not labelled)."""
    labelled = visibility_3d > 0
    return per_sample_mean(joint_distances(keypoints_3d, target_3d, labelled), labelled)


def loss_2d(keypoints_2d, keypoints_2d_valid, target_2d, visibility_2d):
    """L2D (px) over the 13 shared joints (index 13 is the head centre in the prediction, the
    forehead in the labels): keypoints_2d [B, 14, 2] projected predictions (full-image px),
    keypoints_2d_valid [B, 14] bool (projection valid), target_2d [B, 14, 2] (camera order),
    visibility_2d [B, 14]."""
    counted = (visibility_2d > 0) & keypoints_2d_valid & SHARED_JOINTS[None]
    return per_sample_mean(joint_distances(keypoints_2d, target_2d, counted), counted)
