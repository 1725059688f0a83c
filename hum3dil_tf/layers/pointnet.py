"""PointNet encoder (Qi et al., CVPR 2017): a Table 3 backbone in place of the Transformer."""

import keras
import tensorflow as tf

from hum3dil_tf.layers.point_ops import masked_max_pool


@keras.saving.register_keras_serializable(package="hum3dil")
class PointNetEncoder(keras.layers.Layer):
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

    def __init__(self, embed_dim, num_joints=14, mlp_widths=(64, 64, 64, 128, 1024), **kwargs):
        super().__init__(**kwargs)
        self.embed_dim = embed_dim
        self.num_joints = num_joints
        self.mlp_widths = tuple(mlp_widths)
        if not self.mlp_widths:
            raise ValueError("mlp_widths: expected at least one width, got ()")

    def build(self, tokens_shape, points_xyz_shape):
        if len(tokens_shape) != 3 or tokens_shape[-1] is None:
            raise ValueError(f"tokens: expected shape [B, N, C] with known C, got {tokens_shape}")
        if len(points_xyz_shape) != 3 or points_xyz_shape[-1] != 3:
            raise ValueError(f"points_xyz: expected shape [B, N, 3], got {points_xyz_shape}")
        self.point_mlp = []
        shape = (*tokens_shape[:2], 3 + tokens_shape[-1])
        for i, width in enumerate(self.mlp_widths):
            dense = keras.layers.Dense(width, activation="relu", name=f"point_mlp_{i}")
            dense.build(shape)
            shape = dense.compute_output_shape(shape)
            self.point_mlp.append(dense)
        self.joint_head = keras.layers.Dense(self.num_joints * self.embed_dim, name="joint_head")
        self.joint_head.build((tokens_shape[0], self.mlp_widths[-1]))

    def call(self, tokens, points_xyz, mask):
        if mask.shape.rank != 2:
            raise ValueError(f"mask: expected shape [B, N], got {mask.shape}")
        features = tf.concat([points_xyz, tokens], axis=-1)
        for dense in self.point_mlp:
            features = dense(features)
        global_features = masked_max_pool(features, mask)  # [B, mlp_widths[-1]]
        joint_features = self.joint_head(global_features)
        return tf.reshape(joint_features, [-1, self.num_joints, self.embed_dim])

    def compute_output_shape(self, tokens_shape, points_xyz_shape):
        return (tokens_shape[0], self.num_joints, self.embed_dim)

    def compute_mask(self, tokens, mask=None):
        """The point mask is consumed here: joint features carry none."""
        return None

    def get_config(self):
        config = super().get_config()
        config.update(embed_dim=self.embed_dim, num_joints=self.num_joints,
                      mlp_widths=self.mlp_widths)
        return config
