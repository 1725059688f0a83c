"""Parameter count of a HUM3DIL preset per component, beside the paper's figures.

    python -m hum3dil_tf.summary --preset paper [--backbone transformer] [--json]

Counts are of every weight, trainable or not (BatchNorm moving statistics and the fixed Random
Fourier Features frequencies included), as Keras' count_params. Components: `unet`,
`point_tokens` (the Random Fourier Features frequencies), the backbone under its config name
(`transformer`, with the token embedding, the joint tokens and the final LayerNorm;
`pointnet` or `pointnet++`), `head` (the linear head's Dense), `pose_prior` (the fixed pose,
box frame, that the head's output is added to).

--json prints one object:
    preset, backbone                  the preset's name and config.backbone
    total_params                      the whole model
    paper_total_params                the paper's total (Zanfir et al., CoRL 2022)
    unet_params, transformer_params,  each component ("pointnet_params" or
    head_params, point_tokens_params, "pointnet++_params" in place of transformer_params)
    pose_prior_params
    paper_unet_params, paper_transformer_params, paper_head_params
                                      the paper's figure beside each component it reports
                                      (only the backbone the paper counts: the Transformer)
    components                        {name: {"params": int, "paper_params": int or null,
                                      "relative_difference": (params - paper) / paper or
                                      null}}, the same numbers per component, plus "total"
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402

from hum3dil_tf.config import BACKBONES, PRESETS, get_preset  # noqa: E402
from hum3dil_tf.model import build_model  # noqa: E402

# Zanfir et al., CoRL 2022: parameters of the full model.
PAPER_PARAMS = {"unet": 2_095_392, "transformer": 3_229_696, "head": 771, "total": 5_325_859}


def component_params(model):
    """{component: parameter count (trainable and not)} of a built HUM3DIL model; the backbone
    is keyed by its config name ("transformer" includes the embedding and the joint tokens);
    point_tokens holds the fixed Random Fourier Features frequencies; head is the linear head
    (the paper's 771) and pose_prior the fixed pose it predicts about."""
    head = model.joint_head.dense.count_params()
    return {"unet": model.unet.count_params(),
            "point_tokens": model.point_tokens.count_params(),
            model.config.backbone: model.backbone.count_params(),
            "head": head,
            "pose_prior": model.joint_head.count_params() - head,
            "total": model.count_params()}


def relative_differences(counts):
    """{component: (count - paper) / paper} for the components the paper reports."""
    return {name: (count - PAPER_PARAMS[name]) / PAPER_PARAMS[name]
            for name, count in counts.items() if name in PAPER_PARAMS}


def report(preset, counts, backbone):
    """The --json object (module docstring) of component_params' counts."""
    differences = relative_differences(counts)
    result = {"preset": preset, "backbone": backbone, "total_params": counts["total"],
              "paper_total_params": PAPER_PARAMS["total"]}
    for name, count in counts.items():
        if name != "total":
            result[f"{name}_params"] = count
            if name in PAPER_PARAMS:
                result[f"paper_{name}_params"] = PAPER_PARAMS[name]
    result["components"] = {
        name: {"params": count, "paper_params": PAPER_PARAMS.get(name),
               "relative_difference": differences.get(name)}
        for name, count in counts.items()}
    return result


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
    parser.add_argument("--backbone", choices=BACKBONES,
                        help="count this backbone instead of the preset's (Table 3 rows)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    config = get_preset(args.preset)
    if args.backbone:
        config = dataclasses.replace(config, backbone=args.backbone)
    counts = component_params(build_model(config))
    if args.json:
        print(json.dumps(report(args.preset, counts, config.backbone)))
    else:
        print(f"preset {args.preset}, backbone {config.backbone}")
        print(format_table(counts))


if __name__ == "__main__":
    main()
