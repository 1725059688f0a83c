"""Pixel-aligned features: the U-Net feature map sampled bilinearly at projected points."""

import keras
import tensorflow as tf


@keras.saving.register_keras_serializable(package="hum3dil")
class PixelSampling(keras.layers.Layer):
    """Bilinear sampling of a feature map at continuous pixel coordinates.

    Call: `layer(features, uv_px, mask)` with features [B, H, W, C], uv_px [B, N, 2] (crop
    pixels, u right, v down, origin at the top-left corner, so the centre of pixel (row, col)
    is (col + 0.5, row + 0.5)) and mask [B, N] (1 for a point to sample) -> [B, N, C].
    Between the outermost pixel centres and the crop's edges the border value is extended.
    Points outside the crop ([0, W] x [0, H]), masked out or with non-finite coordinates get
    zeros. Differentiable with respect to features and uv_px.
    """

    def call(self, features, uv_px, mask):
        height, width = tf.shape(features)[1], tf.shape(features)[2]
        height_f, width_f = tf.cast(height, uv_px.dtype), tf.cast(width, uv_px.dtype)
        u, v = uv_px[..., 0], uv_px[..., 1]
        inside = (mask > 0) & (u >= 0) & (u <= width_f) & (v >= 0) & (v <= height_f)
        # Continuous index coordinates, clamped to the outermost pixel centres.
        x = tf.clip_by_value(tf.where(inside, u, 0.0) - 0.5, 0.0, width_f - 1)
        y = tf.clip_by_value(tf.where(inside, v, 0.0) - 0.5, 0.0, height_f - 1)
        x0, y0 = tf.floor(x), tf.floor(y)
        wx, wy = (x - x0)[..., None], (y - y0)[..., None]
        x0, y0 = tf.cast(x0, tf.int32), tf.cast(y0, tf.int32)
        x1, y1 = tf.minimum(x0 + 1, width - 1), tf.minimum(y0 + 1, height - 1)
        flat = tf.reshape(features, [tf.shape(features)[0], height * width, -1])

        def gather(rows, cols):
            return tf.gather(flat, rows * width + cols, batch_dims=1)

        top = gather(y0, x0) * (1 - wx) + gather(y0, x1) * wx
        bottom = gather(y1, x0) * (1 - wx) + gather(y1, x1) * wx
        sampled = top * (1 - wy) + bottom * wy
        return sampled * tf.cast(inside, sampled.dtype)[..., None]

    def compute_output_shape(self, features_shape, uv_px_shape):
        return (*uv_px_shape[:-1], features_shape[-1])
