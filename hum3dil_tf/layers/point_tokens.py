"""The token of each LiDAR point: [K, F_i, P~_i] (camera, pixel-aligned features, position)."""

import keras
import tensorflow as tf

from hum3dil_tf.layers.random_fourier_features import RandomFourierFeatures

# Focal lengths are divided by this (px) so that the camera values are of order 1.
FOCAL_SCALE_PX = 1000.0
# Length of the camera vector K in every token.
CAMERA_DIM = 9


@keras.saving.register_keras_serializable(package="hum3dil")
class PointTokens(keras.layers.Layer):
    """Concatenates, per point, the camera parameters, its pixel features and its encoding.

    K (CAMERA_DIM = 9 values, the same for every token of an example) = [f_u / 1000,
    f_v / 1000, c_u / width, c_v / height, k1, k2, p1, p2, k3]: all of WOD's intrinsics, the
    values that map a camera-frame direction to a pixel. The paper puts "the camera parameters"
    in every token without listing them; these are the ones that change between WOD cameras
    (focal lengths, principal point, distortion), scaled to order 1 (focal lengths in
    thousands of px, the principal point as a fraction of the image size; the distortion
    coefficients are already small). The extrinsics and the rolling shutter are left out: the
    tokens see the points in the box frame, and the camera model places them in the image
    before the tokens (the model's CameraProjection). The paper's
    Transformer count (3,229,696) fits a token of D_f + D_p + 3 with our embedding, joint tokens
    and final LayerNorm; with 9 camera values and D_f = D_p = 128 our Transformer has
    3,231,232 parameters (+0.05 %), so the count cannot tell the two apart.
    The point's position is encoded by Random Fourier Features (use_rff) or is the raw
    box-frame xyz. Padding tokens are zeros.

    Call: `layer(intrinsic, image_size_px, pixel_features, points_box, mask)` with intrinsic
    [B, 9], image_size_px [B, 2] (full image width, height), pixel_features [B, N, D_f],
    points_box [B, N, 3] (m) and mask [B, N] -> tokens [B, N, CAMERA_DIM + D_f + D_p] (D_p =
    fourier_dim with use_rff, else 3).

    Args:
        fourier_dim, fourier_sigma, seed: the RandomFourierFeatures (used with use_rff).
        use_rff: encode positions with Random Fourier Features rather than raw xyz.
    """

    def __init__(self, fourier_dim=64, fourier_sigma=10.0, use_rff=True, seed=0, **kwargs):
        super().__init__(**kwargs)
        self.fourier_dim = fourier_dim
        self.fourier_sigma = fourier_sigma
        self.use_rff = use_rff
        self.seed = seed

    def build(self, intrinsic_shape, image_size_px_shape, pixel_features_shape,
              points_box_shape):
        if intrinsic_shape[-1] != CAMERA_DIM:
            raise ValueError(f"intrinsic: expected shape [B, {CAMERA_DIM}], got {intrinsic_shape}")
        if self.use_rff:
            self.fourier = RandomFourierFeatures(
                self.fourier_dim, self.fourier_sigma, self.seed, dtype=self.dtype_policy,
                name="fourier")
            self.fourier.build(points_box_shape)

    @staticmethod
    def camera_values(intrinsic, image_size_px):
        """[B, CAMERA_DIM] normalised intrinsics (see the class docstring)."""
        focal = intrinsic[:, 0:2] / FOCAL_SCALE_PX
        centre = intrinsic[:, 2:4] / image_size_px
        return tf.concat([focal, centre, intrinsic[:, 4:]], axis=-1)

    def call(self, intrinsic, image_size_px, pixel_features, points_box, mask):
        position = self.fourier(points_box) if self.use_rff else points_box
        camera = self.camera_values(intrinsic, image_size_px)
        camera = tf.broadcast_to(camera[:, None, :],
                                 tf.concat([tf.shape(points_box)[:2], [CAMERA_DIM]], axis=0))
        tokens = tf.concat([camera, pixel_features, position], axis=-1)
        return tokens * tf.cast(mask, tokens.dtype)[..., None]

    def compute_output_shape(self, intrinsic_shape, image_size_px_shape, pixel_features_shape,
                             points_box_shape):
        position_dim = self.fourier_dim if self.use_rff else 3
        return (*points_box_shape[:-1], CAMERA_DIM + pixel_features_shape[-1] + position_dim)

    def get_config(self):
        config = super().get_config()
        config.update(fourier_dim=self.fourier_dim, fourier_sigma=self.fourier_sigma,
                      use_rff=self.use_rff, seed=self.seed)
        return config
