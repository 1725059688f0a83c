"""The paper's experiments on our data: Table 3 (ablations) and Figure 4, left (λ × 3D fraction).

`python -m hum3dil_tf.experiments {ablations,sweep} ...` (see __main__). Each experiment is a
training run folder (hum3dil_tf.training) trained for a fixed number of steps and evaluated
after its last step on val and test (`experiment.run_experiment`); `ablations` and `sweep`
compare such experiments under one budget and write Markdown, JSON and PNG results.
"""
