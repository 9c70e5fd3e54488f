"""OPE metrics on hand-computed cases, and cross-checked against the got10k toolkit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
    boxes_to_array,
    center_error,
    evaluate,
    iou,
    mean_over_sequences,
)
from drotrack_annotate.types import Box

NAN = [np.nan] * 4


def _gt(n: int = 4) -> np.ndarray:
    return np.array([[100.0 + 3 * i, 50.0, 10.0, 10.0] for i in range(n)])


def test_thresholds_are_the_toolkit_ones() -> None:
    assert len(SUCCESS_THRESHOLDS) == 21 and SUCCESS_THRESHOLDS[0] == 0 and math.isclose(SUCCESS_THRESHOLDS[-1], 1)
    assert len(PRECISION_THRESHOLDS) == 51 and PRECISION_THRESHOLDS[20] == 20
    assert math.isclose(NORM_PRECISION_THRESHOLDS[20], 0.2)


def test_perfect_run() -> None:
    r = evaluate(_gt(), _gt())
    # IoU 1 passes "> tau" for the 20 thresholds below 1, never for tau = 1.
    assert r.auc == pytest.approx(20 / 21)
    assert r.precision_20 == r.precision_100 == r.norm_precision == 1.0
    assert r.mean_iou == 1.0 and r.mean_center_error == 0.0
    assert r.frames == r.valid_frames == 4 and r.lost_frames == 0


def test_shift_by_known_pixels() -> None:
    gt = _gt()
    pred = gt.copy()
    pred[:, 0] += 5  # 10x10 box shifted 5 px: intersection 50, union 150
    r = evaluate(pred, gt)
    assert r.mean_iou == pytest.approx(1 / 3)
    # IoU 1/3 passes tau = 0, 0.05, ..., 0.30: 7 of 21 thresholds.
    assert r.auc == pytest.approx(7 / 21)
    assert r.mean_center_error == pytest.approx(5.0)
    assert r.precision_curve[:5] == (0.0,) * 5 and r.precision_curve[5] == 1.0
    assert r.precision_20 == 1.0
    # normalised: 5 px / 10 px wide = 0.5 -> passes only the last threshold (0.5)
    assert r.norm_precision == 0.0 and r.norm_precision_curve[-1] == 1.0


def test_shift_beyond_20_px() -> None:
    gt = _gt()
    pred = gt.copy()
    pred[:, 1] += 30
    r = evaluate(pred, gt)
    assert r.auc == 0.0 and r.precision_20 == 0.0 and r.precision_100 == 1.0
    assert r.mean_center_error == pytest.approx(30.0)


def test_disjoint_boxes_fail_even_tau_zero() -> None:
    gt = _gt()
    pred = gt.copy()
    pred[:, 0] += 10  # touching edges: IoU exactly 0
    r = evaluate(pred, gt)
    assert r.success_curve[0] == 0.0 and r.auc == 0.0 and r.mean_iou == 0.0


def test_absent_ground_truth_pysot_default_and_valid_only() -> None:
    gt = _gt()
    gt[1] = NAN
    gt[2] = [110, 50, 0, 10]  # zero width: absent too
    pred = _gt()
    r = evaluate(pred, gt)
    # pysot: absent-gt frames stay in the denominator, fail success, pass precision.
    assert r.frames == 4 and r.valid_frames == 2
    assert r.auc == pytest.approx(20 / 21 * 2 / 4)
    assert r.precision_20 == 1.0 and r.norm_precision == 1.0
    assert r.mean_iou == pytest.approx(0.5)
    v = evaluate(pred, gt, valid_only=True)
    assert v.frames == 2 and v.auc == pytest.approx(20 / 21) and v.mean_iou == 1.0


def test_absent_prediction_counts_as_failure() -> None:
    gt = _gt()
    pred = gt.copy()
    pred[3] = NAN
    r = evaluate(pred, gt)
    assert r.lost_frames == 1
    assert r.auc == pytest.approx(20 / 21 * 3 / 4)
    assert r.precision_20 == pytest.approx(3 / 4) and r.precision_100 == pytest.approx(3 / 4)
    assert r.mean_iou == pytest.approx(3 / 4)
    assert r.mean_center_error == 0.0  # over frames where both exist


def test_zero_size_prediction_is_lost() -> None:
    gt = _gt(2)
    pred = gt.copy()
    pred[1, 2] = 0
    assert evaluate(pred, gt).lost_frames == 1


def test_box_lists_and_counts() -> None:
    gt = [Box(0, 0, 10, 10), None]
    arr = boxes_to_array(gt)
    assert arr.shape == (2, 4) and np.isnan(arr[1]).all()
    with pytest.raises(InputError, match="3 frames but the ground truth has 2"):
        evaluate(np.zeros((3, 4)), gt)


def test_fps_excludes_untimed_frames() -> None:
    r = evaluate(_gt(), _gt(), times=[np.nan, 0.1, 0.1, 0.2])
    assert r.fps == pytest.approx(3 / 0.4) and r.timed_frames == 3


def test_mean_over_sequences_is_unweighted() -> None:
    a = evaluate(_gt(2), _gt(2), times=[np.nan, 0.5])  # auc 20/21
    g = _gt(8)
    p = g.copy()
    p[:, 0] += 10
    b = evaluate(p, g, times=[np.nan] + [0.1] * 7)  # auc 0
    m = mean_over_sequences([a, b])
    assert m.auc == pytest.approx(10 / 21)  # not frame-weighted (that would be 2/10 * 20/21)
    assert m.frames == 10 and m.sequences == 2
    assert m.fps == pytest.approx(8 / 1.2)


def test_cross_check_against_got10k() -> None:
    """Our IoU and centre error match got10k's implementation on random boxes."""
    got = pytest.importorskip("got10k.utils.metrics")
    rng = np.random.default_rng(7)
    a = np.column_stack([rng.uniform(0, 200, 300), rng.uniform(0, 200, 300), rng.uniform(1, 80, (300, 2))])
    b = a + rng.normal(0, 15, a.shape)
    b[:, 2:] = np.abs(b[:, 2:]) + 1
    np.testing.assert_allclose(iou(a, b), got.rect_iou(a.copy(), b.copy()), atol=1e-9)
    np.testing.assert_allclose(center_error(a, b), got.center_error(a, b), atol=1e-9)
    # and the success curve got10k would draw from those IoUs
    ious = got.rect_iou(a.copy(), b.copy())
    ref = np.array([(ious > t).mean() for t in SUCCESS_THRESHOLDS])
    np.testing.assert_allclose(evaluate(b, a).success_curve, ref)


def test_fps_tracked_leaves_out_lost_frames() -> None:
    gt = _gt()
    pred = gt.copy()
    pred[2:] = NAN  # lost on the last two frames, which took almost no time
    r = evaluate(pred, gt, times=[np.nan, 0.1, 0.001, 0.001])
    assert r.fps == pytest.approx(3 / 0.102) and r.fps_tracked == pytest.approx(1 / 0.1)
    assert mean_over_sequences([r, r]).fps_tracked == pytest.approx(2 / 0.2)
