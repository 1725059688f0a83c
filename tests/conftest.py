"""Shared test set-up: quiet TensorFlow, fixed seeds, the path to ../shared."""

import os
import pathlib

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import pytest  # noqa: E402

SHARED = pathlib.Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture
def shared_dir():
    """../shared beside the checkout; skips the test when it is absent (users' machines)."""
    if not SHARED.is_dir():
        pytest.skip("../shared is absent: it exists beside the checkout in development and CI only")
    return SHARED


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory):
    """A tiny synthetic dataset (48 examples, a third with 3D labels in train), made once."""
    import dataclasses

    from hum3dil_tf.data.synthetic.generator import SyntheticConfig, generate_dataset

    root = tmp_path_factory.mktemp("synthetic")
    config = dataclasses.replace(SyntheticConfig(), train_mix=(2, 1, 1), val_frac=0.17,
                                 test_frac=0.17)
    generate_dataset(str(root), 48, seed=3, workers=1, config=config, progress=False)
    return str(root)


def tiny_model_config(**overrides):
    """A ModelConfig small enough for a few training steps in seconds."""
    import dataclasses

    from hum3dil_tf.config import get_preset

    fields = dict(crop_height_px=32, crop_width_px=16, max_points=64, unet_filters=(4, 8),
                  feature_dim=8, fourier_dim=8, embed_dim=16, num_layers=1, num_heads=2,
                  mlp_dim=32)
    fields.update(overrides)
    return dataclasses.replace(get_preset("small"), **fields)
