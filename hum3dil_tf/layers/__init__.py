"""The HUM3DIL Keras layers, one a file."""

from hum3dil_tf.layers.camera_projection import CameraProjection
from hum3dil_tf.layers.depth_map import DepthMap
from hum3dil_tf.layers.joint_head import JointHead
from hum3dil_tf.layers.pixel_sampling import PixelSampling
from hum3dil_tf.layers.point_tokens import PointTokens
from hum3dil_tf.layers.pointnet import PointNetEncoder
from hum3dil_tf.layers.pointnet2 import PointNet2Encoder
from hum3dil_tf.layers.random_fourier_features import RandomFourierFeatures
from hum3dil_tf.layers.transformer_encoder import TransformerEncoder
from hum3dil_tf.layers.transformer_encoder_layer import TransformerEncoderLayer
from hum3dil_tf.layers.unet import UNet

__all__ = ["CameraProjection", "DepthMap", "JointHead", "PixelSampling", "PointNet2Encoder",
           "PointNetEncoder", "PointTokens", "RandomFourierFeatures", "TransformerEncoder",
           "TransformerEncoderLayer", "UNet"]
