"""train.py / hum3dil_tf.training: run folder, resume determinism, mirrored strategy."""

import os
import subprocess
import sys
import textwrap

import keras
import numpy as np
import pytest

from conftest import tiny_model_config
from hum3dil_tf import training
from hum3dil_tf.config import TrainConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _train_config(**overrides):
    fields = dict(batch_size=4, frac_3d=0.25, epochs=2, steps_per_epoch=3, learning_rate=1e-3,
                  seed=7, augment=True)
    fields.update(overrides)
    return TrainConfig(**fields)


def _weights(path):
    return [np.asarray(w) for w in keras.saving.load_model(path).weights]


def test_run_folder_layout_and_resume_matches_uninterrupted(synthetic_data, tmp_path):
    config = tiny_model_config()
    whole = str(tmp_path / "whole")
    history = training.train(config, _train_config(), synthetic_data, whole, verbose=0)
    assert [row["epoch"] for row in history] == [0, 1]
    for name in ("config.json", "best.keras", "history.csv", "learning_curve.png",
                 "checkpoints/epoch-001.keras", "checkpoints/epoch-002.keras"):
        assert os.path.exists(os.path.join(whole, name)), name
    assert os.listdir(os.path.join(whole, "logs"))  # TensorBoard events
    assert all(np.isfinite(row["val_mpjpe_3d_cm"]) for row in history)

    parts = str(tmp_path / "parts")
    training.train(config, _train_config(epochs=1), synthetic_data, parts, verbose=0)
    with pytest.raises(FileExistsError, match="--resume"):
        training.train(config, _train_config(), synthetic_data, parts, verbose=0)
    training.train(config, _train_config(), synthetic_data, parts, resume=True, verbose=0)
    assert [row["epoch"] for row in training.read_history(parts)] == [0, 1]

    resumed = _weights(os.path.join(parts, "checkpoints", "epoch-002.keras"))
    uninterrupted = _weights(os.path.join(whole, "checkpoints", "epoch-002.keras"))
    first_epoch = _weights(os.path.join(whole, "checkpoints", "epoch-001.keras"))
    assert any(not np.array_equal(a, b) for a, b in zip(first_epoch, uninterrupted))
    for a, b in zip(resumed, uninterrupted):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_resume_needs_a_checkpoint_and_the_same_config(synthetic_data, tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        training.train(tiny_model_config(), _train_config(), synthetic_data,
                       str(tmp_path / "empty"), resume=True, verbose=0)
    run = str(tmp_path / "run")
    training.train(tiny_model_config(), _train_config(epochs=1), synthetic_data, run, verbose=0)
    with pytest.raises(ValueError, match="differs"):
        training.train(tiny_model_config(embed_dim=32), _train_config(), synthetic_data, run,
                       resume=True, verbose=0)


def test_training_lowers_the_loss(synthetic_data, tmp_path):
    history = training.train(
        tiny_model_config(), _train_config(epochs=4, steps_per_epoch=6, learning_rate=3e-3,
                                           augment=False),
        synthetic_data, str(tmp_path / "run"), verbose=0)
    assert history[-1]["loss"] < 0.8 * history[0]["loss"]


def test_mirrored_strategy_on_two_logical_cpus(synthetic_data, tmp_path):
    # Logical devices must be set before TensorFlow starts, hence a fresh process.
    script = textwrap.dedent(f"""
        import tensorflow as tf
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(
            cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
        import sys
        sys.path.insert(0, {os.path.join(REPO, "tests")!r})
        from conftest import tiny_model_config
        from hum3dil_tf import training
        from hum3dil_tf.config import TrainConfig
        strategy = training.make_strategy("mirrored")
        assert strategy.num_replicas_in_sync == 2, strategy.num_replicas_in_sync
        history = training.train(
            tiny_model_config(), TrainConfig(batch_size=4, epochs=1, steps_per_epoch=2, seed=1),
            {synthetic_data!r}, {str(tmp_path / "run")!r}, strategy_name="mirrored", verbose=0)
        print("LOSS", history[-1]["loss"])
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    loss = float(done.stdout.split("LOSS")[-1])
    assert np.isfinite(loss)
    assert os.path.exists(tmp_path / "run" / "checkpoints" / "epoch-001.keras")
