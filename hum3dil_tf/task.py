"""Training a HUM3DIL network: its loss, its metrics and its training and evaluation steps.

HUM3DILTask wraps a network (hum3dil_tf.model.HUM3DIL), as keras-hub's tasks wrap a backbone:
it owns the loss L3D + lambda_2d * L2D (losses.HUM3DILLoss, made here from lambda_2d) and the
metrics loss_3d, loss_2d and mpjpe_3d_cm, and is what `fit` trains and a training checkpoint
holds (with its optimizer state). compile_for_training is the one place where training,
the experiments and the benchmarks make it.
"""

import keras
import tensorflow as tf

from hum3dil_tf import losses, metrics, schedules, workarounds


def make_optimizer(train_config, steps_per_epoch):
    """Adam with train_config's learning-rate schedule (hum3dil_tf.schedules)."""
    return keras.optimizers.Adam(
        learning_rate=schedules.make_schedule(train_config, steps_per_epoch))


def compile_for_training(network, train_config, steps_per_epoch):
    """The HUM3DILTask that trains network (a built HUM3DIL) with train_config's λ and
    optimizer (make_optimizer), compiled; call it inside the strategy's scope."""
    task = HUM3DILTask(network, lambda_2d=train_config.lambda_2d)
    task.compile(optimizer=make_optimizer(train_config, steps_per_epoch))
    return task


