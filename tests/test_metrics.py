"""Metrics on hand-computed cases (Waymo's definitions, docs/conventions.md)."""

import json
import math

import numpy as np
import pytest

from hum3dil_tf import keypoints, metrics


def _offsets(offsets, dims=3):
    """(pred, true) [1, J, dims] with true at 0 and pred displaced by the given offsets."""
    true = np.zeros((1, len(offsets), dims))
    return true + np.asarray(offsets, np.float64)[None], true


def test_mpjpe_counts_labelled_and_occluded_joints_only():
    pred, true = _offsets([[3, 4, 0], [0, 0, 1], [0, 2, 0], [100, 0, 0]])
    visibility = [[2, 2, 1, 0]]  # the occluded joint counts, the unlabelled one does not
    error, count = metrics.mpjpe(pred, true, visibility)
    assert count == 3
    assert error == pytest.approx((5 + 1 + 2) / 3)


def test_mpjpe_2d_pixels():
    pred, true = _offsets([[6, 8], [0, 0]], dims=2)
    assert metrics.mpjpe(pred, true, [[2, 2]]) == (pytest.approx(5.0), 2)


def test_mpjpe_without_labels_is_none():
    pred, true = _offsets([[1, 0, 0]])
    assert metrics.mpjpe(pred, true, [[0]]) == (None, 0)
    empty = np.zeros((0, 14, 3))
    assert metrics.mpjpe(empty, empty, np.zeros((0, 14), int)) == (None, 0)


def test_per_example_and_per_joint_mpjpe():
    true = np.zeros((2, 3, 3))
    pred = true.copy()
    pred[0, 0] = [3, 4, 0]   # 5
    pred[0, 1] = [0, 0, 1]   # 1
    pred[1, 0] = [0, 0, 3]   # 3
    pred[1, 2] = [9, 9, 9]   # never labelled
    visibility = np.array([[2, 1, 0], [2, 0, 0]])
    per_example = metrics.per_example_mpjpe(pred, true, visibility)
    assert per_example.tolist() == [pytest.approx(3.0), pytest.approx(3.0)]
    per_joint, counts = metrics.per_joint_mpjpe(pred, true, visibility)
    assert counts.tolist() == [2, 1, 0]
    assert per_joint.tolist() == [pytest.approx(4.0), pytest.approx(1.0), None]


def test_object_scale_is_root_of_volume_or_area():
    box_3d = np.array([[0, 0, 0, 2, 4, 1, 0.3]])  # length 2, width 4, height 1: volume 8
    assert metrics.object_scale(metrics.box_3d_size_m(box_3d)) == pytest.approx([2.0])
    box_2d = np.array([[10, 20, 14, 29]])         # 4 x 9 px: area 36
    assert metrics.box_2d_size_px(box_2d).tolist() == [[4, 9]]
    assert metrics.object_scale(metrics.box_2d_size_px(box_2d)) == pytest.approx([6.0])


def test_pck_at_each_threshold():
    # s = type scale 0.25 * object scale 2 = 0.5 m: thresholds 0.025, 0.05, 0.1, 0.15, 0.2, 0.25.
    pred, true = _offsets([[0.04, 0, 0], [0, 0.12, 0], [0, 0, 0.3], [0, 0, 9]])
    visibility = [[2, 1, 2, 0]]
    result = metrics.pck(pred, true, visibility, [2.0], [0.25] * 4)
    expected = {0.05: 0, 0.1: 1 / 3, 0.2: 1 / 3, 0.3: 2 / 3, 0.4: 2 / 3, 0.5: 2 / 3}
    assert result == pytest.approx(expected)


def test_pck_uses_each_type_scale_and_counts_equality_as_correct():
    # Error 0.25 on both joints; thresholds t * 0.5 and t * 1.0 (powers of two: exact).
    pred, true = _offsets([[0.25, 0, 0], [0, 0.25, 0]])
    result = metrics.pck(pred, true, [[2, 2]], [1.0], [0.5, 1.0], thresholds=(0.25, 0.5))
    assert result == {0.25: 0.5, 0.5: 1.0}


def test_pck_without_labels_is_none():
    pred, true = _offsets([[1, 0, 0]])
    assert metrics.pck(pred, true, [[0]], [1.0], [0.1]) is None


