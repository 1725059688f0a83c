"""Training on several dataset folders: the exact 3D share of every batch whatever the
sources, each source's share of a kind by its size or by --data-weights, the single-source
batches unchanged, the run folder's list of folders (recorded, compared on resume, read from
runs of one folder), validation and eval.py per source, and the flags that are refused."""

import dataclasses
import hashlib
import json
import math
import os

import numpy as np
import pytest
import tensorflow as tf

import eval as eval_cli
import train as train_cli
from conftest import steps_run_eagerly, tiny_model_config
from hum3dil_tf import export, model_card, training
from hum3dil_tf.config import DataConfig, ModelConfig, TrainConfig
from hum3dil_tf.data import batching, pipeline, schema
from hum3dil_tf.run import Run, RunError
from test_pipeline import has_3d_labels, make_split

CONFIG = ModelConfig(crop_height_px=16, crop_width_px=8, max_points=16)
BATCH, NUM_3D = 8, 3  # frac_3d 0.375
GLOBAL_SEED = 20261225  # TensorFlow's global seed for the fingerprints


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """{name: (folder, box keys of its train examples)}: "mixed" 6 3D-labelled and 10 2D-only
    examples, "flat" 30 2D-only, "deep" 12 3D-labelled."""
    made = {}
    for seed, (name, num_3d, num_2d) in enumerate(
            (("mixed", 6, 10), ("flat", 0, 30), ("deep", 12, 0))):
        root = tmp_path_factory.mktemp(name)
        shards = make_split(root, "train", num_3d=num_3d, num_2d=num_2d, seed=10 + seed)
        schema.write_dataset_info(str(root), {"source": "test", "counts": {
            "train": {"examples": num_3d + num_2d}}})
        made[name] = (str(root), {box_key(v["box/3d"]) for shard in shards for v in shard})
    return made


def box_key(box):
    return tuple(np.asarray(box, np.float32).round(3).tolist())


def source_of(boxes, sources):
    """The name of the source of each box of a batch."""
    return [next(name for name, (_, keys) in sources.items() if box_key(box) in keys)
            for box in boxes]


