"""Frozen dataclass configs and named presets ("paper", "small").

A CLI flag maps to one field; `dataclasses.replace` derives variants (ablations, tiny test configs).
"""

import dataclasses
from typing import Tuple

BACKBONES = ("transformer", "pointnet", "pointnet++")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The HUM3DIL network.

    crop_height_px, crop_width_px: size the camera crop is resized to before the U-Net.
    max_points: N_p^max, the number of point tokens (shuffle and trim, or pad with a mask).
    unet_filters: the U-Net's widths: its stem, then its down blocks; the up blocks use them in
        reverse (paper: 32, 64, 128, 256; hum3dil_tf.layers.UNet). The crop's height and width
        must be multiples of 2^len(unet_filters).
    feature_dim: D_f, channels of the U-Net feature map F sampled at each point.
    fourier_dim: D_p, length of the Random Fourier Features of a point (B is 3 x D_p/2).
    fourier_sigma: standard deviation of the entries of B (paper: 10).
    embed_dim: D0, width of the tokens and of the Transformer.
    pointnet_mlp_widths: the PointNet backbone's shared per-point MLP (backbone "pointnet").
    pointnet2_num_centroids, pointnet2_mlp_widths, pointnet2_global_mlp_widths: the PointNet++
        backbone's centroids and shared MLP per set-abstraction level, and its global MLP
        (backbone "pointnet++"; radii and group sizes are the layer's defaults). The paper
        gives no sizes for these ablations: each preset sizes them to about the parameter count
        of its Transformer, so that Table 3 compares designs rather than sizes.
    """

    crop_height_px: int = 128
    crop_width_px: int = 64
    max_points: int = 1024
    unet_filters: Tuple[int, ...] = (32, 64, 128, 256)
    feature_dim: int = 128
    fourier_dim: int = 128
    fourier_sigma: float = 10.0
    embed_dim: int = 256
    num_layers: int = 4
    num_heads: int = 8
    mlp_dim: int = 1024
    dropout: float = 0.0
    num_joints: int = 14
    # Ablation switches (paper Table 3).
    use_rgb: bool = True
    use_depth: bool = True
    use_rff: bool = True
    backbone: str = "transformer"
    # Table 3 backbones (paper preset: Qi et al.'s classification networks).
    pointnet_mlp_widths: Tuple[int, ...] = (64, 64, 64, 128, 1024)
    pointnet2_num_centroids: Tuple[int, ...] = (512, 128)
    pointnet2_mlp_widths: Tuple[Tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256))
    pointnet2_global_mlp_widths: Tuple[int, ...] = (256, 512, 1024)
    seed: int = 0

    def __post_init__(self):
        # Sizes read back from JSON are lists: keep them tuples (hashable, comparable).
        for field in ("unet_filters", "pointnet_mlp_widths", "pointnet2_num_centroids",
                      "pointnet2_global_mlp_widths"):
            object.__setattr__(self, field, tuple(getattr(self, field)))
        object.__setattr__(self, "pointnet2_mlp_widths",
                           tuple(tuple(widths) for widths in self.pointnet2_mlp_widths))
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {BACKBONES}, got {self.backbone!r}")
        if self.fourier_dim % 2:
            raise ValueError(f"fourier_dim: expected an even number, got {self.fourier_dim}")
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})")
        if self.num_joints != 14:
            raise ValueError(f"num_joints: expected 14 (WOD keypoints), got {self.num_joints}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation. lr_decay_rate is applied once per epoch (exponential decay, staircase)."""

    lambda_2d: float = 0.01
    batch_size: int = 16
    frac_3d: float = 0.25
    epochs: int = 50
    steps_per_epoch: int = 0  # 0: one pass over the 2D-only stream per epoch
    learning_rate: float = 1e-4
    lr_decay_rate: float = 0.99
    seed: int = 0
    augment: bool = True

    def __post_init__(self):
        if not 0.0 <= self.frac_3d <= 1.0:
            raise ValueError(f"frac_3d: expected a fraction in [0, 1], got {self.frac_3d}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {self.batch_size}")


# "small" uses fourier_sigma 1 instead of the paper's 10: on our synthetic data, with points in
# metres, it reached a lower validation MPJPE within the same 450 CPU steps (13.7 vs 15.1 cm).
PRESETS = {
    "paper": ModelConfig(),
    "small": ModelConfig(
        crop_height_px=64, crop_width_px=32, max_points=256, unet_filters=(16, 32, 64, 128),
        feature_dim=16, fourier_dim=32, fourier_sigma=1.0, embed_dim=64, num_layers=2,
        num_heads=4, mlp_dim=128, pointnet_mlp_widths=(32, 32, 32, 64, 64),
        pointnet2_num_centroids=(128, 32), pointnet2_mlp_widths=((32, 32, 64), (64, 64, 128)),
        pointnet2_global_mlp_widths=(128, 64)),
}


def get_preset(name: str) -> ModelConfig:
    """Returns the named ModelConfig preset."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]
