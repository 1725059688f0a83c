"""The HUM3DIL training losses (pure TensorFlow, masked by visibility).

Both terms are as the paper writes them: per sample, the mean Euclidean distance over that
sample's labelled joints (visibility > 0), (1/N_j) Σ_j ||ŷ_j − y_j||, then the mean over the
samples of the batch that have such labels. So every labelled sample weighs the same whatever
its number of labelled joints, and the L3D:L2D balance does not move with the batch's 3D
fraction. EPSILON sits inside the square root so that the gradient at a zero distance is
finite. Joints that are not labelled contribute nothing whatever their coordinates, a sample
without labels of a kind contributes nothing to that term, and a batch without any gives 0.

HUM3DILLoss is the training loss L3D + lambda_2d * L2D on the model's output dict and the
label dict, which hum3dil_tf.task.HUM3DILTask makes from its λ and applies in compute_loss.
"""

import keras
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


def per_sample_mean(distances, labelled, across_replicas=False):
    """Mean over each sample's labelled joints, then over the samples with any: distances
    [B, J], labelled [B, J] bool -> scalar (0 when nothing is labelled).

    across_replicas: in a tf.distribute replica context, this replica's share of the mean
    over the global batch: its samples' sum divided by the samples with labels of every
    replica (all_replicas_sum), so that the replicas' shares sum to the global mean whatever
    their number of labelled samples; the plain mean with one replica or outside one."""
    weights = tf.cast(labelled, distances.dtype)
    per_sample = tf.math.divide_no_nan(tf.reduce_sum(distances * weights, axis=-1),
                                       tf.reduce_sum(weights, axis=-1))
    has_labels = tf.cast(tf.reduce_any(labelled, axis=-1), distances.dtype)
    num_labelled = tf.reduce_sum(has_labels)
    if across_replicas:
        num_labelled = all_replicas_sum(num_labelled)
    return tf.math.divide_no_nan(tf.reduce_sum(per_sample * has_labels), num_labelled)


def loss_3d(keypoints_3d, target_3d, visibility_3d, across_replicas=False):
    """L3D (m): keypoints_3d, target_3d [B, 14, 3] in one frame (laser order), visibility_3d
    [B, 14] (0 not labelled); across_replicas: per_sample_mean's."""
    labelled = visibility_3d > 0
    return per_sample_mean(joint_distances(keypoints_3d, target_3d, labelled), labelled,
                           across_replicas)


def loss_2d(keypoints_2d, keypoints_2d_valid, target_2d, visibility_2d, across_replicas=False):
    """L2D (px) over the 13 shared joints (index 13 is the head centre in the prediction, the
    forehead in the labels): keypoints_2d [B, 14, 2] projected predictions (full-image px),
    keypoints_2d_valid [B, 14] bool (projection valid), target_2d [B, 14, 2] (camera order),
    visibility_2d [B, 14]; across_replicas: per_sample_mean's."""
    counted = (visibility_2d > 0) & keypoints_2d_valid & SHARED_JOINTS[None]
    return per_sample_mean(joint_distances(keypoints_2d, target_2d, counted), counted,
                           across_replicas)


@keras.saving.register_keras_serializable(package="hum3dil")
class HUM3DILLoss(keras.losses.Loss):
    """loss = L3D + lambda_2d * L2D (paper §2.3) of the model's outputs against the labels,
    the dicts of docs/CONTRACTS.md; HUM3DILTask's (registered: checkpoints of earlier
    versions name it in their compile config).

    Under a tf.distribute strategy each replica's terms are its share of the global batch's
    means (per_sample_mean's across_replicas): tf.distribute sums the replicas' gradients,
    which is then the gradient of the global batch's loss, as a single process computes it
    on that batch. With one replica the terms are the batch's means.

    Args:
        lambda_2d: weight of L2D (px) against L3D (m): TrainConfig.lambda_2d.
    """

    def __init__(self, lambda_2d=0.01, name="hum3dil_loss"):
        super().__init__(name=name, reduction=None)
        self.lambda_2d = lambda_2d

    def call(self, y_true, y_pred):
        return self.terms(y_true, y_pred)["loss"]

    def terms(self, labels, outputs):
        """{"loss", "loss_3d" (m), "loss_2d" (px)}, float32 scalars: this replica's share of
        the global batch's terms (all_replicas_sum of them: the global batch's terms).

        labels: keypoints_3d [B, 14, 3] (vehicle frame, m), keypoints_3d_visibility [B, 14],
        keypoints_2d [B, 14, 2], keypoints_2d_visibility [B, 14]; outputs: keypoints_3d
        [B, 14, 3] (vehicle frame, m), keypoints_2d [B, 14, 2], keypoints_2d_valid [B, 14]
        (bool, or 0/1). L3D is the same in the vehicle frame as in the box frame (a rigid
        motion keeps distances)."""
        term_3d = loss_3d(outputs["keypoints_3d"], labels["keypoints_3d"],
                          labels["keypoints_3d_visibility"], across_replicas=True)
        term_2d = loss_2d(outputs["keypoints_2d"], tf.cast(outputs["keypoints_2d_valid"], tf.bool),
                          labels["keypoints_2d"], labels["keypoints_2d_visibility"],
                          across_replicas=True)
        return {"loss": term_3d + self.lambda_2d * term_2d, "loss_3d": term_3d,
                "loss_2d": term_2d}

    def get_config(self):
        return {"lambda_2d": self.lambda_2d, "name": self.name}


def all_replicas_sum(values):
    """values (a nest of tensors) summed over the replicas of the current tf.distribute
    replica context; unchanged with one replica or outside one."""
    context = tf.distribute.get_replica_context()
    if context is None or context.num_replicas_in_sync == 1:
        return values
    return context.all_reduce(tf.distribute.ReduceOp.SUM, values)