def drawn(dataset, sources, count):
    """({name: draws into the 3D part}, {name: draws into the 2D part}) over count batches,
    each batch checked to hold exactly NUM_3D 3D-labelled examples in their slots."""
    parts = ({}, {})
    for x, y in dataset.take(count).as_numpy_iterator():
        labelled = has_3d_labels(y)
        np.testing.assert_array_equal(np.flatnonzero(labelled),
                                      np.arange(NUM_3D) * BATCH // NUM_3D)
        for name, is_3d in zip(source_of(x["box_3d"], sources), labelled):
            part = parts[0 if is_3d else 1]
            part[name] = part.get(name, 0) + 1
    return parts


def assert_shares(counts, expected):
    """counts {name: draws} against the shares expected {name: p}: within 4.5 standard
    deviations of a multinomial's counts (sqrt(n p (1 - p)))."""
    total = sum(counts.values())
    assert set(counts) == {name for name, share in expected.items() if share > 0}
    for name, share in expected.items():
        spread = 4.5 * math.sqrt(total * share * (1 - share))
        assert abs(counts.get(name, 0) - total * share) <= spread, (name, counts, expected)


def folders(sources, *names):
    return [sources[name][0] for name in names]


# ---------------------------------------------------------------------------------------
# the pipeline

def test_one_source_gives_the_batches_it_gave_before(sources):
    """Fingerprints of the first batches of one folder (its examples' boxes and points, in
    order, as bytes) as the pipeline gave them before several folders could be mixed."""
    root = sources["mixed"][0]
    expected = {  # from the pipeline before several sources (5da12d8), the same data and seeds
        "plain": "400336f149587eb2ebb8404e43aedfdd9888599080072d0bd05cb8b34808087b",
        "buckets": "ddcbda4aa48fe8715c7536cf58421a45f7765d9dac12f25509b850789438d846",
        "cache": "d7d5272ea2b7e8346b7484fce1ab645e6b532fa03af9245acce0c21098531fee",
    }
    assert single_source_fingerprints(root) == expected
    tf.random.set_seed(GLOBAL_SEED)
    as_list = pipeline.train_dataset([root], "train", CONFIG, BATCH, frac_3d=0.375, seed=5)
    assert fingerprint(as_list) == expected["plain"]


def single_source_fingerprints(root):
    """{setting: fingerprint} of one folder's training batches in three settings, each made
    after TensorFlow's global seed is set to GLOBAL_SEED (the pipeline's seeded ops draw from
    it and their own seed: a test that ran before in the process must not change them)."""
    options = {"plain": {}, "buckets": {"point_buckets": 4},
               "cache": {"cache": batching.ExampleCache()}}
    fingerprints = {}
    for name, kwargs in options.items():
        tf.random.set_seed(GLOBAL_SEED)
        fingerprints[name] = fingerprint(pipeline.train_dataset(
            root, "train", CONFIG, BATCH, frac_3d=0.375, seed=5, **kwargs))
    return fingerprints


def fingerprint(dataset, count=2 * batching.BUCKET_WINDOW_BATCHES):
    digest = hashlib.sha256()
    for x, y in dataset.take(count).as_numpy_iterator():
        for value in (x["box_3d"], x["points_vehicle"], x["points_mask"],
                      y["keypoints_3d_visibility"]):
            digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


@pytest.mark.parametrize("buckets", [0, 4])
def test_shares_follow_the_sources_sizes_and_every_batch_keeps_its_3d_share(sources, buckets):
    roots = folders(sources, "mixed", "flat", "deep")
    dataset = pipeline.train_dataset(roots, "train", CONFIG, BATCH, frac_3d=NUM_3D / BATCH,
                                     point_buckets=buckets, seed=1)
    three_d, two_d = drawn(dataset, sources, 250)
    # 3D: mixed 6 and deep 12 examples; 2D: mixed 10 and flat 30 (flat has no 3D, deep no 2D).
    assert_shares(three_d, {"mixed": 6 / 18, "deep": 12 / 18, "flat": 0})
    assert_shares(two_d, {"mixed": 10 / 40, "flat": 30 / 40, "deep": 0})


def test_weights_set_the_shares_and_a_source_without_a_kind_is_dropped_from_it(sources):
    roots = folders(sources, "mixed", "flat", "deep")
    dataset = pipeline.train_dataset(roots, "train", CONFIG, BATCH, frac_3d=NUM_3D / BATCH,
                                     seed=2, data_weights=(0.2, 0.5, 0.3))
    three_d, two_d = drawn(dataset, sources, 250)
    assert_shares(three_d, {"mixed": 0.2 / 0.5, "deep": 0.3 / 0.5, "flat": 0})
    assert_shares(two_d, {"mixed": 0.2 / 0.7, "flat": 0.5 / 0.7, "deep": 0})


def test_several_sources_with_the_cache_decode_each_once(sources):
    roots = folders(sources, "mixed", "flat")
    cache = batching.ExampleCache()
    first = pipeline.train_dataset(roots, "train", CONFIG, BATCH, frac_3d=NUM_3D / BATCH,
                                   point_buckets=4, seed=3, cache=cache)
    three_d, two_d = drawn(first, sources, 150)
    assert cache.count == 6 + 10 + 30 and len(cache._streams) == 3  # flat has no 3D stream
    assert three_d == {"mixed": 150 * NUM_3D}
    assert_shares(two_d, {"mixed": 10 / 40, "flat": 30 / 40})
    again, once_more = (pipeline.train_dataset(
        roots, "train", CONFIG, BATCH, frac_3d=NUM_3D / BATCH, point_buckets=4, seed=3,
        cache=cache) for _ in range(2))
    assert fingerprint(again, 4) == fingerprint(once_more, 4) and cache.count == 46
    sizes = batching.point_bucket_sizes(CONFIG.max_points, 4)
    assert all(x["points_vehicle"].shape[1] in sizes
               for x, _ in again.take(8).as_numpy_iterator())


def test_the_same_seed_gives_the_same_batches_from_several_sources(sources):
    roots = folders(sources, "mixed", "flat", "deep")

    def batches(seed):
        return fingerprint(pipeline.train_dataset(roots, "train", CONFIG, BATCH,
                                                  frac_3d=NUM_3D / BATCH, seed=seed), 4)

    assert batches(4) == batches(4) != batches(5)


def test_a_kind_that_no_source_holds_raises_naming_them(sources):
    roots = folders(sources, "flat", "deep")
    (x, y), = pipeline.train_dataset(roots, "train", CONFIG, BATCH, frac_3d=NUM_3D / BATCH,
                                     seed=0).take(1).as_numpy_iterator()
    assert set(source_of(x["box_3d"], sources)) == {"flat", "deep"}
    two_d_only = folders(sources, "flat", "flat")
    with pytest.raises(tf.errors.InvalidArgumentError,
                       match=f"none of {two_d_only[0]}/train, .* has no usable 3D-labelled"):
        next(iter(pipeline.train_dataset(two_d_only, "train", CONFIG, BATCH,
                                         frac_3d=NUM_3D / BATCH)))


def test_source_weights_renormalise_over_the_sources_with_examples():
    assert batching.source_weights([6, 0, 12]) == [1 / 3, 0.0, 2 / 3]
    assert batching.source_weights([6, 0, 12], (0.2, 0.5, 0.3)) == pytest.approx(
        [0.4, 0.0, 0.6])
    assert batching.source_weights([0, 0]) == [0.0, 0.0]
    assert batching.source_weights([5, 3], (0.0, 1.0)) == [0.0, 1.0]
    assert batching.source_weights([5, 0], (0.0, 1.0)) == [0.0, 0.0]


def test_source_names_are_the_folders_names_made_unique():
    assert pipeline.source_names(["/d/own-frames", "/d/synthetic"]) == [
        "own_frames", "synthetic"]
    assert pipeline.source_names(["/a/data", "/b/data"]) == ["a_data", "b_data"]
    assert pipeline.source_names(["/a/x-y", "/a/x_y"]) == ["a_x_y_1", "a_x_y_2"]


# ---------------------------------------------------------------------------------------
# training and the run folder

TRAIN = dict(batch_size=4, epochs=1, steps_per_epoch=2, learning_rate=1e-3, seed=2)


@pytest.fixture(scope="session")
def two_d_data(tmp_path_factory):
    """A second tiny synthetic dataset whose train split holds 2D labels only (its val and
    test splits both kinds)."""
    from hum3dil_tf.data.synthetic.generator import SyntheticConfig, generate_dataset

    root = tmp_path_factory.mktemp("two_d") / "own-frames"
    config = dataclasses.replace(SyntheticConfig(), train_mix=(1, 0, 0), val_frac=0.17,
                                 test_frac=0.17)
    generate_dataset(str(root), 24, seed=11, workers=1, config=config, progress=False)
    return str(root)


@pytest.fixture(scope="module")
def mixed_run(synthetic_data, two_d_data, tmp_path_factory):
    """A run of two steps on both folders started from a file's weights (--init-from):
    (run folder, history rows, the file)."""
    from hum3dil_tf.model import build_model

    start = str(tmp_path_factory.mktemp("init") / "start.keras")
    build_model(tiny_model_config()).save(start)
    run = str(tmp_path_factory.mktemp("mixed_run") / "run")
    with steps_run_eagerly():
        rows = training.train(tiny_model_config(), TrainConfig(**TRAIN),
                              [two_d_data, synthetic_data], run,
                              data_config=DataConfig(data_weights=(0.5, 0.5)), verbose=0,
                              init_from=start)
    return run, rows, start


def test_a_run_records_its_folders_and_validates_each(mixed_run, synthetic_data, two_d_data):
    run, (row,), _ = mixed_run
    config = Run(run).read_config()
    assert config["data"] == [os.path.abspath(two_d_data), os.path.abspath(synthetic_data)]
    assert config["data_config"]["data_weights"] == [0.5, 0.5]
    names = pipeline.source_names([two_d_data, synthetic_data])
    assert names[0] == "own_frames"
    for name in ["", *(f"{n}_" for n in names)]:
        assert math.isfinite(row[f"val_{name}mpjpe_3d_cm"])
        assert f"val_{name}loss_2d" in row
    header = open(os.path.join(run, "history.csv")).readline().strip().split(",")
    assert f"val_{names[0]}_mpjpe_3d_cm" in header and "val_mpjpe_3d_cm" in header
    # The mix is the two val splits together: its MPJPE lies between theirs.
    apart = sorted(row[f"val_{n}_mpjpe_3d_cm"] for n in names)
    assert apart[0] - 1e-3 <= row["val_mpjpe_3d_cm"] <= apart[1] + 1e-3
    train_counts = [count for count, _ in training.check_data(
        [two_d_data, synthetic_data], 4, DataConfig())]
    assert row["train_records_read"] == sum(count.read for count in train_counts)


def test_resume_refuses_other_folders_or_weights(mixed_run, synthetic_data, two_d_data):
    run, _, _ = mixed_run
    config_json = open(os.path.join(run, "config.json")).read()
    for data, weights, named in (
            ([synthetic_data, two_d_data], (0.5, 0.5), "data (--data)"),
            ([two_d_data], (), "data (--data)"),
            ([two_d_data, synthetic_data], (0.7, 0.3), "data_config.data_weights [0.7, 0.3] "
                                                      "(the run's: [0.5, 0.5])")):
        with pytest.raises(RunError, match="differ from its config.json") as error:
            training.train(tiny_model_config(), TrainConfig(**TRAIN), data, run,
                           data_config=DataConfig(data_weights=weights), resume=True,
                           verbose=0)
        assert named in str(error.value)
    assert open(os.path.join(run, "config.json")).read() == config_json


def test_a_run_folder_of_one_data_folder_written_before_still_reads(tmp_path):
    run = Run(str(tmp_path / "run"))
    config = Run.config(tiny_model_config(), TrainConfig(**TRAIN), DataConfig(), "data",
                        "default")
    assert config["data"] == [os.path.abspath("data")]
    older = dict(config, data=os.path.abspath("data"),
                 data_config={k: v for k, v in config["data_config"].items()
                              if k != "data_weights"})
    run.write_config(older)
    assert run.read_config() == config and run.data_dirs() == [os.path.abspath("data")]
    run.check_resume(config)
    with pytest.raises(RunError, match="data \\(--data\\)"):
        run.check_resume(Run.config(tiny_model_config(), TrainConfig(**TRAIN), DataConfig(),
                                    ["data", "other"], "default"))


def test_check_data_names_the_kind_that_no_source_gives(synthetic_data, two_d_data):
    with pytest.raises(schema.DatasetError, match=f"{two_d_data}/train: no readable "
                                                  "3D-labelled example, but frac_3d 0.25"):
        training.check_data([two_d_data], 4, DataConfig())
    with pytest.raises(schema.DatasetError,
                       match="the 3D-labelled examples are all in folders of weight 0 "
                             r"\(data_weights 1.0,0.0\)"):
        training.check_data([two_d_data, synthetic_data], 4, DataConfig(data_weights=(1.0, 0.0)))
    with pytest.raises(ValueError, match=r"data_weights: expected one weight per data folder "
                                         r"\(2\), got 3"):
        training.train(tiny_model_config(), TrainConfig(**TRAIN), [two_d_data, synthetic_data],
                       "unused", data_config=DataConfig(data_weights=(1, 1, 1)))


def test_eval_prints_a_block_per_source_and_all_together(mixed_run, synthetic_data,
                                                         two_d_data, tmp_path, capsys):
    run, _, _ = mixed_run
    metrics = tmp_path / "metrics.json"
    eval_cli.main(["--run", run, "--split", "val", "--json", str(metrics),
                   "--out", str(tmp_path / "report")])
    out = capsys.readouterr().out
    names = pipeline.source_names([two_d_data, synthetic_data])
    for folder in ("", *names):
        assert (tmp_path / "report" / folder / "report.md").is_file()
    titles = [line for line in out.splitlines() if " on " in line and "labels" in line]
    assert titles == [f"{run}/best.keras on {two_d_data}/val, annotated labels",
                      f"{run}/best.keras on {synthetic_data}/val, annotated labels",
                      f"{run}/best.keras on all of {two_d_data}, {synthetic_data} (val), "
                      "annotated labels"]
    assert out.count("MPJPE 3D") == 3
    summary = json.loads(metrics.read_text())
    assert list(summary["sources"]) == names
    counts = [summary["sources"][name]["num_examples"] for name in names]
    assert summary["num_examples"] == sum(counts) == summary["records"]["read"]
    assert summary["sources"][names[1]]["data"] == os.path.abspath(synthetic_data)
    # Each source's block is what eval.py reports on that folder alone.
    alone = tmp_path / "alone.json"
    eval_cli.main(["--run", run, "--split", "val", "--data", synthetic_data,
                   "--json", str(alone)])
    single = json.loads(alone.read_text())
    assert "sources" not in single
    assert single == {k: v for k, v in summary["sources"][names[1]].items() if k != "data"}


def test_export_and_the_model_card_name_the_sources(mixed_run, synthetic_data, two_d_data,
                                                    tmp_path):
    run, _, _ = mixed_run
    report = export.export(run=run, export_root=str(tmp_path / "models"))
    assert report["trained_on"] == [os.path.abspath(two_d_data), os.path.abspath(synthetic_data)]
    with open(os.path.join(os.path.dirname(__file__), "..", "saved_models",
                           "hum3dil-synthetic", "metrics.json"), encoding="utf-8") as f:
        record = json.load(f)
    provenance = record["provenance"]
    provenance.update(data=["OWN", provenance["data"]], data_counts=[
        {"train": {"examples": 40, "with_3d": 0, "with_2d": 40, "cyclists": 4}},
        provenance["data_counts"]])
    card = model_card.render(record)
    assert "1. data, 2 folders: `OWN` (examples: train 40 (0 with 3D labels" in card
    assert "pedestrians and cyclists (4 of 16,040 training examples cyclists)" in card


# ---------------------------------------------------------------------------------------
# flags

@pytest.mark.parametrize("flags, message", [
    (["--data-weights", "1,-1"], "argument --data-weights: data_weights: expected finite "
                                 "numbers >= 0, not all 0, got 1.0,-1.0"),
    (["--data-weights", "nan,1"], "argument --data-weights: data_weights: expected finite"),
    (["--data-weights", "0,0"], "argument --data-weights: data_weights: expected finite"),
    (["--data-weights", "a,1"], "argument --data-weights: expected float values separated by "
                                "commas, got 'a,1'"),
    (["--data-weights", "1,1,1"], "argument --data-weights: data_weights: expected one weight "
                                  "per data folder (2), got 3"),
    (["--data-weights", "1"], "argument --data-weights: data_weights: expected one weight per "
                              "data folder (2), got 1"),
    (["--data", "SYNTHETIC/"], "argument --data: SYNTHETIC/ is given twice (as SYNTHETIC); "
                               "give each folder once"),
])
def test_train_cli_names_a_bad_weight_or_a_folder_given_twice(flags, message, synthetic_data,
                                                              two_d_data, capsys):
    flags = [flag.replace("SYNTHETIC", synthetic_data) for flag in flags]
    with pytest.raises(SystemExit) as done:
        train_cli.parse_args(train_cli.make_parser(),
                             ["--data", two_d_data, "--data", synthetic_data, *flags])
    assert done.value.code == 2
    assert message.replace("SYNTHETIC", synthetic_data) in capsys.readouterr().err.splitlines()[-1]


def test_train_cli_takes_several_folders_and_their_weights(synthetic_data, two_d_data):
    args, _, _, data_config = train_cli.parse_args(train_cli.make_parser(), [
        "--data", two_d_data, "--data", synthetic_data, "--data-weights", "0.7,0.3"])
    assert args.data == [two_d_data, synthetic_data]
    assert data_config.data_weights == (0.7, 0.3)
    args, _, _, data_config = train_cli.parse_args(train_cli.make_parser(), [])
    assert args.data is None and data_config == DataConfig()


def test_eval_cli_refuses_a_folder_twice_and_a_baseline_of_several(synthetic_data, capsys):
    for flags, message in (
            (["--data", synthetic_data, "--data", synthetic_data],
             f"argument --data: {synthetic_data} is given twice"),
            (["--baseline", "--data", synthetic_data, "--data", os.path.dirname(synthetic_data)],
             "argument --baseline: one --data only")):
        with pytest.raises(SystemExit) as done:
            eval_cli.main(flags)
        assert done.value.code == 2
        assert message in capsys.readouterr().err.splitlines()[-1]
