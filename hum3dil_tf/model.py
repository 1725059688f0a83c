"""The HUM3DIL network (paper §2.2) as a keras.Model; hum3dil_tf.task trains it.

Inputs and outputs are the dicts of docs/CONTRACTS.md. Data flow: points (vehicle frame) ->
camera projection -> crop pixels; depth image D; U-Net on [RGB; D] -> F; F sampled at each
point; the points moved into the box frame; point tokens [K, F_i, P~_i]; backbone -> one
feature per joint; linear head -> joints in the box frame -> vehicle frame -> projected into
the image.
"""

import keras
import numpy as np
import tensorflow as tf

from hum3dil_tf.camera import CAMERA_KEYS, image_to_crop_px
from hum3dil_tf.config import ModelConfig
from hum3dil_tf.geometry import box_to_vehicle, vehicle_to_box
from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.layers import (CameraProjection, DepthMap, JointHead, PixelSampling,
                               PointNet2Encoder, PointNetEncoder, PointTokens,
                               TransformerEncoder, UNet)

INPUT_KEYS = ("image", "crop_box", "points_vehicle", "points_mask", "box_3d", "camera")


def make_backbone(config, dtype=None):
    """The backbone layer named by config.backbone: tokens, points, mask -> joint features;
    dtype: its Keras dtype policy."""
    if config.backbone == "transformer":
        return TransformerEncoder(
            config.embed_dim, NUM_JOINTS, config.num_layers, config.num_heads,
            config.mlp_dim, config.dropout, dtype=dtype, name="backbone")
    if config.backbone == "pointnet":
        return PointNetEncoder(config.embed_dim, NUM_JOINTS,
                               mlp_widths=config.pointnet_mlp_widths, dtype=dtype,
                               name="backbone")
    return PointNet2Encoder(config.embed_dim, NUM_JOINTS,
                            num_centroids=config.pointnet2_num_centroids,
                            mlp_widths=config.pointnet2_mlp_widths,
                            global_mlp_widths=config.pointnet2_global_mlp_widths, dtype=dtype,
                            name="backbone")


