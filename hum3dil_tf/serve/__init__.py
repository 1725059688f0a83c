"""Serving an exported HUM3DIL model.

`signature`: the `serving_default` signature (its inputs, outputs, request checks and the
preprocessing the graph does); `rows`: serving rows made from dataset examples and batched;
`testing`: rows of pedestrians in the packaged rig, for checks without a dataset; `client`:
a TF Serving client (python -m hum3dil_tf.serve.client).
"""
