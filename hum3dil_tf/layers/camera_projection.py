"""CameraProjection: Waymo's camera model (hum3dil_tf.camera.project_into_image) as a Keras
layer."""

import keras

from hum3dil_tf import camera


@keras.saving.register_keras_serializable(package="hum3dil")
class CameraProjection(keras.layers.Layer):
    """Projects points of the frame's vehicle frame into the full image; no weights.

    call(points_vehicle [..., N, 3], camera_inputs) returns (uv_px [..., N, 2], depth_m
    [..., N], valid [..., N] bool); `camera_inputs` holds `camera.CAMERA_KEYS` (the model
    inputs' `camera` group), arrays or tensors. Inputs are never autocast: poses and times
    need their precision, and the projection runs in the dtype of the points.
    """

    def __init__(self, **kwargs):
        super().__init__(autocast=False, **kwargs)

    def call(self, points_vehicle, camera_inputs):
        return camera.project_into_image(points_vehicle, camera_inputs)
