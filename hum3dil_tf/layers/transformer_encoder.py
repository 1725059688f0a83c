"""The HUM3DIL Transformer backbone: point-token embedding, joint tokens, encoder layers."""

import keras
import tensorflow as tf

from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.layers.transformer_encoder_layer import TransformerEncoderLayer, key_padding_bias


@keras.saving.register_keras_serializable(package="hum3dil")
class TransformerEncoder(keras.layers.Layer):
    """Embeds point tokens, prepends learnable joint tokens and runs the encoder layers.

    Call: `layer(tokens, points_xyz, mask)` with tokens [B, N, C], points_xyz [B, N, 3] and
    mask [B, N] (1 real, 0 padding) -> joint features [B, num_joints, embed_dim], the outputs
    at the joint tokens after a final LayerNorm. Padding tokens are masked out of attention as
    keys, so the outputs do not depend on them. points_xyz is not used (a point's position is
    in its token); it is part of the call signature shared with the PointNet backbones.

    Args:
        embed_dim: D0, width of the embedding and of the encoder.
        num_joints: number of joint tokens.
        num_layers, num_heads, mlp_dim, dropout: the TransformerEncoderLayers.
    """

    def __init__(self, embed_dim, num_joints=NUM_JOINTS, num_layers=4, num_heads=8, mlp_dim=1024,
                 dropout=0.0, **kwargs):
        super().__init__(**kwargs)
        if num_layers < 1:
            raise ValueError(f"num_layers: expected at least 1, got {num_layers}")
        self.embed_dim = embed_dim
        self.num_joints = num_joints
        self.num_layers = num_layers
        self.num_heads = num_heads
        self.mlp_dim = mlp_dim
        self.dropout = dropout

    def build(self, tokens_shape, points_xyz_shape=None):
        if len(tokens_shape) != 3 or tokens_shape[-1] is None:
            raise ValueError(f"tokens: expected shape [B, N, C] with known C, got {tokens_shape}")
        policy = self.dtype_policy  # every sublayer computes in the encoder's dtype
        self.embedding = keras.layers.Dense(self.embed_dim, dtype=policy, name="embedding")
        self.embedding.build(tokens_shape)
        self.joint_tokens = self.add_weight(
            shape=(self.num_joints, self.embed_dim), name="joint_tokens",
            initializer=keras.initializers.TruncatedNormal(stddev=0.02))
        sequence_shape = (tokens_shape[0], None, self.embed_dim)
        self.encoder_layers = []
        for i in range(self.num_layers):
            layer = TransformerEncoderLayer(
                self.embed_dim, self.num_heads, self.mlp_dim, self.dropout, dtype=policy,
                name=f"layer_{i}")
            layer.build(sequence_shape)
            self.encoder_layers.append(layer)
        self.output_norm = keras.layers.LayerNormalization(dtype=policy, name="output_norm")
        self.output_norm.build(sequence_shape)

    def call(self, tokens, points_xyz, mask, training=None):
        if mask.shape.rank != 2:
            raise ValueError(f"mask: expected shape [B, N], got {mask.shape}")
        batch = tf.shape(tokens)[0]
        joints = tf.broadcast_to(self.joint_tokens[None], [batch, self.num_joints, self.embed_dim])
        x = tf.concat([joints, self.embedding(tokens)], axis=1)
        key_valid = tf.concat([tf.ones([batch, self.num_joints], tf.bool), mask > 0], axis=1)
        attention_bias = key_padding_bias(key_valid)
        for layer in self.encoder_layers[:-1]:
            x = layer(x, attention_bias, training=training)
        # Only the joint tokens' outputs are used: the last layer updates those alone (the
        # same values, fewer operations: docs/benchmarks.md).
        x = self.encoder_layers[-1](x, attention_bias, query_length=self.num_joints,
                                    training=training)
        # ensure_shape: slicing a sequence of unknown length leaves the joint axis unknown.
        return self.output_norm(tf.ensure_shape(x, [None, self.num_joints, None]))

    def compute_output_shape(self, tokens_shape, points_xyz_shape=None):
        return (tokens_shape[0], self.num_joints, self.embed_dim)

    def compute_mask(self, tokens, points_xyz=None, mask=None):
        """The point mask is consumed here: joint features carry none."""
        return None

    def get_config(self):
        config = super().get_config()
        config.update(embed_dim=self.embed_dim, num_joints=self.num_joints,
                      num_layers=self.num_layers, num_heads=self.num_heads,
                      mlp_dim=self.mlp_dim, dropout=self.dropout)
        return config
