"""The paper's Figure 4, left: validation error over λ (the 2D loss weight) × the 3D fraction.

Every cell of the grid trains the same model under the same budget with its own lambda_2d and
frac_3d (the share of 3D-labelled examples in each batch).
"""

import dataclasses
import os

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from hum3dil_tf.evaluation import write_json
from hum3dil_tf.experiments import report
from hum3dil_tf.experiments.experiment import describe_budget, run_experiment
from hum3dil_tf.plots import DPI

CELL_SIZE_IN = 1.2


def cell_name(lambda_2d, frac_3d):
    """The run folder name of one grid cell."""
    return f"lambda{lambda_2d:g}-frac{frac_3d:g}"


def run_sweep(model_config, train_config, data_dir, runs_dir, lambdas, fracs_3d, verbose=2):
    """Trains and evaluates every (λ, frac_3d) cell into runs_dir/<cell_name>.

    Returns {"lambdas": [R], "fracs_3d": [C], "cells": [R][C] records of
    experiment.run_experiment, "budget": describe_budget(train_config)}.
    """
    if not lambdas or not fracs_3d:
        raise ValueError("lambdas, fracs_3d: expected at least one value each")
    cells = []
    for lambda_2d in lambdas:
        cells.append([])
        for frac_3d in fracs_3d:
            name = cell_name(lambda_2d, frac_3d)
            record = run_experiment(
                model_config, dataclasses.replace(train_config, lambda_2d=lambda_2d,
                                                  frac_3d=frac_3d),
                data_dir, os.path.join(runs_dir, name), verbose)
            cells[-1].append(record)
            print(f"{name}: trained in {record['train_seconds']:.0f} s; val MPJPE 3D "
                  f"{report.number(record['val']['mpjpe_3d_cm'])} cm")
    return {"lambdas": list(lambdas), "fracs_3d": list(fracs_3d), "cells": cells,
            "budget": describe_budget(train_config)}


def metric_grid(results, split, key):
    """[R, C] float array of one metric over the grid (NaN where it is None)."""
    return np.array([[np.nan if cell[split][key] is None else cell[split][key] for cell in row]
                     for row in results["cells"]], np.float64)


def error_heatmaps(path, lambdas, fracs_3d, panels):
    """Heatmaps over λ (rows) × 3D fraction (columns), one panel each, cells annotated.

    lambdas [R], fracs_3d [C]; panels {title: [R, C] errors} (NaN cells are left blank).
    The lowest cell of each panel is outlined.
    """
    shape = (len(lambdas), len(fracs_3d))
    grids = {title: np.asarray(grid, np.float64) for title, grid in panels.items()}
    for title, grid in grids.items():
        if grid.shape != shape:
            raise ValueError(f"panels[{title!r}]: expected shape {list(shape)}, "
                             f"got {list(grid.shape)}")
    width_in = max(3.0, CELL_SIZE_IN * shape[1] + 2.0)
    figure = Figure(figsize=(width_in * len(grids), CELL_SIZE_IN * shape[0] + 1.8),
                    layout="constrained")
    for axes, (title, grid) in zip(np.atleast_1d(figure.subplots(1, len(grids))), grids.items()):
        image = axes.imshow(np.ma.masked_invalid(grid), cmap="viridis_r", aspect="auto")
        figure.colorbar(image, ax=axes)
        for (row, column), value in np.ndenumerate(grid):
            if np.isfinite(value):  # dark text on the light (low) end of viridis_r
                color = "black" if image.norm(value) < 0.5 else "white"
                axes.text(column, row, f"{value:.2f}", ha="center", va="center", color=color,
                          fontsize=9)
        if np.isfinite(grid).any():
            row, column = np.unravel_index(np.nanargmin(grid), shape)
            axes.add_patch(Rectangle((column - 0.5, row - 0.5), 1, 1, fill=False,
                                     edgecolor="red", linewidth=2))
        axes.set_xticks(range(shape[1]), [f"{f:g}" for f in fracs_3d])
        axes.set_yticks(range(shape[0]), [f"{lam:g}" for lam in lambdas])
        axes.set_xlabel("fraction of 3D-labelled examples per batch")
        axes.set_ylabel("λ (weight of the 2D loss)")
        axes.set_title(title)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    figure.savefig(path, dpi=DPI)
    return path


def write_sweep(out_dir, results, data_dir, preset):
    """out_dir/sweep.md, sweep.json and sweep.png (val MPJPE 3D and 2D); returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    lambdas, fracs = results["lambdas"], results["fracs_3d"]
    png_path = error_heatmaps(os.path.join(out_dir, "sweep.png"), lambdas, fracs, {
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
             report.markdown_table(header, rows), "", f"![sweep]({os.path.basename(png_path)})",
             "", report.provenance()]
    md_path = os.path.join(out_dir, "sweep.md")
    with open(md_path, "w") as f:
        f.write("\n".join(lines) + "\n")
    json_path = os.path.join(out_dir, "sweep.json")
    write_json(json_path, dict(results, data=data_dir, preset=preset))
    return md_path, json_path, png_path
