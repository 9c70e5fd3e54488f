"""The labelling-effort simulation on cases whose answer is known by hand."""

from __future__ import annotations

import numpy as np
import pytest

from drotrack_annotate.effort import (
    failure_recall,
    interpolated_labels,
    interpolation_keyframes,
    simulate_corrections,
    simulate_interpolation,
    sum_efforts,
)
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.types import Box


class DriftingTracker:
    """Returns its init box shifted right by ``step`` px more on every update."""

    def __init__(self, step: float) -> None:
        self.step = step
        self.box: Box | None = None
        self.k = 0
        self.inits: list[Box] = []

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box, self.k = box, 0
        self.inits.append(box)

    def update(self, frame: np.ndarray) -> Box | None:
        self.k += 1
        assert self.box is not None
        return Box(self.box.x + self.step * self.k, self.box.y, self.box.w, self.box.h)

    def confidence(self) -> float:
        return 1.0 - self.step * self.k / 30.0


def _frames(n: int):
    f = np.zeros((4, 4, 3), np.uint8)
    return ((i, f) for i in range(n))


def test_drift_gives_known_corrections() -> None:
    # 30x30 box, 4 px/frame: shift 12 px gives IoU 18/42 = 0.43 < 0.5 -> fix every 3rd frame.
    gt = [Box(100, 50, 30, 30)] * 30
    t = DriftingTracker(4)
    r = simulate_corrections("drift", t.init, t.update, _frames(30), gt, confidence=t.confidence)
    assert r.corrections == 9  # frames 3, 6, ..., 27
    assert r.drawn == 10 and len(t.inits) == 10
    assert r.corrections_per_100 == pytest.approx(30.0)
    # final labels: 9 corrected (IoU 1) + 1 init (1) + 10 at 4 px (26/34) + 10 at 8 px (22/38)
    assert r.mean_iou == pytest.approx((10 + 10 * 26 / 34 + 10 * 22 / 38) / 30)
    # 29 scored frames, lowest ceil(2.9) = 3 flagged, all failures, of 9 failures: 1/3
    assert r.failures == 9 and r.failure_recall == pytest.approx(3 / 9)


def test_no_confidence_is_none_and_perfect_tracker_needs_nothing() -> None:
    gt = [Box(100, 50, 30, 30)] * 10
    t = DriftingTracker(0)
    r = simulate_corrections("still", t.init, t.update, _frames(10), gt)
    assert r.corrections == 0 and r.mean_iou == 1.0 and r.failure_recall is None


def test_absent_frames_are_state_fixes_and_lost_is_a_failure() -> None:
    gt = [Box(100, 50, 30, 30)] * 3 + [None] * 2 + [Box(100, 50, 30, 30)] * 3
    lost = iter([Box(100, 50, 30, 30), Box(100, 50, 30, 30), Box(1, 1, 5, 5), Box(1, 1, 5, 5), None, Box(100, 50, 30, 30), Box(100, 50, 30, 30)])
    r = simulate_corrections("x", lambda f, b: None, lambda f: next(lost), _frames(8), gt)
    assert r.state_fixes == 2 and r.corrections == 1  # frame 5: lost while the target is back


def test_failure_recall_ranks_by_confidence() -> None:
    conf = [None] + [0.9] * 18 + [0.1, 0.2]
    ious = [np.nan] + [0.8] * 18 + [0.1, 0.2]
    assert failure_recall(conf, ious) == (1.0, 2)  # 20 scored -> 2 flagged = both failures
    assert failure_recall([0.1, 0.9, 0.9], [0.9, 0.1, 0.9]) == (0.0, 1)
    assert failure_recall([None, None], [0.1, 0.2]) == (None, 0)


def test_interpolation_on_linear_motion_needs_two_keyframes() -> None:
    gt = [Box(10 + 5 * i, 20 + 2 * i, 30 + 0.5 * i, 20) for i in range(50)]
    assert interpolation_keyframes(gt) == [0, 49]
    r = simulate_interpolation(gt)
    assert r.corrections == 1 and r.mean_iou == pytest.approx(1.0)


def test_interpolation_back_and_forth_keeps_every_frame_above_half() -> None:
    xs = [10 * i for i in range(11)] + [100 - 10 * i for i in range(1, 11)]
    gt = [Box(float(x), 0, 20, 20) for x in xs]
    keys = interpolation_keyframes(gt)
    assert keys[0] == 0 and keys[-1] == 20 and 3 <= len(keys) <= 6
    labels = interpolated_labels(gt, keys)
    ov = iou(boxes_to_array(labels), boxes_to_array(gt))
    assert (ov >= 0.5).all()


def test_interpolation_does_not_cross_absent_frames() -> None:
    gt = [Box(10, 10, 20, 20)] * 5 + [None] * 3 + [Box(50, 10, 20, 20)] * 4
    assert interpolation_keyframes(gt) == [0, 4, 8, 11]
    r = simulate_interpolation(gt)
    assert r.state_fixes == 1 and r.corrections == 3


def test_sum_over_sequences() -> None:
    gt = [Box(100, 50, 30, 30)] * 30
    t = DriftingTracker(4)
    a = simulate_corrections("d", t.init, t.update, _frames(30), gt, confidence=t.confidence)
    s = sum_efforts([a, a])
    assert s.corrections == 18 and s.frames == 60 and s.drawn == 20 and s.corrections_per_100 == pytest.approx(30.0)