@keras.saving.register_keras_serializable(package="hum3dil")
class HUM3DILTask(workarounds.SkipSymbolicBuildWhenBuilt, keras.Model):
    """The network with its training loss and metrics (module docstring).

    Call: the network's (docs/CONTRACTS.md). Labels: the dict of docs/CONTRACTS.md.
    Metrics: loss (L3D + lambda_2d * L2D), loss_3d (m), loss_2d (px), mpjpe_3d_cm (NaN while
    no 3D joint is labelled); under tf.distribute each is the global batch's.

    Args:
        network: a HUM3DIL (built or not).
        lambda_2d: weight of L2D (px) against L3D (m): TrainConfig.lambda_2d.
        dtype: default the network's dtype policy, so that compile wraps the optimizer for
            loss scaling as the network's precision needs.
    """

    def __init__(self, network, lambda_2d=0.01, **kwargs):
        kwargs.setdefault("dtype", network.dtype_policy)
        super().__init__(autocast=False, **kwargs)
        self.network = network
        self.lambda_2d = lambda_2d
        self.training_loss = losses.HUM3DILLoss(lambda_2d)
        self.loss_3d_tracker = keras.metrics.Mean(name="loss_3d")
        self.loss_2d_tracker = keras.metrics.Mean(name="loss_2d")
        self.mpjpe_3d_tracker = MeanOrNaN(name="mpjpe_3d_cm")
        if network.built:
            self.built = True

    def build(self, inputs_shape):
        if not self.network.built:
            self.network.build(inputs_shape)

    def call(self, inputs, training=None):
        return self.network(inputs, training=training)

    def compile(self, optimizer="rmsprop", **kwargs):
        """Keras' compile, but the loss and the metrics are the task's: passing any of loss,
        loss_weights, metrics or weighted_metrics is refused. A built task's optimizer is
        built here too: left to the first step, its variables would make TensorFlow trace
        that step twice, and a checkpoint's optimizer state needs them to load into."""
        given = [name for name in ("loss", "loss_weights", "metrics", "weighted_metrics")
                 if kwargs.get(name) is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: a HUM3DILTask's loss and metrics are its own "
                             "(loss, loss_3d, loss_2d, mpjpe_3d_cm; lambda_2d sets the loss); "
                             "compute other metrics on its predictions (hum3dil_tf.metrics)")
        super().compile(optimizer=optimizer, **kwargs)
        if self.built and not self.optimizer.built:
            self.optimizer.build(self.trainable_variables)

    def compile_from_config(self, config):
        """compile from get_compile_config() (a checkpoint's optimizer)."""
        self.compile(**keras.saving.deserialize_keras_object(config))

    def compute_loss(self, x=None, y=None, y_pred=None, sample_weight=None, training=True):
        """This replica's share of the loss (scalar) of the outputs y_pred against the labels
        y (losses.HUM3DILLoss.terms); updates the loss_3d and loss_2d metrics with the global
        batch's terms."""
        if sample_weight is not None:
            raise ValueError("sample_weight: not supported (the losses are masked by the "
                             "keypoint visibilities)")
        terms = self.training_loss.terms(y, y_pred)
        # The global batch's terms (the replicas' shares summed), the same on every replica.
        global_terms = losses.all_replicas_sum(terms)
        for tracker in (self.loss_3d_tracker, self.loss_2d_tracker):
            tracker.update_state(global_terms[tracker.name])
        return terms["loss"]

    def compute_metrics(self, x, y, y_pred, sample_weight=None):
        """Updates mpjpe_3d_cm with the 3D joint errors (cm) of y_pred against the labels y;
        returns every metric's result (the logs of the step)."""
        labelled_3d = y["keypoints_3d_visibility"] > 0
        errors_cm = metrics.CM_PER_M * losses.joint_distances(
            y_pred["keypoints_3d"], y["keypoints_3d"], labelled_3d, epsilon=0.0)
        # The global batch's errors (every replica's, in batch order), so that each replica's
        # metric is the global one. Weighted by joint: over an epoch this is MPJPE over all
        # labelled 3D joints.
        errors_cm, weights = _all_replicas_concat(
            (errors_cm, tf.cast(labelled_3d, errors_cm.dtype)))
        self.mpjpe_3d_tracker.update_state(errors_cm, sample_weight=weights)
        return workarounds.logs_for_multi_worker_reduce(self.get_metrics_result())

    @property
    def metrics(self):
        return [self.loss_3d_tracker, self.loss_2d_tracker, self.mpjpe_3d_tracker]

    def get_metrics_result(self):
        """Every metric's result (scalar tensors), and "loss": the mean loss, L3D + lambda_2d *
        L2D of the loss_3d and loss_2d means. Not a running mean of its own: its update, the
        sum of those two terms added to a total, is an addition chain that TensorFlow's graph
        optimiser may reorder from one process to the next, which moved the logged loss by a
        float32 step between identical runs."""
        results = super().get_metrics_result()
        return {"loss": results["loss_3d"] + self.lambda_2d * results["loss_2d"], **results}

    def train_step(self, data):
        """One optimizer step, as Keras' TensorFlow trainer writes it: the optimizer scales
        the loss (a LossScaleOptimizer under mixed precision) and applies the gradients; under
        tf.distribute it sums the replicas' gradients, the gradient of the global batch's loss
        (each replica's loss is its share: losses.HUM3DILLoss)."""
        x, y, sample_weight = keras.utils.unpack_x_y_sample_weight(data)
        with tf.GradientTape() as tape:
            y_pred = self(x, training=True)
            loss = self.optimizer.scale_loss(
                self.compute_loss(x, y, y_pred, sample_weight, training=True))
        gradients = tape.gradient(loss, self.trainable_weights)
        self.optimizer.apply(gradients, self.trainable_weights)
        return self.compute_metrics(x, y, y_pred, sample_weight)

    def test_step(self, data):
        x, y, sample_weight = keras.utils.unpack_x_y_sample_weight(data)
        y_pred = self(x, training=False)
        self.compute_loss(x, y, y_pred, sample_weight, training=False)
        return self.compute_metrics(x, y, y_pred, sample_weight)

    def get_config(self):
        config = super().get_config()
        config.update(network=keras.saving.serialize_keras_object(self.network),
                      lambda_2d=self.lambda_2d)
        return config

    @classmethod
    def from_config(cls, config):
        config = dict(config)
        network_config = config.pop("network")
        network = keras.saving.deserialize_keras_object(network_config)
        # Keras builds the file's top model from its build config, not the models inside it.
        if not network.built and network_config.get("build_config"):
            network.build_from_config(network_config["build_config"])
        return cls(network, **config)


class MeanOrNaN(keras.metrics.Mean):
    """keras.metrics.Mean whose result is NaN, not 0, while nothing has been measured (a total
    weight of 0): e.g. mpjpe_3d_cm of an epoch without a labelled 3D joint."""

    def result(self):
        return self.total / self.count


def _all_replicas_concat(values):
    """values (a nest of tensors [B, ...]) concatenated along axis 0 over the replicas of the
    current tf.distribute replica context, in replica order; unchanged with one replica or
    outside one."""
    context = tf.distribute.get_replica_context()
    if context is None or context.num_replicas_in_sync == 1:
        return values
    return context.all_gather(values, axis=0)