def test_oks_is_mean_gaussian_similarity_over_labelled_joints():
    d, s = 0.1, 0.2 * 1.5
    pred = np.zeros((2, 3, 3))
    true = np.zeros((2, 3, 3))
    pred[0, 0] = [0, d, 0]
    pred[0, 2] = [5, 5, 5]  # unlabelled: ignored
    visibility = np.array([[2, 1, 0], [0, 0, 0]])
    result = metrics.oks(pred, true, visibility, [1.5, 1.5], [0.2, 0.2, 0.2])
    assert result[0] == pytest.approx((math.exp(-d**2 / (2 * s**2)) + 1.0) / 2)
    assert result.tolist()[1] is None  # no labelled joint: masked, not scored


def test_oks_ap_averages_strict_precision_over_thresholds():
    # 0.52 passes t=0.5 only; 0.76 passes 0.5..0.75 (6 thresholds); 1.0 passes all 10.
    ap = metrics.oks_ap(np.array([0.52, 0.76, 1.0]))
    assert ap == pytest.approx((3 + 5 * 2 + 4 * 1) / 3 / 10)
    assert metrics.oks_ap(np.array([0.5])) == 0.0  # OKS must exceed the threshold
    masked = np.ma.masked_array([1.0, 0.0], mask=[False, True])
    assert metrics.oks_ap(masked) == 1.0
    assert metrics.oks_ap(np.zeros(0)) is None


