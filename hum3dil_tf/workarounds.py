"""Every place where hum3dil_tf reaches into a private part of Keras or TensorFlow, each with
the upstream issue it works around. Remove one when the issue is fixed in the versions that
setup.cfg allows.
"""

import tensorflow as tf


class SkipSymbolicBuildWhenBuilt:
    """A keras.Model mixin (before keras.Model in the bases): Keras' build from a batch is
    skipped when the model and its optimizer are built.

    keras-team/keras#20329: under a tf.distribute strategy, fit and evaluate take one batch
    from the training iterator to build the model symbolically, and do not train on it, even
    when there is nothing left to build. task.compile_for_training builds both first."""

    def _maybe_symbolic_build(self, iterator=None, data_batch=None):
        if not (self.built and (self.optimizer is None or self.optimizer.built)):
            super()._maybe_symbolic_build(iterator=iterator, data_batch=data_batch)


def in_multi_worker_mode():
    """Whether the current strategy is a MultiWorkerMirroredStrategy over several workers
    (its public API says only that it is one; one worker of one is not several)."""
    strategy = tf.distribute.get_strategy()
    return (isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy)
            and strategy.extended._in_multi_worker_mode())


def logs_for_multi_worker_reduce(logs):
    """A train/test step's logs {name: scalar} as fit and evaluate can reduce them across the
    workers of a multi-worker strategy: tensorflow/tensorflow#72388, Keras reduces each log
    along axis 0, which a scalar does not have. Unchanged outside one."""
    if not in_multi_worker_mode():
        return logs
    return {name: tf.reshape(value, [1]) for name, value in logs.items()}
