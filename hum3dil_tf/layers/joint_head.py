"""The linear head mapping each joint feature to a 3D position, about a pose prior."""

import keras

from hum3dil_tf.keypoints import NUM_JOINTS

KERNEL_STDDEV = 1e-3


@keras.saving.register_keras_serializable(package="hum3dil")
class JointHead(keras.layers.Layer):
    """One Dense(3) shared by all joints (embed_dim * 3 + 3 parameters, the paper's head),
    whose output is added to a fixed pose prior.

    The prior [num_joints, 3] (box frame, m) is a non-trainable weight, zeros unless set with
    `set_pose_prior` (training sets it to the mean training pose). The Dense kernel starts
    small (truncated normal, stddev KERNEL_STDDEV: about 1.6 cm of output on 256 LayerNorm-ed
    features), so an untrained model predicts the prior within centimetres, while every weight
    upstream still gets a gradient from the first step. With Keras' default (Glorot) kernel
    the untrained joints land about 1 m from the box centre in every coordinate, and training
    spends its first hundreds of steps undoing that offset. The paper does not say how its
    head is initialised.

    Call: joint features [B, J, embed_dim] -> joints [B, J, 3] in the box frame (m).

    Args:
        num_joints: J, the rows of the pose prior.
    """

    def __init__(self, num_joints=NUM_JOINTS, **kwargs):
        super().__init__(**kwargs)
        self.num_joints = num_joints

    def build(self, input_shape):
        if input_shape[-2] not in (None, self.num_joints):
            raise ValueError(f"joint features: expected {self.num_joints} joints, got shape "
                             f"{input_shape}")
        self.dense = keras.layers.Dense(
            3, kernel_initializer=keras.initializers.TruncatedNormal(stddev=KERNEL_STDDEV),
            dtype=self.dtype_policy, name="dense")
        self.dense.build(input_shape)
        self.pose_prior = self.add_weight(shape=(self.num_joints, 3), initializer="zeros",
                                          trainable=False, name="pose_prior")

    def set_pose_prior(self, pose_box_m):
        """Sets the prior to pose_box_m [num_joints, 3] (box frame, m)."""
        self.pose_prior.assign(pose_box_m)

    def call(self, joint_features):
        return self.dense(joint_features) + self.pose_prior

    def compute_output_shape(self, input_shape):
        return (*input_shape[:-1], 3)

    def get_config(self):
        config = super().get_config()
        config.update(num_joints=self.num_joints)
        return config
