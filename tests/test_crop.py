"""The crop resize shared by the input pipeline and the serving graph."""

import numpy as np
import pytest
import tensorflow as tf

from hum3dil_tf import crop


@pytest.mark.parametrize("size_px", [(40, 20), (200, 90), (17, 9), (12, 30), (64, 32), (8, 4)])
def test_resize_crop_is_tensorflows_antialiased_bilinear(size_px):
    image = np.random.default_rng(0).integers(0, 256, (*size_px, 3), np.uint8)
    expected = tf.image.resize(tf.image.convert_image_dtype(image, tf.float32), [64, 32],
                               method="bilinear", antialias=True)
    resized = crop.resize_crop(image, 64, 32)
    assert resized.dtype == tf.float32 and resized.shape == (64, 32, 3)
    np.testing.assert_allclose(resized, expected, rtol=0, atol=3e-6)


def test_resize_crop_of_a_batch_resizes_each_row():
    images = np.random.default_rng(1).integers(0, 256, (3, 30, 14, 3), np.uint8)
    batch = crop.resize_crop(images, 16, 8)
    assert batch.shape == (3, 16, 8, 3)
    for image, resized in zip(images, batch):
        np.testing.assert_allclose(resized, crop.resize_crop(image, 16, 8), rtol=0, atol=1e-7)
    floats = crop.resize_crop(tf.image.convert_image_dtype(images, tf.float32), 16, 8)
    np.testing.assert_array_equal(floats, batch)
