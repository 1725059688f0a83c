"""Parameter count of a HUM3DIL preset per component, beside the paper's figures.

    python -m hum3dil_tf.summary --preset paper [--json]
"""

import argparse
import json

from hum3dil_tf.config import PRESETS, get_preset
from hum3dil_tf.model import build_model

# Zanfir et al., CoRL 2022: parameters of the full model.
PAPER_PARAMS = {"unet": 2_095_392, "transformer": 3_229_696, "head": 771, "total": 5_325_859}


def component_params(model):
    """{component: parameter count (trainable and not)} of a built HUM3DIL model; the backbone
    is keyed by its config name ("transformer" includes the embedding and the joint tokens);
    point_tokens holds the fixed Random Fourier Features frequencies."""
    return {"unet": model.unet.count_params(),
            "point_tokens": model.point_tokens.count_params(),
            model.config.backbone: model.backbone.count_params(),
            "head": model.joint_head.count_params(),
            "total": model.count_params()}


def relative_differences(counts):
    """{component: (count - paper) / paper} for the components the paper reports."""
    return {name: (count - PAPER_PARAMS[name]) / PAPER_PARAMS[name]
            for name, count in counts.items() if name in PAPER_PARAMS}


def format_table(counts):
    differences = relative_differences(counts)
    lines = [f"{'component':<14}{'params':>12}{'paper':>12}{'rel. diff':>11}"]
    for name, count in counts.items():
        paper = f"{PAPER_PARAMS[name]:,}" if name in PAPER_PARAMS else "-"
        difference = f"{differences[name]:+.2%}" if name in differences else "-"
        lines.append(f"{name:<14}{count:>12,}{paper:>12}{difference:>11}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    counts = component_params(build_model(get_preset(args.preset)))
    if args.json:
        components = {name: count for name, count in counts.items() if name != "total"}
        print(json.dumps({"preset": args.preset, "total_params": counts["total"],
                          "components": components, "paper": PAPER_PARAMS,
                          "relative_difference": relative_differences(counts)}))
    else:
        print(f"preset {args.preset}")
        print(format_table(counts))


if __name__ == "__main__":
    main()
