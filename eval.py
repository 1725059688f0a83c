"""Evaluate HUM3DIL: `python eval.py --split test` (default: the newest run's best model).

A bad flag, or data, a run or a model file that cannot be used, or an output that cannot be
written, ends it with one line and status 2. The outputs are checked before evaluating, and
each file is written whole or not at all (a failed write leaves the earlier file unchanged).
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import os  # noqa: E402

from hum3dil_tf import atomic_file, box_noise_curve, cli, evaluation, report  # noqa: E402
from hum3dil_tf.config import PRESETS, get_preset  # noqa: E402
from hum3dil_tf.data import pipeline, records, schema  # noqa: E402
from hum3dil_tf.data.box_noise import FLAG_FORMAT, BoxNoise  # noqa: E402
from hum3dil_tf.data.default_data import DEFAULT_DATA_DIR  # noqa: E402
from hum3dil_tf.json_file import write_json  # noqa: E402
from hum3dil_tf.run import Run, RunError, load_model  # noqa: E402

BASELINE_PRESET = "small"
USER_ERRORS = (FileNotFoundError, schema.DatasetError, RunError, evaluation.EvaluationError,
               atomic_file.FileWriteError)


def make_parser():
    parser = argparse.ArgumentParser(prog="eval.py", description=__doc__)
    parser.add_argument("--split", default="test", choices=schema.SPLITS)
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", type=cli.existing_file, help="a .keras model file")
    source.add_argument("--run", type=cli.existing_folder,
                        help="a run folder (uses RUN/best.keras)")
    parser.add_argument("--data", type=cli.existing_folder, action="append",
                        help=f"dataset folder (default: the run's, else "
                             f"{DEFAULT_DATA_DIR}); given more than once, each is reported "
                             "apart, then all together")
    parser.add_argument("--baseline", action="store_true",
                        help="evaluate the mean training pose placed in each box instead")
    parser.add_argument("--preset", choices=sorted(PRESETS),
                        help=f"with --baseline: the crop size used to decode (default "
                             f"{BASELINE_PRESET}; it does not change the result)")
    parser.add_argument("--labels", choices=evaluation.LABELS, default="annotated",
                        help="score against the annotated labels (default, as WOD) or the "
                             "exact ones that synthetic data keeps beside them (clean)")
    parser.add_argument("--batch-size", type=cli.positive_int, default=32)
    parser.add_argument("--strict", action="store_true",
                        help="stop when a record of the split is damaged or missing")
    parser.add_argument("--out", type=cli.folder_to_write,
                        help="folder for report.md and its figures")
    parser.add_argument("--json", type=cli.file_to_write(),
                        help="write the metrics as one JSON object here")
    parser.add_argument("--predictions", type=cli.file_to_write(".npz"),
                        help="write per-example predictions (.npz) here")
    parser.add_argument("--box-noise", type=_box_noise, metavar=FLAG_FORMAT,
                        help="perturb each box as a 3D detector's: centre std (m, per "
                             "horizontal axis), heading std (degrees), relative size std; "
                             "points and crop re-taken with it, error against the labels")
    parser.add_argument("--box-noise-seed", type=cli.integer_at_least(0), default=0,
                        help="seed of the box noise (with each example's id)")
    parser.add_argument("--box-noise-curve", type=cli.integer_at_least(2), nargs="?",
                        const=box_noise_curve.DEFAULT_LEVELS, metavar="LEVELS",
                        help=f"also MPJPE at LEVELS box-noise levels from none to a typical "
                             f"detector's, one prediction pass each (default "
                             f"{box_noise_curve.DEFAULT_LEVELS}); printed and in report.md")
    add_verbose_flag(parser)
    return parser


def _box_noise(text):
    try:
        return BoxNoise.parse(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def parse_args(parser, argv=None):
    args = parser.parse_args(argv)
    if args.baseline and (args.checkpoint or args.run):
        parser.error("argument --baseline: not allowed with --checkpoint or --run")
    if args.baseline and len(args.data or []) > 1:
        parser.error("argument --baseline: one --data only (the mean pose is its train "
                     "split's)")
    cli.check_distinct_folders(parser, "--data", args.data or [])
    if args.preset and not args.baseline:
        parser.error("argument --preset: only with --baseline (a model has its own config)")
    if args.json and args.predictions and os.path.abspath(args.json) == os.path.abspath(
            args.predictions):
        parser.error("argument --predictions: the same file as --json; expected another")
    if args.box_noise:
        args.box_noise = dataclasses.replace(args.box_noise, seed=args.box_noise_seed)
    return args


def check_outputs(args):
    """FileWriteError naming the flag unless --json, --predictions and --out can be written."""
    for flag, path in (("--json", args.json), ("--predictions", args.predictions)):
        if path:
            atomic_file.check_writable(path, f"argument {flag}:")
    if args.out:
        atomic_file.check_folder_writable(args.out, "argument --out:")


def main(argv=None):
    parser = make_parser()
    args = parse_args(parser, argv)
    try:
        check_outputs(args)
        if args.baseline:
            data_dirs = args.data or [DEFAULT_DATA_DIR]
            splits = dict.fromkeys([args.split, "train"])  # the mean pose is the train split's
            _check_labels(args.labels, data_dirs)
            counts = [records.count_splits(data_dirs[0], splits, args.strict)[args.split]]

            def predict_each(box_noise):
                return [evaluation.mean_pose_baseline(
                    data_dirs[0], args.split, get_preset(args.preset or BASELINE_PRESET),
                    args.batch_size, box_noise, args.labels)]
            titles = [f"mean-pose baseline on {data_dirs[0]}/{args.split}"]
            readers = None  # no gallery: the same pose in every box
        else:
            if args.checkpoint:
                run, checkpoint = None, args.checkpoint
            else:
                run = Run(args.run) if args.run else Run.newest()
                checkpoint = run.best_path
            data_dirs = args.data or (run.data_dirs() if run else [DEFAULT_DATA_DIR])
            _check_labels(args.labels, data_dirs)
            counts = [records.count_splits(data_dir, [args.split], args.strict)[args.split]
                      for data_dir in data_dirs]
            model = load_model(checkpoint)

            def predict_each(box_noise):
                return [evaluation.predict_split(model, data_dir, args.split, args.batch_size,
                                                 box_noise, args.labels)
                        for data_dir in data_dirs]
            titles = [f"{checkpoint} on {data_dir}/{args.split}" for data_dir in data_dirs]
            if len(data_dirs) > 1:
                titles.append(f"{checkpoint} on all of {', '.join(data_dirs)} ({args.split})")
            readers = [report.split_reader(data_dir, args.split, model.config,
                                           args.batch_size, args.box_noise)
                       for data_dir in data_dirs]
        parts = predict_each(args.box_noise)
        predictions = evaluation.concatenate(parts)
        curve = _noise_curve(args, lambda noise: evaluation.concatenate(predict_each(noise)),
                             predictions)
        if args.box_noise:
            titles = [f"{title} with box noise {args.box_noise.text()}" for title in titles]
        blocks = list(zip(pipeline.source_names(data_dirs), data_dirs, titles, counts, parts,
                          readers or [None] * len(parts)))
        if len(parts) > 1:
            blocks.append((None, None, titles[-1], records.total(counts), predictions,
                           report.concatenated_reader(readers, [len(p["id"]) for p in parts])))
        _report(args, blocks, predictions, curve)
    except USER_ERRORS as error:
        cli.exit_with_error(parser, error)


def _check_labels(labels, data_dirs):
    if labels == "clean":
        for data_dir in data_dirs:
            evaluation.check_clean_labels(data_dir)


def _noise_curve(args, predict, predictions):
    """The rows of box_noise_curve.measure (None without --box-noise-curve); the pass made
    already (--box-noise, or none: the same as a zero level) is not made again."""
    if not args.box_noise_curve:
        return None
    levels = box_noise_curve.curve_levels(args.box_noise_curve, args.box_noise_seed)
    done = args.box_noise or BoxNoise(0.0, 0.0, 0.0, args.box_noise_seed)
    return box_noise_curve.measure(predict, levels, known={done: predictions})


def _report(args, blocks, predictions, curve):
    """Prints a block (title, records line, table) for each (source name, data folder, title,
    RecordCount, predictions, split_reader or None) of blocks: one per data folder, then,
    with several, one for them all (name and folder None); the curve after the last.
    --json holds the last block's summary and, with several folders, theirs under "sources"
    ({name: summary with its "data" folder}); --predictions all predictions; --out the last
    block's report.md and, with several folders, each one's in out/<name>/."""
    sources = {}
    for name, folder, title, count, part, examples in blocks:
        summary = dict(evaluation.summarize(part), records=count.as_dict(), labels=args.labels)
        if args.box_noise:
            summary["box_noise"] = dataclasses.asdict(args.box_noise)
        title = f"{title}, {args.labels} labels"
        print(title)
        print(count.summary())
        print(report.format_table(summary))
        if folder is not None and len(blocks) > 1:
            sources[name] = dict(summary, data=folder)
            if args.out:
                path = report.write_report(os.path.join(args.out, name), part, summary,
                                           title, examples)
                print(f"report: {path}")
    if curve:
        summary["box_noise_curve"] = curve
        print(box_noise_curve.format_table(curve))
    if sources:
        summary["sources"] = sources
    if args.json:
        write_json(args.json, summary)
    if args.predictions:
        evaluation.save_predictions(args.predictions, predictions)
    if args.out:
        path = report.write_report(args.out, predictions, summary, title, examples, curve)
        print(f"report: {path}")


if __name__ == "__main__":
    main()
