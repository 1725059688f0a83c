"""One pre-norm Transformer encoder layer (self-attention + MLP, each with a residual)."""

import keras


@keras.saving.register_keras_serializable(package="hum3dil")
class TransformerEncoderLayer(keras.layers.Layer):
    """x + MHA(LN(x)), then x + MLP(LN(x)); MLP = Dense(mlp_dim, GELU) -> Dense(embed_dim).

    Pre-norm (LayerNorm before each sub-block) trains stably from random initialisation
    without a learning-rate warm-up. Call: `layer(x, attention_mask)` with x [B, T, embed_dim]
    and attention_mask [B, T, T] (True where query t may attend to key s) -> [B, T, embed_dim].

    Args:
        embed_dim: token width.
        num_heads: attention heads (embed_dim must be divisible by it).
        mlp_dim: hidden width of the MLP.
        dropout: dropout rate on attention weights and after each sub-block.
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

    def build(self, x_shape, attention_mask_shape=None):
        if x_shape[-1] != self.embed_dim:
            raise ValueError(f"x: expected shape [B, T, {self.embed_dim}], got {x_shape}")
        self.attention_norm = keras.layers.LayerNormalization(name="attention_norm")
        self.attention_norm.build(x_shape)
        self.attention = keras.layers.MultiHeadAttention(
            self.num_heads, self.embed_dim // self.num_heads, dropout=self.dropout,
            name="attention")
        self.attention.build(x_shape, x_shape)
        self.mlp_norm = keras.layers.LayerNormalization(name="mlp_norm")
        self.mlp_norm.build(x_shape)
        self.mlp_hidden = keras.layers.Dense(self.mlp_dim, activation="gelu", name="mlp_hidden")
        self.mlp_hidden.build(x_shape)
        self.mlp_output = keras.layers.Dense(self.embed_dim, name="mlp_output")
        self.mlp_output.build((*x_shape[:-1], self.mlp_dim))
        self.dropout_layer = keras.layers.Dropout(self.dropout, name="dropout")

    def call(self, x, attention_mask, training=None):
        y = self.attention_norm(x)
        y = self.attention(y, y, attention_mask=attention_mask, training=training)
        x = x + self.dropout_layer(y, training=training)
        y = self.mlp_output(self.mlp_hidden(self.mlp_norm(x)))
        return x + self.dropout_layer(y, training=training)

    def compute_output_shape(self, x_shape, attention_mask_shape=None):
        return x_shape

    def get_config(self):
        config = super().get_config()
        config.update(embed_dim=self.embed_dim, num_heads=self.num_heads, mlp_dim=self.mlp_dim,
                      dropout=self.dropout)
        return config
