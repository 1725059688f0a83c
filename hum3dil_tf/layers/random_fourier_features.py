"""Random Fourier Features of 3D points (Tancik et al., 2020)."""

import math

import keras


@keras.saving.register_keras_serializable(package="hum3dil")
class RandomFourierFeatures(keras.layers.Layer):
    """P -> [cos 2 pi P B ; sin 2 pi P B] with fixed random frequencies B ~ N(0, sigma^2).

    B [3, output_dim / 2] is a non-trainable weight drawn in build from `seed`, so it is saved
    with the model. Call: points [..., 3] (m) -> features [..., output_dim].

    Args:
        output_dim: D_p, an even number.
        sigma: standard deviation of the entries of B (1/m).
        seed: seed of B's initializer.
    """

    def __init__(self, output_dim, sigma=10.0, seed=0, **kwargs):
        super().__init__(**kwargs)
        if output_dim % 2:
            raise ValueError(f"output_dim: expected an even number, got {output_dim}")
        self.output_dim = output_dim
        self.sigma = sigma
        self.seed = seed

    def build(self, input_shape):
        if input_shape[-1] != 3:
            raise ValueError(f"points: expected shape [..., 3], got {input_shape}")
        self.frequencies = self.add_weight(
            shape=(3, self.output_dim // 2), name="frequencies", trainable=False,
            initializer=keras.initializers.RandomNormal(stddev=self.sigma, seed=self.seed))

    def call(self, points):
        phase = 2 * math.pi * keras.ops.matmul(points, self.frequencies)
        return keras.ops.concatenate([keras.ops.cos(phase), keras.ops.sin(phase)], axis=-1)

    def compute_output_shape(self, input_shape):
        return (*input_shape[:-1], self.output_dim)

    def get_config(self):
        config = super().get_config()
        config.update(output_dim=self.output_dim, sigma=self.sigma, seed=self.seed)
        return config
