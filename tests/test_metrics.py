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


# --------------------------------------------------------------------------------------------
# Hand-computed cases at the edges a slip in the definitions would move (issue 16: P@20 at a
# 19 px threshold, normalised precision by the predicted box's size, both went unnoticed).
def _one(gt_box: tuple[float, float, float, float], pred_box: tuple[float, float, float, float]):  # type: ignore[no-untyped-def]
    return evaluate(np.array([pred_box], float), np.array([gt_box], float))


@pytest.mark.parametrize(("dx", "dy", "hit"), [(20, 0, True), (12, 16, True), (19, 0, True), (20.01, 0, False), (21, 0, False)])
def test_precision_at_20_px_is_inclusive(dx: float, dy: float, hit: bool) -> None:
    """Centre error exactly 20 px (20,0 and the 12-16-20 triangle) is a hit; just over is not."""
    r = _one((100, 100, 30, 30), (100 + dx, 100 + dy, 30, 30))
    assert r.mean_center_error == pytest.approx(math.hypot(dx, dy))
    assert r.precision_20 == (1.0 if hit else 0.0)


def test_precision_curve_steps_at_the_error() -> None:
    r = _one((0, 0, 10, 10), (12.5, 0, 10, 10))  # 12.5 px: misses 0..12, hits 13..50
    assert r.precision_curve == (0.0,) * 13 + (1.0,) * 38
    assert r.precision_100 == 1.0 and r.auc == 0.0


def test_normalised_precision_divides_by_the_ground_truths_size() -> None:
    """Same centre offset (12.5 px, 5 px) from a 100x40 ground truth: 0.125 each way; the
    prediction is half as big, so dividing by its size would give 0.25 and miss 0.2."""
    gt = (0.0, 0.0, 100.0, 40.0)  # centre (50, 20)
    pred = (37.5, 15.0, 50.0, 20.0)  # centre (62.5, 25)
    r = _one(gt, pred)
    norm = math.hypot(12.5 / 100, 5 / 40)  # 0.1768: a hit at 0.2 ...
    assert r.norm_precision == 1.0
    # ... and the curve steps exactly where that distance lies (thresholds 0, 0.01, ... 0.5).
    first_hit = math.ceil(norm * 100)
    assert r.norm_precision_curve == (0.0,) * first_hit + (1.0,) * (51 - first_hit)
    # The same offset from a ground truth half the size is 0.354: a miss.
    assert _one((0.0, 0.0, 50.0, 20.0), (12.5, 5.0, 50.0, 20.0)).norm_precision == 0.0


def test_success_is_strictly_greater_and_auc_is_the_21_point_mean() -> None:
    # IoU exactly 0.5 (a 10x10 box against its top half): passes tau = 0 .. 0.45 (10
    # thresholds), fails tau = 0.5 because success counts IoU > tau, not >=.
    r = _one((0, 0, 10, 10), (0, 0, 10, 5))
    assert r.mean_iou == 0.5
    assert r.success_curve == (1.0,) * 10 + (0.0,) * 11
    assert r.auc == pytest.approx(10 / 21)
    # IoU 0.25 -> tau 0 .. 0.20 (5); IoU 0.81 (a 9x9 inside a 10x10) -> tau 0 .. 0.80 (17).
    assert _one((0, 0, 10, 10), (0, 0, 5, 5)).auc == pytest.approx(5 / 21)
    assert _one((0, 0, 10, 10), (1, 1, 9, 9)).auc == pytest.approx(17 / 21)


def test_mean_iou_and_centre_error_by_hand() -> None:
    gt = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [50, 50, 20, 20], [0, 0, 10, 10]], float)
    pred = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [53, 54, 20, 20], NAN], float)
    r = evaluate(pred, gt)
    # IoUs: 1, 50/150, (17*16)/(800-272), lost = 0
    ious = [1.0, 1 / 3, 272 / 528, 0.0]
    assert r.mean_iou == pytest.approx(sum(ious) / 4)
    assert r.mean_center_error == pytest.approx((0 + 5 + 5) / 3), "over frames with both boxes"
    assert r.lost_frames == 1 and r.precision_20 == pytest.approx(3 / 4)
    assert r.auc == pytest.approx(sum(sum(i > t for t in np.linspace(0, 1, 21)) for i in ious) / (21 * 4))


