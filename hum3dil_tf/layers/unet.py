"""U-Net-like encoder-decoder turning the [RGB; D] crop into a pixel feature map F."""

import keras

# Kernel of every spatial convolution and of the max-pools.
KERNEL_SIZE = 3


@keras.saving.register_keras_serializable(package="hum3dil")
class UNet(keras.layers.Layer):
    """Xception-style U-Net with residual blocks, randomly initialised.

    With filters (w_0, w_1, ..., w_n):
      stem:   3x3 stride-2 Conv2D to w_0, BatchNorm, ReLU.
      down blocks, one per w_1 ... w_n: [ReLU, 3x3 SeparableConv2D to w, BatchNorm] x 2, a 3x3
              stride-2 max-pool ("same" padding), plus a residual: a 1x1 stride-2 Conv2D to w of
              the block's input.
      up blocks, one per w_n ... w_0: [ReLU, 3x3 Conv2DTranspose to w, BatchNorm] x 2, x2
              nearest upsampling, plus a residual: a 1x1 Conv2D to w of the block's input
              upsampled x2.
      output: a 3x3 Conv2D to output_dim channels (linear).
    Every convolution has a bias. The stem and the n down blocks each halve the resolution and
    the n + 1 up blocks each double it, so the output is at the input resolution. The blocks
    put ReLU before each convolution and BatchNorm after it, and add the residual after the
    pooling (or upsampling). There are no skip connections across the bottleneck: the residuals
    carry the information past each block.

    With the paper's widths (32, 64, 128, 256), 4 input channels (RGB and depth) and
    output_dim = D_f = 128 the layer has 2,095,392 parameters (BatchNorm moving statistics
    included), HUM3DIL's figure: this is the U-Net of Keras' image-segmentation example
    ("Image segmentation with a U-Net-like architecture") with a 4-channel input and a
    128-feature output convolution.

    Call: images [B, H, W, C_in] -> features [B, H, W, output_dim]. H and W must be multiples
    of size_multiple_px = 2^len(filters).

    Args:
        filters: widths w_0 (the stem) to w_n (the deepest down block); the up blocks use
            them in reverse. At least 2.
        output_dim: channels of the output feature map (D_f).
        synchronized: BatchNormalization statistics over the global batch of a tf.distribute
            strategy's replicas (Keras' `synchronized`), as one process computes them on that
            batch; False: each replica's own.
    """

    def __init__(self, filters=(32, 64, 128, 256), output_dim=128, synchronized=False,
                 **kwargs):
        super().__init__(**kwargs)
        self.filters = tuple(filters)
        self.output_dim = output_dim
        self.synchronized = synchronized
        if len(self.filters) < 2:
            raise ValueError(f"filters: expected at least 2 widths, got {self.filters}")

    @property
    def size_multiple_px(self):
        """H and W of the input must be multiples of this (the stem and each down block halve
        them; the up blocks double them back)."""
        return 2 ** len(self.filters)

    def build(self, input_shape):
        if len(input_shape) != 4 or input_shape[-1] is None:
            raise ValueError(f"images: expected shape [B, H, W, C] with known C, got {input_shape}")
        for name, size in (("height", input_shape[1]), ("width", input_shape[2])):
            if size is not None and size % self.size_multiple_px:
                raise ValueError(f"images: {name} {size} px is not divisible by "
                                 f"{self.size_multiple_px} (2^len(filters))")
        policy = self.dtype_policy  # every sublayer computes in the U-Net's dtype

        def conv(*args, **kwargs):
            return keras.layers.Conv2D(*args, dtype=policy, **kwargs)

        def norm(name):
            return keras.layers.BatchNormalization(synchronized=self.synchronized, dtype=policy,
                                                   name=name)

        self.stem_conv = conv(self.filters[0], KERNEL_SIZE, strides=2, padding="same",
                              name="stem_conv")
        self.stem_norm = norm("stem_norm")
        shape = self._build_chain((self.stem_conv, self.stem_norm), tuple(input_shape))

        self.down_blocks = []
        for i, width in enumerate(self.filters[1:]):
            block = {
                "convs": [keras.layers.SeparableConv2D(width, KERNEL_SIZE, padding="same",
                                                       dtype=policy, name=f"down_{i}_conv_{j}")
                          for j in range(2)],
                "norms": [norm(f"down_{i}_norm_{j}") for j in range(2)],
                "pool": keras.layers.MaxPooling2D(KERNEL_SIZE, strides=2, padding="same",
                                                  dtype=policy, name=f"down_{i}_pool"),
                "residual": conv(width, 1, strides=2, padding="same",
                                 name=f"down_{i}_residual"),
            }
            self._build_chain((block["residual"],), shape)
            shape = self._build_chain(
                (block["convs"][0], block["norms"][0], block["convs"][1], block["norms"][1],
                 block["pool"]), shape)
            self.down_blocks.append(block)

        self.upsample = keras.layers.UpSampling2D(2, dtype=policy, name="upsample")
        self.up_blocks = []
        for i, width in enumerate(reversed(self.filters)):
            block = {
                "convs": [keras.layers.Conv2DTranspose(width, KERNEL_SIZE, padding="same",
                                                       dtype=policy, name=f"up_{i}_conv_{j}")
                          for j in range(2)],
                "norms": [norm(f"up_{i}_norm_{j}") for j in range(2)],
                "residual": conv(width, 1, padding="same", name=f"up_{i}_residual"),
            }
            self._build_chain((self.upsample, block["residual"]), shape)
            shape = self._build_chain(
                (block["convs"][0], block["norms"][0], block["convs"][1], block["norms"][1],
                 self.upsample), shape)
            self.up_blocks.append(block)

        self.output_conv = conv(self.output_dim, KERNEL_SIZE, padding="same", name="output_conv")
        self.output_conv.build(shape)

    @staticmethod
    def _build_chain(layers, shape):
        """Builds layers one after the other from `shape`; returns the last output shape."""
        for layer in layers:
            if not layer.built:
                layer.build(shape)
            shape = layer.compute_output_shape(shape)
        return shape

    @staticmethod
    def _block_convs(block, x, training):
        for conv, norm in zip(block["convs"], block["norms"]):
            # ReLU written as max(x, 0): a block's input is the residual sum of the block
            # before, which also feeds this block's residual path. TensorFlow's Grappler
            # remapper fuses Conv2D + BiasAdd + Add + Relu into one op even when the Add has
            # that second consumer, then fails on the graph ("remapper failed ... fanout ...
            # exist for missing node .../add") and skips every fusion of it; Maximum is not
            # fused into the convolution, so the rest of the graph is remapped.
            x = norm(conv(keras.ops.maximum(x, 0.0)), training=training)
        return x

    def call(self, images, training=None):
        x = keras.ops.relu(self.stem_norm(self.stem_conv(images), training=training))
        for block in self.down_blocks:
            x = block["pool"](self._block_convs(block, x, training)) + block["residual"](x)
        for block in self.up_blocks:
            x = (self.upsample(self._block_convs(block, x, training))
                 + block["residual"](self.upsample(x)))
        return self.output_conv(x)

    def compute_output_shape(self, input_shape):
        return (*input_shape[:-1], self.output_dim)

    def get_config(self):
        config = super().get_config()
        config.update(filters=self.filters, output_dim=self.output_dim,
                      synchronized=self.synchronized)
        return config
