"""The tests' one fixtures module: quiet TensorFlow, the tiny synthetic dataset and the tiny
model configs every test module builds on (`from conftest import tiny_model_config`)."""

import contextlib
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import pytest  # noqa: E402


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


def smallest_model_config(**overrides):
    """tiny_model_config at a quarter of its crop and half its points: for the tests that
    export, serve and compare a model many times (tests/test_export.py,
    tests/test_serve_client.py)."""
    fields = dict(crop_height_px=16, crop_width_px=8, max_points=32, feature_dim=4,
                  mlp_dim=16)
    fields.update(overrides)
    return tiny_model_config(**fields)


@contextlib.contextmanager
def steps_run_eagerly():
    """Keras' train, test and predict steps (every tf.function) run eagerly inside: for the
    tests of what a training run writes, reads back and reports, which would otherwise spend
    most of their time tracing those steps (the model's own tests trace them)."""
    import tensorflow as tf

    tf.config.run_functions_eagerly(True)
    try:
        yield
    finally:
        tf.config.run_functions_eagerly(False)


@pytest.fixture
def eager_steps():
    """The test's train, test and predict steps run eagerly (steps_run_eagerly)."""
    with steps_run_eagerly():
        yield
