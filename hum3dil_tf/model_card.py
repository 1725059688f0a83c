"""The model card of a shipped model, written from its metrics.json record
(hum3dil_tf.pretrained.make): `python -m hum3dil_tf.model_card DIR` rewrites DIR/MODEL_CARD.md
from DIR/metrics.json.

The record's provenance names its training data as `data` (the command that made it, or the
folder) with `data_counts` (its dataset.json counts), or, for a model trained on several
data folders, as lists of both in the same order; the card names each."""

import json
import os
import sys

from hum3dil_tf.atomic_file import atomic_write_text

CARD_FILE = "MODEL_CARD.md"
_ROWS = (("MPJPE 3D (cm)", "mpjpe_3d_cm"), ("MPJPE 2D (px)", "mpjpe_2d_px"),
         ("PEM 3D (cm)", "pem_3d_cm"), ("OKS AP 3D", "oks_ap_3d"))


def _number(value):
    return "n/a" if value is None else f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"


def metrics_table(test):
    """Markdown table: the test metrics of the model beside the mean-pose baseline."""
    model, baseline = test["model"], test["mean_pose"]
    lines = ["| test metric | this model | mean training pose |", "|---|---|---|"]
    for label, key in _ROWS:
        lines.append(f"| {label} | {_number(model[key])} | {_number(baseline[key])} |")
    for kind in ("3d", "2d"):
        for threshold in model[f"pck_{kind}"]:
            lines.append(f"| PCK {kind.upper()} @ {threshold} | "
                         f"{_number(model[f'pck_{kind}'][threshold])} | "
                         f"{_number(baseline[f'pck_{kind}'][threshold])} |")
    lines.append(f"| examples / labelled 3D joints / labelled 2D joints | "
                 f"{model['num_examples']} / {model['num_joints_3d']} / "
                 f"{model['num_joints_2d']} | the same |")
    return "\n".join(lines)


def _counts(counts):
    """'train 16,000 examples (1,000 with 3D labels), val 2,000, test 2,000' from dataset.json's
    counts."""
    parts = [f"{split} {kinds['examples']:,}" for split, kinds in counts.items()]
    train = counts.get("train")
    if train:
        parts[list(counts).index("train")] += (f" ({train['with_3d']:,} with 3D labels, "
                                               f"{train['with_2d']:,} with 2D labels)")
    return "examples: " + ", ".join(parts)


def _sources(provenance):
    """[(data, its dataset.json counts)] of the training data folders of a provenance
    (module docstring)."""
    if isinstance(provenance["data"], str):
        return [(provenance["data"], provenance["data_counts"])]
    return list(zip(provenance["data"], provenance["data_counts"]))


def _people(sources):
    """Who the training data held, from the sources' dataset.json counts: pedestrians only
    (data of generator version 1, before the cyclist class, or no cyclist drawn), or how many
    of its training examples are cyclists; and the person the model is for."""
    trains = [counts.get("train", {}) for _, counts in sources]
    cyclists = sum(train.get("cyclists", 0) for train in trains)
    if not cyclists:
        return "pedestrians only", "a pedestrian"
    examples = sum(train.get("examples", 0) for train in trains)
    return (f"pedestrians and cyclists ({cyclists:,} of {examples:,} training examples "
            "cyclists)", "a pedestrian or cyclist")


def _data_step(sources):
    """The card's line on the training data: each source and its counts."""
    named = "; ".join(f"`{data}` ({_counts(counts)})" for data, counts in sources)
    return f"data: {named}" if len(sources) == 1 else f"data, {len(sources)} folders: {named}"


def _exported(exported):
    """The sentence on a later export of `1/` from the same weights, or nothing."""
    if not exported:
        return ""
    return (f"\n\n`1/` was written again from the same weights, with the serving signature of "
            f"commit {exported['commit']}: `{exported['command']}` ({exported['machine']}; "
            f"{exported['utc']} UTC; Keras {exported['keras']}).")


def render(record):
    """The card's Markdown text."""
    p, test = record["provenance"], record["test"]
    ratio = test["model"]["mpjpe_3d_cm"] / test["mean_pose"]["mpjpe_3d_cm"]
    people, person = _people(_sources(p))
    return f"""# hum3dil-synthetic

HUM3DIL, the `small` preset ({p['parameters']:,} parameters), trained on synthetic WOD-like
{people}. It predicts the 14 3D keypoints of {person} from one camera crop and
the LiDAR points in its 3D box.

## What it is not

**It was never trained on real sensor data.** Its images and points come from this
project's generator: ray-cast people, scenes and a simulated Waymo rig. Expect it to fail on
real camera images and real LiDAR until it is fine-tuned on real data
(`python train.py --init-from {p['out']}/hum3dil-synthetic.keras --preset small
--data YOUR_DATA`). It is shipped to try the tools at once, and as a starting
point, not as a pose estimator for the road. No Waymo Open Dataset data was used (its licence
does not allow shipping weights trained on it).

## Files

- `1/`: the SavedModel, signature `serving_default` (docs/serving.md); TF Serving serves
  this folder as shipped.
- `hum3dil-synthetic.keras`: the same weights, no optimizer state, for `eval.py
  --checkpoint`, `train.py --init-from` and `hum3dil_tf.predict.Predictor`.
- `metrics.json`: the figures below and how they were made, as JSON.

## How it was made

One command from a fresh clone, all seeds fixed: `{p['made_by']}`. It runs:

1. {_data_step(_sources(p))};
2. training: `{p['train']}` (best validation epoch: {p['best_epoch']});
3. evaluation: `{p['evaluate']}`, and `python eval.py --baseline --split test --data DATA`;
4. export of the best checkpoint as `1/` and the `.keras` file.

Commit {p['commit']}; {p['machine']}; {p['started_utc']} to {p['finished_utc']} UTC;
Keras {p['keras']}.{_exported(p.get('exported'))}

## Test metrics (synthetic test split)

Waymo's keypoint metrics (docs/conventions.md), on the test split of the data above; the
baseline is the mean training pose placed in each box. The model's MPJPE 3D is {ratio:.2f} x
the baseline's.

{metrics_table(test)}
"""


def write(model_dir, record):
    """Writes model_dir/MODEL_CARD.md from record, whole or not at all; returns its path."""
    path = os.path.join(model_dir, CARD_FILE)
    atomic_write_text(path, render(record))
    return path


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        sys.exit("usage: python -m hum3dil_tf.model_card DIR (a folder with metrics.json)")
    with open(os.path.join(argv[0], "metrics.json"), encoding="utf-8") as f:
        print(write(argv[0], json.load(f)))


if __name__ == "__main__":
    main()
