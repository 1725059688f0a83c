"""Frozen dataclass configs and named presets ("paper", "small").

A CLI flag maps to one field (hum3dil_tf.cli.add_config_flags); `dataclasses.replace` derives
variants (ablations, tiny test configs); to_dict / from_dict are the one way to and from JSON
(config.json, experiment records, the model's Keras config).
"""

import dataclasses
import math
import typing
from typing import Tuple

BACKBONES = ("transformer", "pointnet", "pointnet++")
# Keras dtype policies a run trains in (TrainConfig.precision): "mixed_bfloat16" computes the
# U-Net and the backbone in bfloat16 with float32 weights; the geometry, losses and outputs
# stay float32 (hum3dil_tf.model.HUM3DIL).
PRECISIONS = ("float32", "mixed_bfloat16")
# TrainConfig.lr_schedule: its names (hum3dil_tf.schedules makes them).
LR_SCHEDULES = ("exponential", "cosine")
# Bound of TrainConfig.epochs, steps_per_epoch and warmup_steps: a run's step count, epochs x
# steps, then fits the int64 of Keras' iteration counter and of the schedules' steps.
MAX_COUNT = 2**31


def num_3d_per_batch(frac_3d, batch_size):
    """round(frac_3d * batch_size), halves rounded up: the 3D-labelled examples of a batch."""
    return int(math.floor(frac_3d * batch_size + 0.5))


class _JsonConfig:
    """to_dict / from_dict of a dataclass config whose fields are numbers, strings, bools and
    (nested) tuples of them."""

    def to_dict(self):
        """{field: value} with JSON types (tuples as lists)."""
        return {name: _to_json(value) for name, value in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values):
        """The config of to_dict()'s dict (e.g. read back from JSON: lists become the tuples of
        the fields' types). ValueError naming a field that the config does not have."""
        types = {field.name: field.type for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(types))
        if unknown:
            raise ValueError(f"{unknown[0]}: not a field of {cls.__name__}")
        return cls(**{name: _from_json(types[name], value) for name, value in values.items()})


def _to_json(value):
    return [_to_json(item) for item in value] if isinstance(value, tuple) else value


def _from_json(kind, value):
    """value (a JSON value) as the field type kind: Tuple[X, ...] from a list, recursively."""
    if typing.get_origin(kind) is tuple:
        return tuple(_from_json(typing.get_args(kind)[0], item) for item in value)
    return value


@dataclasses.dataclass(frozen=True)
class ModelConfig(_JsonConfig):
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
    seed: the seed of the Random Fourier Features' B. A training run's is its TrainConfig.seed
        (seeded_from: train.py's and the experiments' --seed).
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
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {BACKBONES}, got {self.backbone!r}")
        if self.fourier_dim % 2:
            raise ValueError(f"fourier_dim: expected an even number, got {self.fourier_dim}")
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})")

    def seeded_from(self, train_config):
        """This config with seed = train_config.seed: the one way a training run's B follows
        its --seed (train.py, the experiments CLI)."""
        return dataclasses.replace(self, seed=train_config.seed)


