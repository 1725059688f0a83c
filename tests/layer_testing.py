"""A layer test helper in the manner of keras-hub's TestCase.run_layer_test, for the layers of
hum3dil_tf.layers: output shape, weight counts, the get_config round trip and a .keras save
and load round trip inside a tiny model."""

import os
import tempfile

import keras
import numpy as np


def run_layer_test(layer_cls, init_kwargs, expected_output_shape, *, input_shape=None,
                   input_data=None, expected_num_trainable_weights=0,
                   expected_num_non_trainable_weights=0, expected_num_params=None,
                   run_saving_test=True, seed=0, atol=1e-6):
    """Checks layer_cls(**init_kwargs) on one batch; returns the layer (called on it).

    The inputs, passed to the layer as positional arguments: input_data (an array, or a
    tuple of arrays), or else random normal float32 arrays of input_shape (a shape, or a
    tuple of shapes). Checks:
      - the output shape is expected_output_shape;
      - the layer holds expected_num_trainable_weights and _non_trainable_weights weights,
        and expected_num_params parameters (when given; all of them, trainable or not);
      - layer_cls.from_config(get_config()) has the same config and, with the same weights,
        gives the same outputs;
      - (run_saving_test) a keras.Model of keras.Input(s) and the layer gives them too, and
        after model.save(".keras") and keras.models.load_model, the loaded model gives them
        again.
    """
    inputs = _inputs(input_shape, input_data, seed)
    layer = layer_cls(**init_kwargs)
    outputs = np.asarray(layer(*inputs))
    assert outputs.shape == tuple(expected_output_shape), (outputs.shape, expected_output_shape)
    assert len(layer.trainable_weights) == expected_num_trainable_weights, [
        w.path for w in layer.trainable_weights]
    assert len(layer.non_trainable_weights) == expected_num_non_trainable_weights, [
        w.path for w in layer.non_trainable_weights]
    if expected_num_params is not None:
        assert layer.count_params() == expected_num_params, layer.count_params()

    config = layer.get_config()
    rebuilt = layer_cls.from_config(config)
    assert rebuilt.get_config() == config
    rebuilt(*inputs)
    rebuilt.set_weights(layer.get_weights())
    np.testing.assert_allclose(rebuilt(*inputs), outputs, atol=atol)
    if run_saving_test:
        _check_saving(layer_cls, config, layer, inputs, outputs, atol)
    return layer


def _check_saving(layer_cls, config, layer, inputs, outputs, atol):
    symbolic = [keras.Input(np.shape(x)[1:], dtype=str(np.asarray(x).dtype)) for x in inputs]
    inner = layer_cls.from_config(config)
    model = keras.Model(symbolic, inner(*symbolic))
    inner.set_weights(layer.get_weights())
    np.testing.assert_allclose(model(list(inputs)), outputs, atol=atol)
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "layer.keras")
        model.save(path)
        loaded = keras.models.load_model(path)
    assert loaded.layers[-1].get_config() == config
    np.testing.assert_allclose(loaded(list(inputs)), outputs, atol=atol)


def _inputs(input_shape, input_data, seed):
    if (input_shape is None) == (input_data is None):
        raise ValueError("run_layer_test: give input_shape or input_data, not both")
    if input_data is not None:
        data = input_data if isinstance(input_data, tuple) else (input_data,)
        return tuple(np.asarray(x) for x in data)
    shapes = input_shape if isinstance(input_shape[0], (tuple, list)) else (input_shape,)
    rng = np.random.default_rng(seed)
    return tuple(rng.normal(size=shape).astype("float32") for shape in shapes)
