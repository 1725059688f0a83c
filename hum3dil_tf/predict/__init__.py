"""Predictions of a trained HUM3DIL model on one frame of any camera + LiDAR rig, on dataset
examples, or on the generated demo frame: `Predictor` (hum3dil_tf.predict.predictor) and the
`python predict.py` modes (hum3dil_tf.predict.modes)."""

from hum3dil_tf.predict.predictor import ModelFileError, Predictor  # noqa: F401
