"""PointNet encoder (Qi et al., CVPR 2017), a Table 3 backbone in place of the Transformer,
and PointSetBackbone, what it shares with the PointNet++ encoder."""

import keras
import tensorflow as tf

from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.layers.point_ops import masked_max_pool


class PointSetBackbone(keras.layers.Layer):
    """What the PointNet backbones share: input checks, shared MLPs, and the head that turns
    one global feature [B, C] into joint features [B, num_joints, embed_dim] (a Dense to
    num_joints * embed_dim). Subclasses build their MLPs, then build_joint_head(C)."""

    def __init__(self, embed_dim, num_joints=NUM_JOINTS, **kwargs):
        # Not autocast: point coordinates stay float32 for sampling and grouping; the Dense
        # layers cast their inputs to the compute dtype.
        super().__init__(autocast=False, **kwargs)
        self.embed_dim = embed_dim
        self.num_joints = num_joints

    @staticmethod
    def check_shapes(tokens_shape, points_xyz_shape):
        if len(tokens_shape) != 3 or tokens_shape[-1] is None:
            raise ValueError(f"tokens: expected shape [B, N, C] with known C, got {tokens_shape}")
        if len(points_xyz_shape) != 3 or points_xyz_shape[-1] != 3:
            raise ValueError(f"points_xyz: expected shape [B, N, 3], got {points_xyz_shape}")

    def shared_mlp(self, widths, input_shape, prefix):
        """Built Dense + ReLU layers over the last axis, and their output width."""
        mlp = []
        for i, units in enumerate(widths):
            dense = keras.layers.Dense(units, activation="relu", dtype=self.dtype_policy,
                                       name=f"{prefix}_mlp_{i}")
            dense.build(input_shape)
            input_shape = dense.compute_output_shape(input_shape)
            mlp.append(dense)
        return mlp, input_shape[-1]

    def build_joint_head(self, batch, global_width):
        self.joint_head = keras.layers.Dense(self.num_joints * self.embed_dim,
                                             dtype=self.dtype_policy, name="joint_head")
        self.joint_head.build((batch, global_width))

    def joints(self, features, mask):
        """Masked max-pool of features [B, N, C] -> joint features [B, num_joints, embed_dim]."""
        joint_features = self.joint_head(masked_max_pool(features, mask))
        return tf.reshape(joint_features, [-1, self.num_joints, self.embed_dim])

    def compute_output_shape(self, tokens_shape, points_xyz_shape):
        return (tokens_shape[0], self.num_joints, self.embed_dim)

    def compute_mask(self, tokens, mask=None):
        """The point mask is consumed here: joint features carry none."""
        return None

    def get_config(self):
        config = super().get_config()
        config.update(embed_dim=self.embed_dim, num_joints=self.num_joints)
        return config


@keras.saving.register_keras_serializable(package="hum3dil")
class PointNetEncoder(PointSetBackbone):
    """Shared per-point MLP on [xyz; token], masked max-pool, then Dense -> per-joint features.

    Call: `layer(tokens, points_xyz, mask)` with tokens [B, N, C], points_xyz [B, N, 3] (box
    frame, m) and mask [B, N] (1 real, 0 padding) -> joint features [B, num_joints, embed_dim].
    Padding never wins the max-pool; a pedestrian with no real point pools to zeros, so its
    joint features are the last Dense's bias.
    No batch normalisation: its batch statistics would depend on the padding.

    Args:
        embed_dim: width of each joint feature.
        num_joints: number of joint features.
        mlp_widths: widths of the shared per-point Dense + ReLU layers (the last one is the
            global feature width). The default is Qi et al.'s classification network.
    """

    def __init__(self, embed_dim, num_joints=NUM_JOINTS, mlp_widths=(64, 64, 64, 128, 1024),
                 **kwargs):
        super().__init__(embed_dim, num_joints, **kwargs)
        self.mlp_widths = tuple(mlp_widths)
        if not self.mlp_widths:
            raise ValueError("mlp_widths: expected at least one width, got ()")

    def build(self, tokens_shape, points_xyz_shape):
        self.check_shapes(tokens_shape, points_xyz_shape)
        self.point_mlp, width = self.shared_mlp(
            self.mlp_widths, (*tokens_shape[:2], 3 + tokens_shape[-1]), "point")
        self.build_joint_head(tokens_shape[0], width)

    def call(self, tokens, points_xyz, mask):
        if mask.shape.rank != 2:
            raise ValueError(f"mask: expected shape [B, N], got {mask.shape}")
        features = tf.concat([points_xyz, tokens], axis=-1)
        for dense in self.point_mlp:
            features = dense(features)
        return self.joints(features, mask)

    def get_config(self):
        config = super().get_config()
        config.update(mlp_widths=self.mlp_widths)
        return config