def test_pem_clips_and_penalises_mismatches():
    pred, true = _offsets([[0.1, 0, 0], [0.4, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [9, 0, 0]])
    true_visibility = [[2, 2, 1, 2, 1]]
    pred_visibility = [[2, 2, 2, 0, 0]]
    # tp 0.1; tp 0.4 clipped to 0.25; fp (label occluded) 0.25; fn 0.25; neither visible: out.
    error, count = metrics.pem(pred, true, true_visibility, pred_visibility)
    assert count == 4
    assert error == pytest.approx((0.1 + 0.25 + 0.25 + 0.25) / 4)


def test_pem_with_matching_visibility_is_clipped_mpjpe_of_visible_joints():
    pred, true = _offsets([[0.1, 0, 0], [0.4, 0, 0], [0, 0.3, 0]])
    visibility = [[2, 2, 1]]
    visible_only = [[2, 2, 0]]
    assert metrics.pem(pred, true, visibility, visible_only) == (pytest.approx(0.175), 2)
    assert metrics.pem(pred, true, [[0, 0, 0]], [[0, 0, 0]]) == (None, 0)


@pytest.mark.parametrize("pred_shape, true_shape, vis, match", [
    ((1, 3, 3), (1, 4, 3), [[2, 2, 2, 2]], "pred"),
    ((1, 3, 4), (1, 3, 4), [[2, 2, 2]], "true"),
    ((3, 3), (3, 3), [2, 2, 2], "true"),
    ((1, 3, 3), (1, 3, 3), [[2, 2]], "visibility"),
    ((1, 3, 3), (1, 3, 3), [[2, 3, 2]], "visibility"),
])
def test_shapes_and_values_are_checked(pred_shape, true_shape, vis, match):
    with pytest.raises(ValueError, match=match):
        metrics.mpjpe(np.zeros(pred_shape), np.zeros(true_shape), vis)


def test_non_finite_labelled_joints_are_rejected():
    pred, true = _offsets([[np.nan, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError, match="pred"):
        metrics.mpjpe(pred, true, [[2, 2]])
    assert metrics.mpjpe(pred, true, [[0, 2]]) == (0.0, 1)  # unlabelled: coordinates unused


def test_scales_are_checked():
    pred, true = _offsets([[0.1, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError, match="object_scale"):
        metrics.pck(pred, true, [[2, 2]], [0.0], [0.1, 0.1])
    with pytest.raises(ValueError, match="object_scale"):
        metrics.oks(pred, true, [[2, 2]], [1.0, 1.0], [0.1, 0.1])
    with pytest.raises(ValueError, match="type_scales"):
        metrics.oks(pred, true, [[2, 2]], [1.0], [0.1])
    # A box of size 0 is fine where nothing is labelled (its scale is never used).
    assert metrics.oks(pred, true, [[0, 0]], [0.0], [0.1, 0.1]).tolist() == [None]
    with pytest.raises(ValueError, match="box_3d"):
        metrics.box_3d_size_m(np.zeros((2, 6)))


def _summary_inputs(n=2):
    """Perfect predictions of n examples, all joints visible, 1 m boxes."""
    rng = np.random.default_rng(0)
    true_3d = rng.normal(size=(n, 14, 3))
    true_2d = rng.uniform(0, 100, size=(n, 14, 2))
    box_3d = np.tile([10.0, 0, 0, 1, 1, 1, 0], (n, 1))
    box_2d = np.tile([0.0, 0, 50, 200], (n, 1))  # 100 px object scale
    visible = np.full((n, 14), 2)
    return [true_3d.copy(), true_3d, visible.copy(), box_3d,
            true_2d.copy(), true_2d, visible.copy(), box_2d]


def test_summarize_units_and_keys():
    pred_3d, true_3d, vis_3d, box_3d, pred_2d, true_2d, vis_2d, box_2d = _summary_inputs()
    pred_3d[0, 0] += [0.03, 0.04, 0]   # 5 cm
    vis_3d[1, 5] = 1                   # occluded: counts in MPJPE, not in PEM
    pred_3d[1, 5] += [0, 0, 0.5]       # 50 cm
    vis_3d[1, 6] = 0
    pred_2d[0, 2] += [6, 8]            # 10 px
    pred_2d[:, 13] += 500              # head centre vs forehead: not compared
    summary = metrics.summarize(pred_3d, true_3d, vis_3d, box_3d,
                                pred_2d, true_2d, vis_2d, box_2d)
    json.dumps(summary)
    assert summary["num_examples"] == 2
    assert summary["num_joints_3d"] == 27
    assert summary["num_joints_2d"] == 26
    assert summary["mpjpe_3d_cm"] == pytest.approx((5 + 50) / 27)
    assert summary["mpjpe_2d_px"] == pytest.approx(10 / 26)
    assert summary["pem_3d_cm"] == pytest.approx(5 / 26)
    assert list(summary["pck_3d"]) == ["0.05", "0.1", "0.2", "0.3", "0.4", "0.5"]
    # 5 cm on the nose (0.052 m type scale, 1 m box) and 50 cm on the wrist fail at t <= 0.5.
    assert summary["pck_3d"]["0.5"] == pytest.approx(25 / 27)
    # 10 px on a right shoulder (0.158 * 100 px) fails at t <= 0.5.
    assert summary["pck_2d"]["0.5"] == pytest.approx(25 / 26)
    assert summary["pck_2d"]["0.05"] == pytest.approx(25 / 26)
    per_joint = summary["per_joint_mpjpe_3d_cm"]
    assert list(per_joint) == list(keypoints.LASER_NAMES)
    assert per_joint["nose"] == pytest.approx(2.5)
    assert per_joint["left_wrist"] == pytest.approx(25.0)
    assert per_joint["right_wrist"] == pytest.approx(0.0)
    # OKS: example 0 (13 + exp(-0.05^2 / (2 * 0.052^2))) / 14 = 0.97; example 1 about 12 / 13
    # = 0.92 (its wrist scores about 0): both pass t = 0.50..0.90, only example 0 passes 0.95.
    assert summary["oks_ap_3d"] == pytest.approx((9 + 0.5) / 10)


def test_summarize_perfect_predictions():
    summary = metrics.summarize(*_summary_inputs())
    assert summary["mpjpe_3d_cm"] == 0 and summary["mpjpe_2d_px"] == 0
    assert summary["oks_ap_3d"] == 1.0
    assert set(summary["pck_3d"].values()) == {1.0}


@pytest.mark.parametrize("n", [0, 3])
def test_summarize_without_labels_is_null_with_zero_counts(n):
    inputs = _summary_inputs(n)
    inputs[2][:] = 0
    inputs[6][:] = 0
    summary = metrics.summarize(*inputs)
    assert summary["num_examples"] == n
    assert summary["num_joints_3d"] == summary["num_joints_2d"] == 0
    for key in ("mpjpe_3d_cm", "mpjpe_2d_px", "pck_3d", "pck_2d", "oks_ap_3d", "pem_3d_cm"):
        assert summary[key] is None, key
    assert set(summary["per_joint_mpjpe_3d_cm"].values()) == {None}
    assert "NaN" not in json.dumps(summary)


def test_summarize_checks_shapes():
    inputs = _summary_inputs()
    inputs[4] = inputs[4][:, :13]
    with pytest.raises(ValueError, match="pred_2d"):
        metrics.summarize(*inputs)
