"""Synthetic Waymo-like pedestrians: the embedded default dataset (no WOD access needed).

`generate_dataset(out_dir, num_examples, seed)` writes a dataset folder in the example schema
(`hum3dil_tf.data.schema`); `python -m hum3dil_tf.data.synthetic --out DIR --num N --seed S`
does the same from the command line.
"""

from hum3dil_tf.data.synthetic.generator import SyntheticConfig, generate_dataset

__all__ = ["SyntheticConfig", "generate_dataset"]
