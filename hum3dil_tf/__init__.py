"""hum3dil_tf: HUM3DIL (Zanfir et al., CoRL 2022) in Keras 3 on TensorFlow."""

__version__ = "0.1.0"