@keras.saving.register_keras_serializable(package="hum3dil")
class HUM3DIL(keras.Model):
    """3D keypoints of one pedestrian from a camera crop and the LiDAR points in its box.

    The U-Net sees the RGB crop (in [0, 1]) and the depth image D (m, 0 where no point falls;
    points masked out or not validly projected are left out of D and get zero pixel features).
    Ablations (config.use_rgb / use_depth): the missing channels are dropped from the U-Net's
    input (3 RGB + 1 depth channels in the full model), so the first convolution shrinks;
    at least one of the two is needed. With use_rff=False the raw box-frame xyz replaces the
    Random Fourier Features in each token.

    Call: the input dict of docs/CONTRACTS.md -> {"keypoints_3d_box" [B, 14, 3] (m),
    "keypoints_3d" [B, 14, 3] (vehicle frame, m), "keypoints_2d" [B, 14, 2] (full-image px),
    "keypoints_2d_valid" [B, 14] bool (the projection of the joint is valid)}. The points and
    the camera group come in the vehicle frame; the model moves the points into the box frame
    of box_3d for its tokens. The number of points N may differ from config.max_points:
    padding (whatever its rows hold) does not change the output. Training:
    hum3dil_tf.task.HUM3DILTask (loss = L3D + lambda_2d * L2D).

    Precision: the model's dtype policy (`dtype`, e.g. "mixed_bfloat16"; saved with it) is
    the U-Net's and the backbone's, whose matrix products it runs in bfloat16 with float32
    weights. The camera projection, the box and vehicle frames, the depth image, the pixel
    sampling, the point tokens (the Fourier features' phases reach hundreds of radians), the
    joint head and so the outputs and losses are always float32: near 1,000 px one bfloat16
    step is 4 to 8 px, near 1 m 0.8 cm. The model casts none of its inputs.

    Args:
        config: the ModelConfig.
        dtype: the Keras dtype policy of the U-Net and the backbone (default: Keras' global
            policy, float32 unless set).
    """

    def __init__(self, config=ModelConfig(), **kwargs):
        super().__init__(autocast=False, **kwargs)
        if not (config.use_rgb or config.use_depth):
            raise ValueError("config: use_rgb and use_depth cannot both be False "
                             "(the U-Net would have no input)")
        self.config = config
        policy, exact = self.dtype_policy, "float32"
        # Built under a strategy with several replicas, BatchNorm sees the global batch.
        replicas = tf.distribute.get_strategy().num_replicas_in_sync
        self.unet = UNet(config.unet_filters, config.feature_dim, synchronized=replicas > 1,
                         dtype=policy, name="unet")
        for name in ("crop_height_px", "crop_width_px"):
            if getattr(config, name) % self.unet.size_multiple_px:
                raise ValueError(f"config.{name}: {getattr(config, name)} is not divisible by "
                                 f"{self.unet.size_multiple_px} (2^len(unet_filters))")
        self.camera_projection = CameraProjection(dtype=exact, name="camera_projection")
        self.depth_map = (DepthMap(config.crop_height_px, config.crop_width_px, dtype=exact,
                                   name="depth_map")
                          if config.use_depth else None)
        self.pixel_sampling = PixelSampling(dtype=exact, name="pixel_sampling")
        self.point_tokens = PointTokens(config.fourier_dim, config.fourier_sigma, config.use_rff,
                                        config.seed, dtype=exact, name="point_tokens")
        self.backbone = make_backbone(config, dtype=policy)
        self.joint_head = JointHead(dtype=exact, name="joint_head")

    def set_pose_prior(self, pose_box_m):
        """Sets the pose the joint head predicts about (and, untrained, predicts): [14, 3] in
        the box frame (m), e.g. hum3dil_tf.data.statistics.mean_pose_box_m of the train split."""
        self.joint_head.set_pose_prior(pose_box_m)

    @property
    def image_channels(self):
        """Channels of the U-Net's input."""
        return 3 * self.config.use_rgb + self.config.use_depth

    def build(self, inputs_shape=None):
        # The weights depend on the config alone: any batch and number of points.
        c = self.config
        batch, num_points = None, None
        self.unet.build((batch, c.crop_height_px, c.crop_width_px, self.image_channels))
        points_shape = (batch, num_points, 3)
        token_input_shapes = ((batch, 9), (batch, 2), (batch, num_points, c.feature_dim),
                              points_shape)
        self.point_tokens.build(*token_input_shapes)
        self.backbone.build(self.point_tokens.compute_output_shape(*token_input_shapes),
                            points_shape)
        self.joint_head.build((batch, NUM_JOINTS, c.embed_dim))

    def build_from_config(self, config):
        # A file records the input shapes of the version that wrote it (before the points
        # entered in the vehicle frame: points_box, and the camera's keys beside the others).
        # Keras keeps them for a SavedModel's default signature; the weights depend on the
        # config alone, so a file of any version builds with this version's inputs.
        self.build(input_shapes(self.config))

    def _check_inputs(self, inputs):
        missing = [key for key in INPUT_KEYS if key not in inputs]
        if missing:
            raise ValueError(f"inputs: missing keys {missing}; expected {list(INPUT_KEYS)}")
        missing = [key for key in CAMERA_KEYS if key not in inputs["camera"]]
        if missing:
            raise ValueError(f"inputs['camera']: missing keys {missing}; expected "
                             f"{list(CAMERA_KEYS)}")
        c = self.config
        num_points = inputs["points_vehicle"].shape[1]
        for key, expected in (("image", (c.crop_height_px, c.crop_width_px, 3)),
                              ("crop_box", (4,)), ("box_3d", (7,)),
                              ("points_vehicle", (num_points, 3)),
                              ("points_mask", (num_points,))):
            shape = tuple(inputs[key].shape)
            if shape[1:] != expected:
                raise ValueError(f"{key}: expected shape [B, {', '.join(map(str, expected))}], "
                                 f"got {list(shape)}")

    def call(self, inputs, training=None):
        self._check_inputs(inputs)
        c = self.config
        camera = inputs["camera"]
        points_vehicle, mask, box_3d = (inputs["points_vehicle"], inputs["points_mask"],
                                        inputs["box_3d"])
        uv_px, depth_m, valid = self.camera_projection(points_vehicle, camera)
        crop_uv_px = image_to_crop_px(uv_px, inputs["crop_box"], c.crop_width_px,
                                      c.crop_height_px)
        projected = mask * tf.cast(valid, mask.dtype)  # real points with a valid projection
        channels = [inputs["image"]] if c.use_rgb else []
        if c.use_depth:
            channels.append(self.depth_map(crop_uv_px, depth_m, projected))
        features = self.unet(tf.concat(channels, axis=-1), training=training)
        pixel_features = self.pixel_sampling(features, crop_uv_px, projected)
        # Padding rows are +0 in the box frame, whatever they hold in the vehicle frame.
        points_box = tf.where(mask[..., None] > 0, vehicle_to_box(points_vehicle, box_3d), 0.0)
        image_size_px = tf.stack([camera["width"], camera["height"]], axis=-1)
        tokens = self.point_tokens(camera["intrinsic"], image_size_px, pixel_features,
                                   points_box, mask)
        joint_features = self.backbone(tokens, points_box, mask, training=training)
        keypoints_3d_box = self.joint_head(joint_features)
        keypoints_3d = box_to_vehicle(keypoints_3d_box, box_3d)
        keypoints_2d, _, keypoints_2d_valid = self.camera_projection(keypoints_3d, camera)
        return {"keypoints_3d_box": keypoints_3d_box, "keypoints_3d": keypoints_3d,
                "keypoints_2d": keypoints_2d, "keypoints_2d_valid": keypoints_2d_valid}

    def get_config(self):
        config = super().get_config()
        config.update(config=self.config.to_dict())
        return config

    @classmethod
    def from_config(cls, config):
        config = dict(config)
        return cls(config=ModelConfig.from_dict(config.pop("config")), **config)


