"""The crop resize: one function for the input pipeline and the serving graph.

Antialiased bilinear, as tf.image.resize(method="bilinear", antialias=True) (TensorFlow's
ScaleAndTranslate with a triangle kernel max(in/out, 1) input px wide, within 3e-6 of it),
written as two matrix products because tf2onnx cannot convert ScaleAndTranslate: the exported
graph stays convertible to ONNX and resizes exactly as training did.
"""

import tensorflow as tf


def _resize_weights(in_size, out_size):
    """[out_size, in_size] weights of one axis: a triangle kernel as wide as max(in/out, 1)
    input px around each output pixel's centre, normalised to sum to 1."""
    inv_scale = tf.cast(in_size, tf.float32) / out_size
    kernel_scale = tf.maximum(inv_scale, 1.0)
    sample = (tf.range(out_size, dtype=tf.float32) + 0.5) * inv_scale
    source = tf.range(in_size, dtype=tf.float32) + 0.5
    weights = tf.nn.relu(1.0 - tf.abs(source[None, :] - sample[:, None]) / kernel_scale)
    return weights / tf.reduce_sum(weights, axis=1, keepdims=True)


def resize_crop(image, crop_height_px, crop_width_px):
    """Crops [..., h, w, 3] (uint8, or float in [0, 1]) -> float32 [..., H, W, 3] in [0, 1],
    H x W = crop_height_px x crop_width_px (any h, w >= 1, known or not when traced)."""
    image = tf.image.convert_image_dtype(image, tf.float32)
    shape = tf.shape(image)
    rows = _resize_weights(shape[-3], crop_height_px)
    cols = _resize_weights(shape[-2], crop_width_px)
    if image.shape.rank == 3:
        return tf.einsum("yh,hwc,xw->yxc", rows, image, cols)
    return tf.einsum("yh,bhwc,xw->byxc", rows, image, cols)
