"""The learning-rate schedules: their rates step by step and their serialisation (a run
resumes from a .keras checkpoint whose optimizer holds the schedule)."""

import keras
import numpy as np
import pytest

from hum3dil_tf import schedules
from hum3dil_tf.config import TrainConfig


def _rates(schedule, steps):
    return np.array([float(schedule(step)) for step in steps])


def test_the_paper_schedule_decays_once_per_epoch():
    schedule = schedules.make_schedule(TrainConfig(learning_rate=1e-3, lr_decay_rate=0.5,
                                                   epochs=3), steps_per_epoch=4)
    np.testing.assert_allclose(_rates(schedule, [0, 3, 4, 7, 8]),
                               [1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4], rtol=1e-6)


def test_cosine_falls_from_the_rate_to_zero_over_the_run():
    schedule = schedules.make_schedule(TrainConfig(learning_rate=1e-3, lr_schedule="cosine",
                                                   epochs=2), steps_per_epoch=50)
    np.testing.assert_allclose(_rates(schedule, [0, 50, 100]), [1e-3, 5e-4, 0.0], atol=1e-9)


def test_warmup_ramps_the_rate_up_linearly_then_follows_the_schedule():
    config = TrainConfig(learning_rate=1e-3, lr_decay_rate=0.5, epochs=2, warmup_steps=4)
    schedule = schedules.make_schedule(config, steps_per_epoch=10)
    np.testing.assert_allclose(_rates(schedule, [0, 1, 3, 9, 10]),
                               [2.5e-4, 5e-4, 1e-3, 1e-3, 5e-4], rtol=1e-6)


def _rates_of(optimizer, steps):
    """The optimizer's learning rate at each step (its iteration count set to the step)."""
    rates = []
    for step in steps:
        optimizer.iterations.assign(step)
        rates.append(float(optimizer.learning_rate))
    return np.array(rates)


def test_an_optimizer_with_a_warmup_schedule_serialises_to_the_same_rates():
    config = TrainConfig(learning_rate=1e-3, lr_schedule="cosine", epochs=1, warmup_steps=5)
    optimizer = keras.optimizers.Adam(learning_rate=schedules.make_schedule(config, 20))
    restored = keras.saving.deserialize_keras_object(
        keras.saving.serialize_keras_object(optimizer))
    steps = [0, 2, 4, 10, 19]
    cosine = 1e-3 * 0.5 * (1 + np.cos(np.pi * np.array(steps) / 20))
    expected = cosine * np.minimum(1, (np.array(steps) + 1) / 5)  # the warm-up multiplies
    np.testing.assert_allclose(_rates_of(optimizer, steps), expected, rtol=1e-5)
    np.testing.assert_allclose(_rates_of(restored, steps), expected, rtol=1e-5)


def test_a_warmup_of_no_step_is_refused():
    with pytest.raises(ValueError, match="warmup_steps: expected an integer >= 1, got 0"):
        schedules.LinearWarmup(keras.optimizers.schedules.CosineDecay(1e-3, 10), 0)
