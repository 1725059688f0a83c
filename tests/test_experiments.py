"""python -m hum3dil_tf.experiments: ablation table, λ x 3D-fraction sweep, heatmap."""

import json
import os

import matplotlib.image
import numpy as np
import pytest

from conftest import tiny_model_config
from hum3dil_tf import config as configs
from hum3dil_tf.experiments import __main__ as cli
from hum3dil_tf.experiments import sweep

BUDGET = ["--preset", "tiny", "--steps", "2", "--batch-size", "4", "--lr", "1e-3"]


@pytest.fixture
def tiny_preset(monkeypatch):
    monkeypatch.setitem(configs.PRESETS, "tiny", tiny_model_config())


def _table_rows(md_path):
    """The first cell of each body row of the Markdown tables in md_path."""
    with open(md_path) as f:
        lines = [line for line in f if line.startswith("| ")]
    return [line.split("|")[1].strip() for line in lines]


def test_ablations_cli_writes_the_chosen_variants_beside_the_paper(synthetic_data, tmp_path,
                                                                   tiny_preset):
    out, runs = str(tmp_path / "out"), str(tmp_path / "runs")
    argv = ["ablations", *BUDGET, "--data", synthetic_data, "--variants", "full,no_rgb",
            "--out", out, "--runs", runs]
    cli.main(argv)

    rows = _table_rows(os.path.join(out, "ablations.md"))
    assert rows == ["variant", "w/o RGB", "full", "mean training pose (reference)"]  # Table 3 order
    with open(os.path.join(out, "ablations.md")) as f:
        text = f.read()
    assert "| w/o RGB | 8.06 | 11.41 |" in text and "| full | 6.72 | 8.33 |" in text
    with open(os.path.join(out, "ablations.json")) as f:
        results = json.load(f)
    no_rgb, full = results["rows"]
    assert [no_rgb["variant"], full["variant"]] == ["no_rgb", "full"]
    assert no_rgb["model"]["use_rgb"] is False and full["model"]["use_rgb"] is True
    assert no_rgb["params"] < full["params"]  # the U-Net's first convolution loses 3 channels
    for row in results["rows"]:
        assert row["train"]["epochs"] * row["train"]["steps_per_epoch"] == 2
        assert row["train"]["learning_rate"] == 1e-3 and row["train"]["batch_size"] == 4
        for split in ("val", "test"):
            assert row[split]["num_examples"] > 0
            assert np.isfinite(row[split]["mpjpe_3d_cm"]) and np.isfinite(row[split]["mpjpe_2d_px"])
        assert os.path.exists(os.path.join(runs, row["variant"], "checkpoints", "epoch-001.keras"))
    assert results["mean_pose"]["val"]["mpjpe_3d_cm"] > 0

    # A finished experiment is read back, not trained again; another budget is refused.
    checkpoint = os.path.join(runs, "full", "checkpoints", "epoch-001.keras")
    written = os.path.getmtime(checkpoint)
    cli.main(argv[:1] + ["--variants", "full"] + argv[1:])
    assert os.path.getmtime(checkpoint) == written
    with pytest.raises(SystemExit, match="other configs"):
        cli.main(argv + ["--seed", "1"])


def test_sweep_cli_writes_the_grid_table_and_heatmap(synthetic_data, tmp_path, tiny_preset):
    out = str(tmp_path / "out")
    cli.main(["sweep", *BUDGET, "--data", synthetic_data, "--lambdas", "0", "0.1",
              "--fracs-3d", "0.5", "--out", out, "--runs", str(tmp_path / "runs")])

    with open(os.path.join(out, "sweep.json")) as f:
        results = json.load(f)
    assert results["lambdas"] == [0.0, 0.1] and results["fracs_3d"] == [0.5]
    assert [[(c["train"]["lambda_2d"], c["train"]["frac_3d"]) for c in row]
            for row in results["cells"]] == [[(0.0, 0.5)], [(0.1, 0.5)]]
    rows = _table_rows(os.path.join(out, "sweep.md"))
    assert rows == ["λ \\ 3D fraction", "0", "0.1", "λ", "0", "0.1"]  # the surface, then all
    image = matplotlib.image.imread(os.path.join(out, "sweep.png"))
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_heatmap_checks_shapes_and_leaves_missing_cells_blank(tmp_path):
    grid = np.array([[3.0, np.nan, 2.0], [1.0, 4.0, 5.0]])
    path = sweep.error_heatmaps(str(tmp_path / "a" / "map.png"), [0, 0.1], [0.1, 0.25, 0.5],
                                {"3D": grid})
    assert matplotlib.image.imread(path).shape[1] > 100
    with pytest.raises(ValueError, match=r"panels\['3D'\]: expected shape \[3, 2\]"):
        sweep.error_heatmaps(str(tmp_path / "b.png"), [0, 0.1, 1], [0.1, 0.5], {"3D": grid})


@pytest.mark.parametrize("argv, message", [
    (["ablations", "--steps", "3", "--epochs", "2"], "multiple of --epochs"),
    (["ablations", "--variants", "full,bogus"], "comma-separated subset"),
    (["ablations", "--steps", "2", "--minutes-per-variant", "1"], "not allowed with"),
    (["sweep", "--fracs-3d", "1.5"], "fraction in"),
    (["sweep", "--lambdas", "-1"], ">= 0"),
])
def test_bad_arguments_name_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit):
        cli.parse_args(argv)
    assert message in capsys.readouterr().err