def test_frames_without_ground_truth_by_hand() -> None:
    """pysot: such a frame stays in the denominator, never a success, always a precision hit;
    --valid-only drops it."""
    gt = np.array([[0, 0, 10, 10], NAN, [0, 0, 10, 10], [0, 0, -1, 10]], float)
    pred = np.array([[5, 0, 10, 10], [0, 0, 10, 10], [40, 0, 10, 10], [0, 0, 10, 10]], float)
    r = evaluate(pred, gt)
    assert (r.frames, r.valid_frames, r.lost_frames) == (4, 2, 0)
    assert r.auc == pytest.approx(7 / 21 / 4)  # only frame 0 (IoU 1/3) succeeds, at 7 thresholds
    assert r.precision_20 == pytest.approx(3 / 4)  # frame 0 (5 px) + the two without gt; 40 px misses
    assert r.norm_precision == pytest.approx(2 / 4)  # frame 0 is 0.5 normalised: only the two without gt
    assert r.mean_iou == pytest.approx(1 / 3 / 4) and r.mean_center_error == pytest.approx((5 + 40) / 2)
    v = evaluate(pred, gt, valid_only=True)
    assert (v.frames, v.auc, v.precision_20) == (2, pytest.approx(7 / 21 / 2), 0.5)


def test_curves_and_scores_match_got10k_otb_on_random_boxes() -> None:
    """got10k's own OTB experiment code (success: IoU > linspace(0, 1, 21); precision: centre
    error <= 0..50) against ours, and pysot's normalised precision written out here."""
    from types import SimpleNamespace

    got = pytest.importorskip("got10k.utils.metrics")
    otb = pytest.importorskip("got10k.experiments.otb")
    rng = np.random.default_rng(11)
    for _ in range(5):
        n = int(rng.integers(50, 400))
        gt = np.column_stack([rng.uniform(0, 300, n), rng.uniform(0, 300, n), rng.uniform(4, 120, (n, 2))])
        pred = gt + rng.normal(0, rng.uniform(2, 30), gt.shape)
        pred[:, 2:] = np.abs(pred[:, 2:]) + 1
        ious = got.rect_iou(pred.copy(), gt.copy())
        ces = got.center_error(pred.copy(), gt.copy())
        succ, prec = otb.ExperimentOTB._calc_curves(SimpleNamespace(nbins_iou=21, nbins_ce=51), ious, ces)
        r = evaluate(pred, gt)
        np.testing.assert_allclose(r.success_curve, succ, atol=1e-12)
        np.testing.assert_allclose(r.precision_curve, prec, atol=1e-12)
        assert r.auc == pytest.approx(float(np.mean(succ)), abs=1e-12)
        assert r.precision_20 == pytest.approx(float(prec[20]), abs=1e-12)
        assert r.mean_iou == pytest.approx(float(np.mean(ious)), abs=1e-12)
        assert r.mean_center_error == pytest.approx(float(np.mean(ces)), abs=1e-9)
        # pysot's normalised precision: centres divided by the ground truth's (w, h).
        c_p, c_g = pred[:, :2] + pred[:, 2:] / 2, gt[:, :2] + gt[:, 2:] / 2
        nce = np.sqrt((((c_p - c_g) / gt[:, 2:]) ** 2).sum(axis=1))
        ref = [(nce <= t).mean() for t in np.arange(0, 51) / 100]
        np.testing.assert_allclose(r.norm_precision_curve, ref, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Edges found by mutation testing (benchmarks/MUTATION.md): each would let a wrong change pass.
def test_iou_and_centre_error_are_nan_where_a_box_is_absent() -> None:
    """Zero-size boxes are absent like NaN rows: their IoU and centre error are NaN, not 0 or
    a distance from a degenerate centre."""
    a = np.array([[0, 0, 10, 10], [0, 0, 0, 10], [0, 0, 10, 0], [0, 0, 10, 10]], float)
    b = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10], NAN], float)
    np.testing.assert_array_equal(np.isnan(iou(a, b)), [False, True, True, True])
    np.testing.assert_array_equal(np.isnan(center_error(a, b)), [False, True, True, True])
    np.testing.assert_array_equal(np.isnan(center_error(b, a)), [False, True, True, True])
    assert iou(a, b)[0] == 1.0 and center_error(a, b)[0] == 0.0


def test_zero_height_prediction_is_lost() -> None:
    gt = _gt(2)
    pred = gt.copy()
    pred[1, 3] = 0
    r = evaluate(pred, gt)
    assert r.lost_frames == 1 and r.mean_iou == 0.5


@pytest.mark.parametrize("shape", [(3, 5), (3, 3), (12,), (3, 4, 1)])
def test_bad_shapes_are_refused(shape: tuple[int, ...]) -> None:
    with pytest.raises(InputError, match=r"expected an \(N, 4\) array"):
        evaluate(np.zeros(shape), np.zeros(shape))


def test_boxes_to_array_keeps_the_values() -> None:
    arr = boxes_to_array([Box(1.5, 2, 30, 40), None, Box(0, 0, 1, 1)])
    np.testing.assert_array_equal(arr[[0, 2]], [[1.5, 2, 30, 40], [0, 0, 1, 1]])
    assert np.isnan(arr[1]).all()


