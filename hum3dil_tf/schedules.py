"""Learning-rate schedules of a training run (TrainConfig.lr_schedule, .warmup_steps).

"exponential" (the paper's): the rate times lr_decay_rate once per epoch (staircase).
"cosine": from the rate to 0 over the run's steps (Keras' CosineDecay).
Either is multiplied by a linear warm-up over the first warmup_steps steps when that is > 0.
"""

import keras


@keras.saving.register_keras_serializable(package="hum3dil")
class LinearWarmup(keras.optimizers.schedules.LearningRateSchedule):
    """schedule(step) × min(1, (step + 1) / warmup_steps): the rate of step 0 is
    schedule(0) / warmup_steps, full from step warmup_steps - 1 on.

    Keras has a warm-up only inside CosineDecay; this one wraps any schedule, the paper's
    exponential decay included."""

    def __init__(self, schedule, warmup_steps):
        if warmup_steps < 1:
            raise ValueError(f"warmup_steps: expected an integer >= 1, got {warmup_steps}")
        self.schedule = schedule
        self.warmup_steps = warmup_steps

    def __call__(self, step):
        step = keras.ops.cast(step, "float32")
        ramp = keras.ops.minimum(1.0, (step + 1.0) / self.warmup_steps)
        return self.schedule(step) * ramp

    def get_config(self):
        return {"schedule": keras.optimizers.schedules.serialize(self.schedule),
                "warmup_steps": self.warmup_steps}

    @classmethod
    def from_config(cls, config):
        config = dict(config)
        config["schedule"] = keras.optimizers.schedules.deserialize(config["schedule"])
        return cls(**config)


def make_schedule(train_config, steps_per_epoch):
    """The learning-rate schedule of train_config over train_config.epochs epochs of
    steps_per_epoch steps (module docstring)."""
    if train_config.lr_schedule == "cosine":
        schedule = keras.optimizers.schedules.CosineDecay(
            train_config.learning_rate, decay_steps=train_config.epochs * steps_per_epoch)
    else:
        schedule = keras.optimizers.schedules.ExponentialDecay(
            train_config.learning_rate, decay_steps=steps_per_epoch,
            decay_rate=train_config.lr_decay_rate, staircase=True)
    if train_config.warmup_steps:
        schedule = LinearWarmup(schedule, train_config.warmup_steps)
    return schedule