@dataclasses.dataclass(frozen=True)
class TrainConfig(_JsonConfig):
    """Optimisation. The learning rate follows lr_schedule (hum3dil_tf.schedules): the paper's
    "exponential" applies lr_decay_rate once per epoch (staircase); "cosine" decays it to 0 over
    the run; warmup_steps > 0 ramps it up linearly over the first steps.

    Raises ValueError naming the field for a value out of range (NaN and infinity included).
    """

    lambda_2d: float = 0.01  # weight of L2D (px) against L3D (m), >= 0
    batch_size: int = 16
    epochs: int = 50
    steps_per_epoch: int = 0  # 0: one pass over the train split per epoch
    learning_rate: float = 1e-4
    lr_decay_rate: float = 0.99  # "exponential" only
    lr_schedule: str = "exponential"  # one of LR_SCHEDULES
    warmup_steps: int = 0
    seed: int = 0  # < 2**32 (NumPy's seed range)
    precision: str = "float32"  # one of PRECISIONS: the model's Keras dtype policy

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: expected one of {PRECISIONS}, got {self.precision!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"lr_schedule: expected one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        _check_integers(self, ("batch_size", "epochs", "steps_per_epoch", "warmup_steps", "seed"))
        # Written so that NaN fails every check (its comparisons are all False).
        checks = (
            ("lambda_2d", 0 <= self.lambda_2d < float("inf"), "a finite number >= 0"),
            ("batch_size", self.batch_size >= 1, "an integer >= 1"),
            ("epochs", 1 <= self.epochs < MAX_COUNT, "an integer in [1, 2**31)"),
            ("steps_per_epoch", 0 <= self.steps_per_epoch < MAX_COUNT,
             "an integer in [0, 2**31) (0: one pass over the train split)"),
            ("learning_rate", 0 < self.learning_rate < float("inf"), "a finite number > 0"),
            ("lr_decay_rate", 0 < self.lr_decay_rate <= 1, "a factor in (0, 1]"),
            ("warmup_steps", 0 <= self.warmup_steps < MAX_COUNT,
             "an integer in [0, 2**31) (0: no warm-up)"),
            ("seed", 0 <= self.seed < 2**32, "an integer in [0, 2**32)"),
        )
        _check_ranges(self, checks)


@dataclasses.dataclass(frozen=True)
class DataConfig(_JsonConfig):
    """How training draws its batches from the train split (hum3dil_tf.data.pipeline.
    train_dataset). The batch size is TrainConfig's; check_batch_mix checks the two together.

    Raises ValueError naming the field for a value out of range (NaN included).
    """

    frac_3d: float = 0.25  # share of 3D-labelled examples in every batch, exact
    # Training batches padded to the smallest of this many point counts that holds their
    # points, grouped by point count (0: every batch padded to max_points): data.batching.
    point_buckets: int = 8
    augment: bool = False  # not in the paper; --augment turns it on
    # Decode the train split once and hold it in memory (data.batching.ExampleCache): faster
    # steps where decoding competes with training for the CPU; off for splits too big for RAM.
    cache_examples: bool = False
    # With several dataset folders (train.py --data A --data B), the weight of each, in
    # order, in the 3D-labelled and in the 2D-only part of every batch; () draws each in
    # proportion to its examples of that kind (data.batching.source_weights).
    data_weights: Tuple[float, ...] = ()

    def __post_init__(self):
        _check_integers(self, ("point_buckets",))
        _check_ranges(self, (
            ("frac_3d", 0 <= self.frac_3d <= 1, "a fraction in [0, 1]"),
            ("point_buckets", self.point_buckets >= 0,
             "an integer >= 0 (0: batches padded to max_points)"),
        ))
        weights = self.data_weights
        # Written so that NaN fails (its comparisons are all False).
        if not (all(isinstance(w, (int, float)) and not isinstance(w, bool)
                    and 0 <= w < float("inf") for w in weights)
                and (not weights or sum(weights) > 0)):
            raise ValueError(f"data_weights: expected finite numbers >= 0, not all 0, got "
                             f"{','.join(map(str, weights))}")


def check_batch_mix(train_config, data_config):
    """ValueError naming the field unless the two configs can train together: frac_3d must
    give every batch of batch_size at least one example of each kind it asks for
    (round(frac_3d * batch_size) >= 1 when frac_3d > 0, batch_size minus that >= 1 when
    frac_3d < 1), and lambda_2d must be > 0 when frac_3d is 0 (L2D is then the only loss)."""
    frac_3d, batch_size = data_config.frac_3d, train_config.batch_size
    if frac_3d == 0 and train_config.lambda_2d == 0:
        raise ValueError("lambda_2d: expected > 0 with frac_3d 0, got 0: no batch has a 3D "
                         "label, so L2D is the only loss that trains the model")
    num_3d = num_3d_per_batch(frac_3d, batch_size)
    got = f"got round({frac_3d} * batch_size {batch_size}) = {num_3d}"
    if frac_3d > 0 and num_3d < 1:
        raise ValueError(
            f"frac_3d: expected at least 1 3D-labelled example in every batch, {got}; use "
            f"frac_3d >= 0.5 / batch_size ({0.5 / batch_size:.3g}), a larger "
            "batch_size (--batch-size) or frac_3d 0")
    if frac_3d < 1 and num_3d > batch_size - 1:
        raise ValueError(
            f"frac_3d: expected at least 1 2D-only example in every batch, {got} of "
            f"{batch_size}; use frac_3d < 1 - 0.5 / batch_size "
            f"({1 - 0.5 / batch_size:.3g}), a larger batch_size (--batch-size) or frac_3d 1")


def check_data_weights(data_config, num_sources):
    """ValueError naming data_weights unless it is () or holds one weight per dataset folder
    (num_sources of them)."""
    weights = data_config.data_weights
    if weights and len(weights) != num_sources:
        raise ValueError(f"data_weights: expected one weight per data folder ({num_sources}), "
                         f"got {len(weights)}: {','.join(map(str, weights))}")


def _check_integers(config, fields):
    """ValueError naming the first of fields whose value is not an int (a bool is not)."""
    for field in fields:
        value = getattr(config, field)
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{field}: expected an integer, got {value!r}")


def _check_ranges(config, checks):
    """ValueError naming the field of the first (field, ok, expected) of checks not ok."""
    for field, ok, expected in checks:
        if not ok:
            raise ValueError(f"{field}: expected {expected}, got {getattr(config, field)}")


# "paper": the paper's network (U-Net 2,095,392 parameters, Transformer 3,231,232 against the
# paper's 3,229,696, head 771); PointNet and PointNet++ are Qi et al.'s classification networks
# (1.19x and 1.39x the Transformer's parameters).
# "small", for CPU runs: the same topology scaled down. The U-Net has half the paper's widths
# (521,312 parameters). The PointNets are Qi's per-point widths halved, ending at 64 wide so
# that the Dense to 14 joint features of 64 stays small (0.94x and 1.44x the Transformer's
# parameters); PointNet++ keeps Qi's centroid fractions of the points (1/2, then 1/8).
# "small" uses fourier_sigma 1 instead of the paper's 10: on our synthetic data, with points in
# box-frame metres, it was the best of 0.3, 1, 3 and 10 at 600 steps (val MPJPE 11.93 cm
# against 12.45 and 14.08 for 0.3 and 3; 13.08 against 14.79 for 10 in an earlier run at
# learning rate 1e-3: docs/experiments.md, "Schedules and RFF σ at 600 steps" and "Learning
# that starts at once").
# Its D_p is 64 (32 frequencies), not 32: at 600 steps the test MPJPE over three seeds fell
# from 11.57 to 10.63 cm for +0.4 % parameters (docs/experiments.md, "What a seed moves").
PRESETS = {
    "paper": ModelConfig(),
    "small": ModelConfig(
        crop_height_px=64, crop_width_px=32, max_points=256, unet_filters=(16, 32, 64, 128),
        feature_dim=16, fourier_dim=64, fourier_sigma=1.0, embed_dim=64, num_layers=2,
        num_heads=4, mlp_dim=128, pointnet_mlp_widths=(32, 32, 32, 64, 64),
        pointnet2_num_centroids=(128, 32), pointnet2_mlp_widths=((32, 32, 64), (64, 64, 128)),
        pointnet2_global_mlp_widths=(128, 64)),
}


def get_preset(name: str) -> ModelConfig:
    """Returns the named ModelConfig preset."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]