def test_untimed_and_zero_time_runs_have_no_fps() -> None:
    r = evaluate(_gt(3), _gt(3))
    assert (r.fps, r.time_s, r.timed_frames) == (None, 0.0, 0)
    assert (r.fps_tracked, r.time_tracked_s, r.tracked_frames) == (None, 0.0, 0)
    z = evaluate(_gt(3), _gt(3), times=[np.nan, 0.0, 0.0])  # a clock too coarse to see the frames
    assert (z.fps, z.time_s, z.timed_frames) == (None, 0.0, 2)
    u = evaluate(_gt(3), _gt(3), times=[np.nan] * 3)
    assert (u.fps, u.time_s, u.timed_frames) == (None, 0.0, 0)


def test_valid_only_needs_one_frame_with_ground_truth() -> None:
    gt = _gt(3)
    gt[[0, 2]] = NAN
    v = evaluate(_gt(3), gt, valid_only=True)
    assert v.frames == 1 and v.auc == pytest.approx(20 / 21)
    gt[1] = NAN
    with pytest.raises(InputError, match="no frame has ground truth"):
        evaluate(_gt(3), gt, valid_only=True)
    with pytest.raises(InputError, match="no frames to evaluate"):
        evaluate(np.zeros((0, 4)), np.zeros((0, 4)))


def test_results_are_frozen_and_serialise_with_or_without_curves() -> None:
    import dataclasses
    import json

    r = evaluate(_gt(), _gt())
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.auc = 0.0  # type: ignore[misc]
    d = r.to_dict()
    assert d["success_curve"] == list(r.success_curve) and isinstance(d["precision_curve"], list)
    assert len(d["norm_precision_curve"]) == 51 and d["auc"] == r.auc
    json.dumps(d)
    short = r.to_dict(curves=False)
    assert not {"success_curve", "precision_curve", "norm_precision_curve"} & set(short) and short["frames"] == 4


def test_mean_over_sequences_averages_the_curves() -> None:
    a = evaluate(_gt(), _gt())
    p = _gt()
    p[:, 0] += 5
    b = evaluate(p, _gt())
    m = mean_over_sequences([a, b])
    np.testing.assert_allclose(m.success_curve, (np.array(a.success_curve) + b.success_curve) / 2)
    np.testing.assert_allclose(m.precision_curve, (np.array(a.precision_curve) + b.precision_curve) / 2)
    np.testing.assert_allclose(m.norm_precision_curve, (np.array(a.norm_precision_curve) + b.norm_precision_curve) / 2)
    assert m.mean_iou == pytest.approx((1 + 1 / 3) / 2) and m.mean_center_error == pytest.approx(2.5)
    with pytest.raises(InputError):
        mean_over_sequences([])


def test_normalised_precision_is_read_at_0_2() -> None:
    # 20.5 px off a 100 px wide box: 0.205, a miss at 0.20 and a hit at 0.21.
    r = _one((0, 0, 100, 10), (20.5, 0, 100, 10))
    assert r.norm_precision == 0.0 and r.norm_precision_curve[21] == 1.0
    assert _one((0, 0, 100, 10), (19.5, 0, 100, 10)).norm_precision == 1.0


def test_one_pixel_boxes_are_boxes() -> None:
    """Only w <= 0 or h <= 0 means absent: a 1x1 (or 0.5 px) target is still a target."""
    for size in (1.0, 0.5):
        g = np.array([[10, 10, size, size]])
        r = evaluate(g.copy(), g)
        assert r.lost_frames == 0 and r.valid_frames == 1 and r.mean_iou == 1.0


def test_mean_over_sequences_without_time_has_no_fps() -> None:
    z = evaluate(_gt(3), _gt(3), times=[np.nan, 0.0, 0.0])
    m = mean_over_sequences([z, z])
    assert (m.fps, m.fps_tracked, m.timed_frames, m.tracked_frames) == (None, None, 4, 4)


def test_precision_at_100_px_is_inclusive() -> None:
    assert _one((0, 0, 10, 10), (100, 0, 10, 10)).precision_100 == 1.0
    assert _one((0, 0, 10, 10), (100.5, 0, 10, 10)).precision_100 == 0.0


def test_fps_over_less_than_a_second() -> None:
    """fps is frames / time for any positive time, also under one second in total."""
    a = evaluate(_gt(3), _gt(3), times=[np.nan, 0.1, 0.2])
    m = mean_over_sequences([a])
    assert m.fps == pytest.approx(2 / 0.3) and m.fps_tracked == pytest.approx(2 / 0.3)
