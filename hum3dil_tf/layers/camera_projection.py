"""CameraProjection: Waymo's camera model (hum3dil_tf.camera.project_points) as a Keras layer."""

import keras

from hum3dil_tf import camera


@keras.saving.register_keras_serializable(package="hum3dil")
class CameraProjection(keras.layers.Layer):
    """Projects points of the frame's vehicle frame into the full image; no weights.

    call(points_vehicle [..., N, 3], calibration, image_metadata=None) returns
    (uv_px [..., N, 2], depth_m [..., N], valid [..., N] bool); `calibration` holds
    `camera.CALIBRATION_KEYS`, `image_metadata` `camera.IMAGE_METADATA_KEYS` or is None
    (global shutter); their values are arrays or tensors (Keras refuses plain Python numbers
    in positional arguments). Inputs are never autocast: poses and times need their precision,
    and the projection runs in the dtype of the points.
    """

    def __init__(self, **kwargs):
        super().__init__(autocast=False, **kwargs)

    def call(self, points_vehicle, calibration, image_metadata=None):
        return camera.project_points(points_vehicle, calibration, image_metadata)
