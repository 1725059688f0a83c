"""Send dataset examples to a model served by TF Serving and print the MPJPE of its answers.

  python -m hum3dil_tf.serve.client --url http://localhost:8501/v1/models/hum3dil:predict \
      --data data/synthetic --n 4

Each example is one request in TF Serving's REST row format
({"signature_name": "serving_default", "instances": [{input name: value, ...}]}); crops differ
in size, so examples are not batched together. `--npz PATH` writes the inputs of the examples
instead, for `saved_model_cli run --inputs` (docs/serving.md). Building requests
(`build_request`) and reading answers (`parse_response`) are kept apart from sending (`post`).
"""

import argparse
import json
import urllib.error
import urllib.request

import numpy as np

from hum3dil_tf import keypoints, metrics, serve

CM_PER_M = 100.0


def build_request(rows):
    """TF Serving REST request (a JSON-ready dict) for serving rows (hum3dil_tf.serve rows)."""
    batch = serve.stack_rows(rows)
    instances = [{name: values[i].tolist() for name, values in batch.items()}
                 for i in range(len(rows))]
    return {"signature_name": serve.SIGNATURE_NAME, "instances": instances}


def parse_response(response):
    """{output name: float32 array [B, ...]} from TF Serving's row-format answer."""
    if "error" in response:
        raise RuntimeError(f"TF Serving: {response['error']}")
    predictions = response["predictions"]
    return {name: np.asarray([row[name] for row in predictions], np.float32)
            for name in serve.OUTPUT_NAMES}


def post(url, request, timeout_s=60.0):
    """POSTs request as JSON to url; returns the decoded JSON answer. An HTTP error raises
    RuntimeError with TF Serving's message."""
    data = json.dumps(request).encode()
    http_request = urllib.request.Request(url, data=data,
                                          headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(http_request, timeout=timeout_s) as answer:
            return json.load(answer)
    except urllib.error.HTTPError as error:
        raise RuntimeError(f"{url}: HTTP {error.code}: {error.read().decode()}") from error
    except urllib.error.URLError as error:
        raise RuntimeError(f"{url}: cannot connect ({error.reason}); is TF Serving running?") \
            from error


def mpjpe(examples, predictions):
    """{mpjpe_3d_cm, num_joints_3d, mpjpe_2d_px, num_joints_2d} of predictions
    ({output name: [N, ...]}) against the labels of the parsed examples; 2D compares the 13
    joints both orders share (keypoints.SHARED_2D_3D). None where nothing is labelled."""
    def labels(name, shape):
        return np.stack([np.reshape(example[name], shape) for example in examples])

    shared = list(keypoints.SHARED_2D_3D)
    error_3d_m, count_3d = metrics.mpjpe(
        predictions["keypoints_3d"], labels("keypoints/3d", (14, 3)),
        labels("keypoints/3d_visibility", (14,)))
    error_2d_px, count_2d = metrics.mpjpe(
        predictions["keypoints_2d"][:, shared], labels("keypoints/2d", (14, 2))[:, shared],
        labels("keypoints/2d_visibility", (14,))[:, shared])
    return {"mpjpe_3d_cm": None if error_3d_m is None else CM_PER_M * error_3d_m,
            "num_joints_3d": count_3d, "mpjpe_2d_px": error_2d_px, "num_joints_2d": count_2d}


def saved_model_cli_inputs(npz_path):
    """The --inputs argument of `saved_model_cli run` that feeds every input from npz_path."""
    return ";".join(f"{name}={npz_path}[{name}]" for name in serve.INPUT_SPECS)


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
    args = parser.parse_args(argv)
    examples = serve.read_examples(args.data, args.split, args.n)
    rows = [serve.inputs_from_example(example) for example in examples]
    if args.npz:
        np.savez(args.npz, **serve.stack_rows(rows))
        print(f"wrote {args.npz}; feed it to a SavedModel with\n  saved_model_cli run --dir "
              f"saved_models/hum3dil/VERSION --tag_set serve --signature_def "
              f"{serve.SIGNATURE_NAME} --inputs '{saved_model_cli_inputs(args.npz)}'")
        return
    if not args.url:
        parser.error("--url is required unless --npz is given")
    answers = [parse_response(post(args.url, build_request([row]), args.timeout_s))
               for row in rows]
    predictions = {name: np.concatenate([answer[name] for answer in answers])
                   for name in serve.OUTPUT_NAMES}
    print(json.dumps({"examples": len(rows), **mpjpe(examples, predictions)}, indent=1))


if __name__ == "__main__":
    main()
