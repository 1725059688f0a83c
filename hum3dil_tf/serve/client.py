"""Send dataset examples to a model served by TF Serving and print the MPJPE of its answers.

  python -m hum3dil_tf.serve.client --url http://localhost:8501/v1/models/hum3dil:predict \
      --data data/synthetic --n 4

Each example is one request in TF Serving's REST row format
({"signature_name": "serving_default", "instances": [{input name: value, ...}]}); crops differ
in size, so examples are not batched together. `--npz PATH` writes the inputs of the examples
instead, for `saved_model_cli run --inputs` (docs/serving.md). Building requests
(`build_request`) and reading answers (`parse_response`) are kept apart from sending (`post`).
A server that cannot be reached, does not answer within `--timeout-s`, refuses a request or
answers something else than TF Serving's JSON ends the client with a one-line error (status 1).
"""

from hum3dil_tf.quiet import add_verbose_flag, quiet_start

quiet_start(__name__)

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import urllib.error  # noqa: E402
import urllib.request  # noqa: E402

import numpy as np  # noqa: E402

from hum3dil_tf import keypoints, metrics  # noqa: E402
from hum3dil_tf.keypoints import NUM_JOINTS  # noqa: E402
from hum3dil_tf.serve import signature  # noqa: E402
from hum3dil_tf.serve.rows import inputs_from_example, read_examples, stack_rows  # noqa: E402


def build_request(rows):
    """TF Serving REST request (a JSON-ready dict) for serving rows (hum3dil_tf.serve.rows)."""
    batch = stack_rows(rows)
    instances = [{name: values[i].tolist() for name, values in batch.items()}
                 for i in range(len(rows))]
    return {"signature_name": signature.SIGNATURE_NAME, "instances": instances}


def parse_response(response):
    """{output name: array [B, ...] of its hum3dil_tf.serve.signature.OUTPUT_SPECS dtype} from
    TF Serving's row-format answer; RuntimeError for an error or an answer without them."""
    if isinstance(response, dict) and "error" in response:
        raise RuntimeError(f"TF Serving: {response['error']}")
    try:
        return {name: np.asarray([row[name] for row in response["predictions"]],
                                 spec.dtype.as_numpy_dtype)
                for name, spec in signature.OUTPUT_SPECS.items()}
    except (KeyError, TypeError) as error:
        raise RuntimeError(f"TF Serving: expected predictions with "
                           f"{list(signature.OUTPUT_NAMES)}, got {json.dumps(response)[:200]}") \
            from error


def post(url, request, timeout_s=60.0):
    """POSTs request as JSON to url; returns the decoded JSON answer. An HTTP error, no answer
    within timeout_s or an answer that is not JSON raises RuntimeError saying which."""
    data = json.dumps(request).encode()
    http_request = urllib.request.Request(url, data=data,
                                          headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(http_request, timeout=timeout_s) as answer:
            body = answer.read()
    except urllib.error.HTTPError as error:
        raise RuntimeError(f"{url}: HTTP {error.code}: {error.read().decode()}") from error
    except urllib.error.URLError as error:
        if isinstance(error.reason, TimeoutError):
            raise RuntimeError(f"{url}: no answer within {timeout_s:g} s") from error
        raise RuntimeError(f"{url}: cannot connect ({error.reason}); is TF Serving running?") \
            from error
    except TimeoutError as error:  # while reading the answer
        raise RuntimeError(f"{url}: no answer within {timeout_s:g} s") from error
    try:
        return json.loads(body)
    except ValueError as error:
        raise RuntimeError(f"{url}: the answer is not JSON ({error}): "
                           f"{body[:200].decode(errors='replace')!r}") from error


def mpjpe(examples, predictions):
    """{mpjpe_3d_cm, num_joints_3d, mpjpe_2d_px, num_joints_2d} of predictions
    ({output name: [N, ...]}) against the labels of the parsed examples; 2D compares the 13
    joints both orders share (keypoints.SHARED_2D_3D). None where nothing is labelled."""
    def labels(name, *shape):
        return np.stack([np.reshape(example[name], (NUM_JOINTS, *shape))
                         for example in examples])

    shared = list(keypoints.SHARED_2D_3D)
    error_3d_m, count_3d = metrics.mpjpe(
        predictions["keypoints_3d"], labels("keypoints/3d", 3),
        labels("keypoints/3d_visibility"))
    error_2d_px, count_2d = metrics.mpjpe(
        predictions["keypoints_2d"][:, shared], labels("keypoints/2d", 2)[:, shared],
        labels("keypoints/2d_visibility")[:, shared])
    return {"mpjpe_3d_cm": None if error_3d_m is None else metrics.CM_PER_M * error_3d_m,
            "num_joints_3d": count_3d, "mpjpe_2d_px": error_2d_px, "num_joints_2d": count_2d}


def saved_model_cli_inputs(npz_path):
    """The --inputs argument of `saved_model_cli run` that feeds every input from npz_path."""
    return ";".join(f"{name}={npz_path}[{name}]" for name in signature.INPUT_SPECS)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--url", help="e.g. http://localhost:8501/v1/models/hum3dil:predict")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--split", default="test", help="split to read (default: %(default)s)")
    parser.add_argument("--n", type=int, default=4, help="number of examples (default: 4)")
    parser.add_argument("--timeout-s", type=float, default=60.0, help="per request")
    parser.add_argument("--npz", help="write the examples' inputs (one batch) to this .npz "
                                      "for saved_model_cli instead of sending them")
    add_verbose_flag(parser)
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n: expected at least 1 example, got {args.n}")
    if args.timeout_s <= 0:
        parser.error(f"--timeout-s: expected > 0 s, got {args.timeout_s:g}")
    examples = read_examples(args.data, args.split, args.n)
    rows = [inputs_from_example(example) for example in examples]
    if args.npz:
        np.savez(args.npz, **stack_rows(rows))
        print(f"wrote {args.npz}; feed it to a SavedModel with\n  saved_model_cli run --dir "
              f"saved_models/hum3dil/VERSION --tag_set serve --signature_def "
              f"{signature.SIGNATURE_NAME} --inputs '{saved_model_cli_inputs(args.npz)}'")
        return
    if not args.url:
        parser.error("--url is required unless --npz is given")
    try:
        answers = [parse_response(post(args.url, build_request([row]), args.timeout_s))
                   for row in rows]
    except RuntimeError as error:
        sys.exit(f"{parser.prog}: error: {error}")
    predictions = {name: np.concatenate([answer[name] for answer in answers])
                   for name in signature.OUTPUT_NAMES}
    print(json.dumps({"examples": len(rows), **mpjpe(examples, predictions)}, indent=1))


if __name__ == "__main__":
    main()
