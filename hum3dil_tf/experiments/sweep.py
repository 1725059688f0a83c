"""The paper's Figure 4, left: validation error over λ (the 2D loss weight) × the 3D fraction.

Every cell of the grid trains the same model under the same budget with its own lambda_2d and
frac_3d (the share of 3D-labelled examples in each batch). The heat-map is
hum3dil_tf.plots.error_heatmaps.
"""

import dataclasses
import os

import numpy as np

from hum3dil_tf import plots
from hum3dil_tf.atomic_file import atomic_write_text
from hum3dil_tf.experiments import report
from hum3dil_tf.experiments.experiment import describe_budget, run_experiments
from hum3dil_tf.json_file import write_json


def cell_name(lambda_2d, frac_3d):
    """The run folder name of one grid cell."""
    return f"lambda{lambda_2d:g}-frac{frac_3d:g}"


def run_sweep(model_config, train_config, data_config, data_dir, runs_dir, lambdas, fracs_3d,
              jobs=1, verbose=2):
    """Trains and evaluates every (λ, frac_3d) cell into runs_dir/<cell_name>, `jobs` at once
    (experiment.run_experiments).

    Returns {"lambdas": [R], "fracs_3d": [C], "cells": [R][C] records of
    experiment.run_experiment, "budget": describe_budget(train_config, data_config)}.
    """
    if not lambdas or not fracs_3d:
        raise ValueError("lambdas, fracs_3d: expected at least one value each")
    grid = [(lambda_2d, frac_3d) for lambda_2d in lambdas for frac_3d in fracs_3d]
    experiments = [(model_config, dataclasses.replace(train_config, lambda_2d=lambda_2d),
                    dataclasses.replace(data_config, frac_3d=frac_3d),
                    os.path.join(runs_dir, cell_name(lambda_2d, frac_3d)))
                   for lambda_2d, frac_3d in grid]
    records = []
    for (lambda_2d, frac_3d), record in zip(
            grid, run_experiments(experiments, data_dir, jobs, verbose)):
        records.append(record)
        print(f"{cell_name(lambda_2d, frac_3d)}: trained in {record['train_seconds']:.0f} s; "
              f"val MPJPE 3D {report.number(record['val']['mpjpe_3d_cm'])} cm")
    cells = [records[i:i + len(fracs_3d)] for i in range(0, len(records), len(fracs_3d))]
    return {"lambdas": list(lambdas), "fracs_3d": list(fracs_3d), "cells": cells,
            "budget": describe_budget(train_config, data_config)}


def metric_grid(results, split, key):
    """[R, C] float array of one metric over the grid (NaN where it is None)."""
    return np.array([[np.nan if cell[split][key] is None else cell[split][key] for cell in row]
                     for row in results["cells"]], np.float64)


def write_sweep(out_dir, results, data_dir, preset):
    """out_dir/sweep.md, sweep.json and sweep.png (val MPJPE 3D and 2D); returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    lambdas, fracs = results["lambdas"], results["fracs_3d"]
    png_path = plots.error_heatmaps(os.path.join(out_dir, "sweep.png"), lambdas, fracs, {
        "val MPJPE 3D (cm)": metric_grid(results, "val", "mpjpe_3d_cm"),
        "val MPJPE 2D (px)": metric_grid(results, "val", "mpjpe_2d_px")})
    header = ["λ", "3D fraction", "val 3D (cm)", "val 2D (px)", "test 3D (cm)", "test 2D (px)",
              "train time (s)"]
    rows = [[f"{lam:g}", f"{frac:g}", *(report.number(cell[split][key])
                                       for split in ("val", "test")
                                       for key in ("mpjpe_3d_cm", "mpjpe_2d_px")),
             f"{cell['train_seconds']:.0f}"]
            for lam, row in zip(lambdas, results["cells"]) for frac, cell in zip(fracs, row)]
    grid_3d = metric_grid(results, "val", "mpjpe_3d_cm")
    surface = report.markdown_table(
        ["λ \\ 3D fraction", *(f"{f:g}" for f in fracs)],
        [[f"{lam:g}", *(report.number(None if np.isnan(v) else v) for v in grid_row)]
         for lam, grid_row in zip(lambdas, grid_3d)])
    lines = ["# Error over λ and the 3D fraction (Figure 4, left)", "",
             f"Data: `{data_dir}`; preset `{preset}`. One budget for every cell: "
             f"{results['budget']}. Metrics: MPJPE of the model after its last step.", "",
             "Val MPJPE 3D (cm):", "", surface, "", "All metrics:", "",
             report.markdown_table(header, rows), "",
             report.train_cpus([cell for row in results["cells"] for cell in row]), "",
             f"![sweep]({os.path.basename(png_path)})",
             "", report.provenance()]
    md_path = os.path.join(out_dir, "sweep.md")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    json_path = os.path.join(out_dir, "sweep.json")
    write_json(json_path, dict(results, data=data_dir, preset=preset))
    return md_path, json_path, png_path
