"""U-Net (Ronneberger et al., 2015) turning the [RGB; D] crop into a pixel feature map F."""

import keras


@keras.saving.register_keras_serializable(package="hum3dil")
class UNet(keras.layers.Layer):
    """Encoder-decoder with skip connections, randomly initialised.

    Each encoder level is two 3x3 convolutions (Conv -> BatchNorm -> ReLU), followed by a 2x2
    max-pool except at the last (bottleneck) level. Each decoder level mirrors one encoder
    level: bilinear 2x upsampling, a 3x3 convolution to that level's width, concatenation with
    the encoder's output at that resolution (the skip), then two 3x3 convolutions. A final 1x1
    convolution maps to output_dim channels. With filters (32, 64, 128, 256) the decoder widths
    are 256 (the bottleneck), 128, 64, 32, as in the paper.

    Call: images [B, H, W, C_in] -> features [B, H, W, output_dim]. H and W must be divisible
    by 2^(len(filters) - 1).

    Args:
        filters: encoder widths, shallow to deep.
        output_dim: channels of the output feature map (D_f).
    """

    def __init__(self, filters=(32, 64, 128, 256), output_dim=32, **kwargs):
        super().__init__(**kwargs)
        self.filters = tuple(filters)
        self.output_dim = output_dim
        if len(self.filters) < 2:
            raise ValueError(f"filters: expected at least 2 levels, got {self.filters}")

    @property
    def size_multiple_px(self):
        """H and W of the input must be multiples of this."""
        return 2 ** (len(self.filters) - 1)

    def _conv_bn_relu(self, width, name):
        return [keras.layers.Conv2D(width, 3, padding="same", use_bias=False, name=f"{name}_conv"),
                keras.layers.BatchNormalization(name=f"{name}_bn"),
                keras.layers.ReLU(name=f"{name}_relu")]

    def build(self, input_shape):
        if len(input_shape) != 4 or input_shape[-1] is None:
            raise ValueError(f"images: expected shape [B, H, W, C] with known C, got {input_shape}")
        height, width = input_shape[1], input_shape[2]
        for name, size in (("height", height), ("width", width)):
            if size is not None and size % self.size_multiple_px:
                raise ValueError(f"images: {name} {size} px is not divisible by "
                                 f"{self.size_multiple_px} (2^(len(filters) - 1))")
        self.encoder = [self._conv_bn_relu(f, f"enc{i}_a") + self._conv_bn_relu(f, f"enc{i}_b")
                        for i, f in enumerate(self.filters)]
        self.pool = keras.layers.MaxPooling2D(2, name="pool")
        self.up = keras.layers.UpSampling2D(2, interpolation="bilinear", name="up")
        self.decoder = []
        for i in reversed(range(len(self.filters) - 1)):
            f = self.filters[i]
            self.decoder.append((self._conv_bn_relu(f, f"dec{i}_up"),
                                 self._conv_bn_relu(f, f"dec{i}_a") +
                                 self._conv_bn_relu(f, f"dec{i}_b")))
        self.output_conv = keras.layers.Conv2D(self.output_dim, 1, name="output_conv")
        # Build every sublayer with its known input shape.
        shape = tuple(input_shape)
        skip_shapes = []
        for level, layers in enumerate(self.encoder):
            if level:
                shape = self.pool.compute_output_shape(shape)
            shape = self._build_sequence(layers, shape)
            skip_shapes.append(shape)
        for (up_layers, conv_layers), skip_shape in zip(self.decoder, reversed(skip_shapes[:-1])):
            shape = self._build_sequence(up_layers, self.up.compute_output_shape(shape))
            shape = self._build_sequence(conv_layers, (*shape[:-1], shape[-1] + skip_shape[-1]))
        self.output_conv.build(shape)

    @staticmethod
    def _build_sequence(layers, shape):
        for layer in layers:
            layer.build(shape)
            shape = layer.compute_output_shape(shape)
        return shape

    @staticmethod
    def _run_sequence(layers, x, training):
        for layer in layers:
            x = layer(x, training=training)
        return x

    def call(self, images, training=None):
        x = images
        skips = []
        for level, layers in enumerate(self.encoder):
            if level:
                x = self.pool(x)
            x = self._run_sequence(layers, x, training)
            skips.append(x)
        for (up_layers, conv_layers), skip in zip(self.decoder, reversed(skips[:-1])):
            x = self._run_sequence(up_layers, self.up(x), training)
            x = keras.ops.concatenate([x, skip], axis=-1)
            x = self._run_sequence(conv_layers, x, training)
        return self.output_conv(x)

    def compute_output_shape(self, input_shape):
        return (*input_shape[:-1], self.output_dim)

    def get_config(self):
        config = super().get_config()
        config.update(filters=self.filters, output_dim=self.output_dim)
        return config
