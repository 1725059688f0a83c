"""Renders projected LiDAR points into a sparse depth image of the crop."""

import keras
import tensorflow as tf


@keras.saving.register_keras_serializable(package="hum3dil")
class DepthMap(keras.layers.Layer):
    """Depth image D of the crop: at each pixel hit by a point, the depth of the nearest one.

    Call: `layer(uv_px, depth_m, mask)` with uv_px [B, N, 2] (crop pixels, u right, v down,
    origin at the top-left corner: pixel (row, col) covers [col, col + 1) x [row, row + 1)),
    depth_m [B, N] and mask [B, N] (1 for a point to draw) -> depth image [B, H, W, 1] in m,
    0 where no point falls. Points that are masked out, have depth <= 0, non-finite
    coordinates or fall outside the crop are ignored. Not differentiable (it is an input).

    Args:
        height_px, width_px: size of the depth image (the crop).
    """

    def __init__(self, height_px, width_px, **kwargs):
        super().__init__(**kwargs)
        self.height_px = height_px
        self.width_px = width_px

    def call(self, uv_px, depth_m, mask):
        u, v = uv_px[..., 0], uv_px[..., 1]
        drawn = ((mask > 0) & (depth_m > 0) & (u >= 0) & (u < self.width_px)
                 & (v >= 0) & (v < self.height_px))
        cols = tf.cast(tf.floor(tf.where(drawn, u, 0.0)), tf.int32)
        rows = tf.cast(tf.floor(tf.where(drawn, v, 0.0)), tf.int32)
        batch = tf.shape(uv_px)[0]
        pixels = self.height_px * self.width_px
        image_index = tf.range(batch)[:, None] * pixels
        # Points that are not drawn go to one extra pixel, dropped below.
        pixel = tf.where(drawn, image_index + rows * self.width_px + cols, batch * pixels)
        # A scatter-min into a flat buffer: ONNX (opset >= 18) has it as ScatterND(min), with
        # a cost linear in the points; unsorted_segment_min converts to a B^2-sized grid.
        empty_m = tf.fill([batch * pixels + 1], depth_m.dtype.max)
        nearest_m = tf.tensor_scatter_nd_min(
            empty_m, tf.reshape(pixel, [-1, 1]), tf.reshape(depth_m, [-1]))[:-1]
        # Pixels without a point hold the largest float.
        nearest_m = tf.where(nearest_m < depth_m.dtype.max, nearest_m, 0.0)
        return tf.reshape(nearest_m, [batch, self.height_px, self.width_px, 1])

    def compute_output_shape(self, uv_px_shape, depth_m_shape):
        return (uv_px_shape[0], self.height_px, self.width_px, 1)

    def get_config(self):
        config = super().get_config()
        config.update(height_px=self.height_px, width_px=self.width_px)
        return config
