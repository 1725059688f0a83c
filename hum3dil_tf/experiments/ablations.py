"""The paper's Table 3: the full model and its ablations, trained under one budget.

Every variant starts from the same ModelConfig, TrainConfig (steps, batch, learning rate, seed)
and DataConfig (3D fraction) and changes only what its row of Table 3 names. The paper's numbers are
WOD validation MPJPE (docs/conventions.md); ours are on the val and test splits of our data.
"""

import dataclasses
import os

from hum3dil_tf import plots
from hum3dil_tf.atomic_file import atomic_write_text
from hum3dil_tf.experiments import report
from hum3dil_tf.experiments.experiment import describe_budget, mean_pose_record, run_experiments
from hum3dil_tf.json_file import write_json
from hum3dil_tf.run import Run


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row of Table 3: its label, the paper's val MPJPE and the config fields it changes."""

    label: str
    paper_mpjpe_3d_cm: float
    paper_mpjpe_2d_px: float
    model_changes: dict = dataclasses.field(default_factory=dict)
    train_changes: dict = dataclasses.field(default_factory=dict)


# In the order of the paper's Table 3.
VARIANTS = {
    "lambda0": Variant("λ = 0", 8.62, 15.61, train_changes={"lambda_2d": 0.0}),
    "pointnet": Variant("PointNet", 8.16, 9.96, model_changes={"backbone": "pointnet"}),
    "no_rgb": Variant("w/o RGB", 8.06, 11.41, model_changes={"use_rgb": False}),
    "no_depth": Variant("w/o depth", 7.63, 9.13, model_changes={"use_depth": False}),
    "pointnet2": Variant("PointNet++", 7.71, 9.36, model_changes={"backbone": "pointnet++"}),
    "no_rff": Variant("w/o RFF", 7.01, 8.79, model_changes={"use_rff": False}),
    "full": Variant("full", 6.72, 8.33),
}


def run_ablations(model_config, train_config, data_config, data_dir, runs_dir,
                  names=tuple(VARIANTS), jobs=1, verbose=2):
    """Trains and evaluates the variants `names` (keys of VARIANTS), in Table 3's order.

    Each variant trains into runs_dir/<name>, `jobs` at once (experiment.run_experiments).
    Returns {"rows": [dict(record of experiment.run_experiment, variant=name)], "mean_pose":
    val/test metrics of the mean training pose, "budget": one sentence on the shared budget}.
    """
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        raise ValueError(f"variants: unknown {unknown}; expected some of {list(VARIANTS)}")
    chosen = [n for n in VARIANTS if n in names]
    experiments = [(dataclasses.replace(model_config, **VARIANTS[name].model_changes),
                    dataclasses.replace(train_config, **VARIANTS[name].train_changes),
                    data_config, os.path.join(runs_dir, name)) for name in chosen]
    rows = []
    for name, (*_, run_dir), record in zip(
            chosen, experiments, run_experiments(experiments, data_dir, jobs, verbose)):
        rows.append(dict(record, variant=name, val_curve=val_curve(Run(run_dir), train_config)))
        print(f"{name}: {_summary_line(record)}")
    budget = (f"{describe_budget(train_config, data_config)}, λ = {train_config.lambda_2d:g} "
              f"(0 in the λ = 0 row), {data_config.frac_3d:g} of each batch with 3D labels")
    return {"rows": rows, "mean_pose": mean_pose_record(model_config, data_dir),
            "budget": budget}


def val_curve(run, train_config):
    """[(training step, val MPJPE 3D cm)] after each epoch of a finished run."""
    return [((row["epoch"] + 1) * train_config.steps_per_epoch, row["val_mpjpe_3d_cm"])
            for row in run.read_history() if "val_mpjpe_3d_cm" in row]


def _summary_line(record):
    val = record["val"]
    return (f"trained in {record['train_seconds']:.0f} s; val MPJPE 3D "
            f"{report.number(val['mpjpe_3d_cm'])} cm, 2D {report.number(val['mpjpe_2d_px'])} px")


def ablation_table(results):
    """Table 3 beside ours, as Markdown."""
    header = ["variant", "paper 3D (cm)", "paper 2D (px)", "val 3D (cm)", "val 2D (px)",
              "test 3D (cm)", "test 2D (px)", "params", "train time (s)"]
    rows = []
    for row in results["rows"]:
        variant = VARIANTS[row["variant"]]
        rows.append([variant.label, f"{variant.paper_mpjpe_3d_cm:.2f}",
                     f"{variant.paper_mpjpe_2d_px:.2f}", *_metrics(row), f"{row['params']:,}",
                     f"{row['train_seconds']:.0f}"])
    rows.append(["mean training pose (reference)", "", "", *_metrics(results["mean_pose"]),
                 "0", ""])
    return report.markdown_table(header, rows)


def _metrics(record):
    return [report.number(record[split][key]) for split in ("val", "test")
            for key in ("mpjpe_3d_cm", "mpjpe_2d_px")]


def write_ablations(out_dir, results, data_dir, preset):
    """out_dir/ablations.md (table, budget, learning curves), ablations.json (results) and
    ablations_curves.png (val MPJPE 3D of every variant after each epoch); returns the .md
    and .json paths."""
    os.makedirs(out_dir, exist_ok=True)
    rows = results["rows"]
    val_examples = rows[0]["val"]["num_examples"] if rows else 0
    test_examples = rows[0]["test"]["num_examples"] if rows else 0
    lines = [
        "# Table 3: ablations", "",
        f"Data: `{data_dir}` (val {val_examples} examples, test {test_examples}); "
        f"preset `{preset}`. One budget for every variant: {results['budget']}. "
        "Metrics: MPJPE of the model after its last step; the paper's are on WOD validation.",
        "", ablation_table(results), "", report.train_cpus(rows), "", report.provenance()]
    curves = {VARIANTS[row["variant"]].label: row["val_curve"] for row in rows
              if row.get("val_curve")}
    if curves:
        curves_path = plots.learning_curves(
            os.path.join(out_dir, "ablations_curves.png"), {"val MPJPE 3D (cm)": curves},
            x_label="training step")
        lines[-1:-1] = [f"![val MPJPE 3D of every variant]({os.path.basename(curves_path)})", ""]
    md_path = os.path.join(out_dir, "ablations.md")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    json_path = os.path.join(out_dir, "ablations.json")
    write_json(json_path, dict(results, data=data_dir, preset=preset))
    return md_path, json_path
