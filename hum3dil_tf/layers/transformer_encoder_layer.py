"""One pre-norm Transformer encoder layer (self-attention + MLP, each with a residual)."""

import keras

# Added to the attention logits of padding keys: exp(-1e9 - max) is exactly 0 in float32.
PADDING_BIAS = -1e9


def key_padding_bias(key_valid):
    """Additive attention bias [B, 1, 1, S] (0 for a real key, PADDING_BIAS for padding) from
    key_valid [B, S] (bool, True for a real key)."""
    return keras.ops.where(key_valid, 0.0, PADDING_BIAS)[:, None, None, :]


@keras.saving.register_keras_serializable(package="hum3dil")
class TransformerEncoderLayer(keras.layers.Layer):
    """x + MHA(LN(x)), then x + MLP(LN(x)); MLP = Dense(mlp_dim, GELU) -> Dense(embed_dim).

    Pre-norm (LayerNorm before each sub-block) trains stably from random initialisation
    without a learning-rate warm-up. Call: `layer(x, attention_bias, query_length)` with x
    [B, T, embed_dim] and attention_bias broadcastable to the logits [B, num_heads, Q, T],
    added before the softmax (e.g. key_padding_bias [B, 1, 1, T]; None for none) ->
    [B, Q, embed_dim]. Q = T, or query_length when given: then only the first query_length
    tokens are updated (they still attend to all T), which is all a last layer whose other
    outputs are discarded needs to compute.

    The attention runs as keras.ops.dot_product_attention on the projections of a Keras
    MultiHeadAttention (its weights and their layout are Keras'). Keras' own call accepts only
    a boolean mask, which it applies with a `where` over all B x heads x T x T logits after
    materialising the mask at that size; an additive [B, 1, 1, T] bias avoids that and lets
    ONNX Runtime run an Add, not a Where, over the logits (timings: docs/benchmarks.md,
    "Additive key-padding bias"). Dropout applies to each sub-block's output; the attention
    weights are not dropped.

    Args:
        embed_dim: token width.
        num_heads: attention heads (embed_dim must be divisible by it).
        mlp_dim: hidden width of the MLP.
        dropout: dropout rate on each sub-block's output (not on the attention weights).
    """

    def __init__(self, embed_dim, num_heads, mlp_dim, dropout=0.0, **kwargs):
        super().__init__(**kwargs)
        if embed_dim % num_heads:
            raise ValueError(
                f"embed_dim ({embed_dim}) must be divisible by num_heads ({num_heads})")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.mlp_dim = mlp_dim
        self.dropout = dropout

    def build(self, x_shape, attention_bias_shape=None):
        if x_shape[-1] != self.embed_dim:
            raise ValueError(f"x: expected shape [B, T, {self.embed_dim}], got {x_shape}")
        policy = self.dtype_policy  # every sublayer computes in the layer's dtype
        self.attention_norm = keras.layers.LayerNormalization(dtype=policy,
                                                              name="attention_norm")
        self.attention_norm.build(x_shape)
        self.attention = keras.layers.MultiHeadAttention(
            self.num_heads, self.embed_dim // self.num_heads, dtype=policy, name="attention")
        self.attention.build(x_shape, x_shape)
        self.mlp_norm = keras.layers.LayerNormalization(dtype=policy, name="mlp_norm")
        self.mlp_norm.build(x_shape)
        self.mlp_hidden = keras.layers.Dense(self.mlp_dim, activation="gelu", dtype=policy,
                                             name="mlp_hidden")
        self.mlp_hidden.build(x_shape)
        self.mlp_output = keras.layers.Dense(self.embed_dim, dtype=policy, name="mlp_output")
        self.mlp_output.build((*x_shape[:-1], self.mlp_dim))
        self.dropout_layer = keras.layers.Dropout(self.dropout, dtype=policy, name="dropout")

    def call(self, x, attention_bias=None, query_length=None, training=None):
        y = self.attention_norm(x)
        queries = y if query_length is None else y[:, :query_length]
        attention = self.attention
        y = keras.ops.dot_product_attention(  # [B, Q or T, heads, head_dim] in, [B, Q, ...] out
            attention.query_dense(queries), attention.key_dense(y), attention.value_dense(y),
            bias=attention_bias)
        y = attention.output_dense(y)
        x = x if query_length is None else x[:, :query_length]
        x = x + self.dropout_layer(y, training=training)
        y = self.mlp_output(self.mlp_hidden(self.mlp_norm(x)))
        return x + self.dropout_layer(y, training=training)

    def compute_output_shape(self, x_shape, attention_bias_shape=None, query_length=None):
        return x_shape if query_length is None else (x_shape[0], query_length, x_shape[2])

    def get_config(self):
        config = super().get_config()
        config.update(embed_dim=self.embed_dim, num_heads=self.num_heads, mlp_dim=self.mlp_dim,
                      dropout=self.dropout)
        return config
