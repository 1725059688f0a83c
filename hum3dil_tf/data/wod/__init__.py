"""Waymo Open Dataset input: v1 `Frame` tfrecords and v2 parquet components converted into
the example schema (`hum3dil_tf.data.schema`). CLI: `python -m hum3dil_tf.data.wod`."""
