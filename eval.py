"""Evaluate HUM3DIL: `python eval.py --split test` (default: the newest run's best model)."""

import argparse
import os
import sys

from hum3dil_tf import evaluation, training
from hum3dil_tf.config import get_preset


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", help="a .keras model file")
    source.add_argument("--run", help="a run folder (uses RUN/best.keras)")
    parser.add_argument("--data", help="dataset folder (default: the run's, else "
                                       f"{training.DEFAULT_DATA_DIR})")
    parser.add_argument("--baseline", action="store_true",
                        help="evaluate the mean training pose placed in each box instead")
    parser.add_argument("--preset", default="small", help="with --baseline: the crop size used "
                        "to decode (it does not change the result)")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--out", help="folder for report.md and its figures")
    parser.add_argument("--json", help="write the metrics as one JSON object here")
    parser.add_argument("--predictions", help="write per-example predictions (.npz) here")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.baseline:
        return _baseline(args)
    try:
        run = args.run or (None if args.checkpoint else training.newest_run())
        checkpoint = args.checkpoint or os.path.join(run, "best.keras")
        data_dir = args.data or (run and evaluation.dataset_of_run(run)) \
            or training.DEFAULT_DATA_DIR
        evaluation.check_dataset(data_dir)
        model = evaluation.load_checkpoint(checkpoint)
        predictions = evaluation.predict_split(model, data_dir, args.split, args.batch_size)
    except (evaluation.EvaluationError, FileNotFoundError) as error:
        sys.exit(f"eval.py: {error}")
    _report(args, predictions, f"{checkpoint} on {data_dir}/{args.split}")


def _baseline(args):
    data_dir = args.data or training.DEFAULT_DATA_DIR
    try:
        evaluation.check_dataset(data_dir)
        predictions = evaluation.mean_pose_baseline(data_dir, args.split,
                                                    get_preset(args.preset), args.batch_size)
    except evaluation.EvaluationError as error:
        sys.exit(f"eval.py: {error}")
    _report(args, predictions, f"mean-pose baseline on {data_dir}/{args.split}", gallery=False)


def _report(args, predictions, title, gallery=True):
    summary = evaluation.summarize(predictions)
    print(title)
    print(evaluation.format_table(summary))
    if args.json:
        evaluation.write_json(args.json, summary)
    if args.predictions:
        evaluation.save_predictions(args.predictions, predictions)
    if args.out:
        report = evaluation.write_report(args.out, predictions, summary, title, gallery)
        print(f"report: {report}")


if __name__ == "__main__":
    main()