def dummy_inputs(config, batch_size=1):
    """A valid input dict for `config`: black image, no points, a box 10 m ahead of a global-
    shutter camera at the vehicle origin looking forward (f = 1000 px, 1920 x 1280 image), the
    crop centred on the image. Float32/int32 tensors as docs/CONTRACTS.md."""
    width_px, height_px = 1920.0, 1280.0
    crop_w, crop_h = config.crop_width_px * 4.0, config.crop_height_px * 4.0
    x_min, y_min = (width_px - crop_w) / 2, (height_px - crop_h) / 2
    values = {
        "image": np.zeros((config.crop_height_px, config.crop_width_px, 3)),
        "crop_box": np.array([x_min, y_min, x_min + crop_w, y_min + crop_h]),
        "points_vehicle": np.zeros((config.max_points, 3)),
        "points_mask": np.zeros(config.max_points),
        "box_3d": np.array([10.0, 0.0, 0.0, 0.8, 0.8, 1.8, 0.0]),
    }
    camera = {
        "intrinsic": np.array([1000.0, 1000.0, width_px / 2, height_px / 2, 0, 0, 0, 0, 0]),
        "extrinsic": np.eye(4), "width": np.array(width_px), "height": np.array(height_px),
        "rolling_shutter_direction": np.array(5),
        "pose": np.eye(4), "velocity": np.zeros(6), "pose_timestamp": np.array(0.0),
        "shutter": np.array(0.0), "camera_trigger_time": np.array(0.0),
        "camera_readout_done_time": np.array(0.0), "frame_pose": np.eye(4),
    }
    def batched(key, value):
        return tf.constant(np.broadcast_to(value, (batch_size, *np.shape(value))),
                           tf.int32 if key == "rolling_shutter_direction" else tf.float32)
    inputs = {key: batched(key, value) for key, value in values.items()}
    inputs["camera"] = {key: batched(key, value) for key, value in camera.items()}
    return inputs


def input_shapes(config):
    """The shapes of the model's input dict (docs/CONTRACTS.md), batch None: dummy_inputs'."""
    return tf.nest.map_structure(lambda value: (None, *value.shape[1:]), dummy_inputs(config))


def build_model(config, dtype=None):
    """A HUM3DIL model with its weights created (called once on dummy_inputs); dtype: its
    Keras dtype policy (HUM3DIL), e.g. TrainConfig.precision."""
    model = HUM3DIL(config=config, dtype=dtype)
    model(dummy_inputs(config, batch_size=1))
    return model


def with_precision(model, precision):
    """model (a built HUM3DIL) computing under the Keras dtype policy precision (a
    config.PRECISIONS name): model itself when it already does, else a copy with the same
    weights (float32 variables under either policy)."""
    if model.dtype_policy.name == precision:
        return model
    copy = build_model(model.config, dtype=precision)
    copy.set_weights(model.get_weights())
    return copy
