"""The reviewer simulations (tool workflow, queue-guided) on sequences whose failures are known.

A scripted engine reads each frame's index from the frames themselves (synth.index_frames)
and proposes the exact ground truth, except from chosen frames on, where it slides off
the target with a confidence that sinks as it goes, until it is re-initialised: the counts
every workflow must report then follow by hand. A real DroTrack run on a rendered drone
sequence checks the simulations end to end.
"""

from __future__ import annotations

import numpy as np
import pytest

from drotrack_annotate.effort import label_wrong, simulate_tool_review, simulate_queue_review, sum_reviews
from drotrack_annotate.review_queue import rank, score_frames
from drotrack_annotate.synth import index_frames, make_small, read_frame_index
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult
from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus

N = 30
GT = [Box(40 + 3 * f, 60, 40, 40) for f in range(N)]
FRAMES = list(index_frames(N))


class Scripted:
    """Exact boxes, but updating onto a frame in ``fail_at`` starts a drift that lasts
    until the next init: the box slides off the target (IoU 0.38 at once, then less; never
    a jump the queue's motion signals would flag) while the confidence falls 0.45, 0.40, ...
    (floor 0.05)."""

    def __init__(self, gt: list[Box | None], fail_at: set[int], absent_box: bool = True) -> None:
        self.gt, self.fail_at, self.absent_box = gt, fail_at, absent_box
        self.drift = -1
        self.last: Box | None = None
        self.updates: list[int] = []

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        self.drift, self.last = -1, box
        return FrameResult(box, TrackStatus.TRACKING, 1.0, FrameDiagnostics(0))

    def update(self, frame: np.ndarray) -> FrameResult:
        f = read_frame_index(frame)
        self.updates.append(f)
        if f in self.fail_at and self.drift < 0:
            self.drift = 0
        g = self.gt[f]
        if g is not None:
            self.last = g
        box = self.last if g is None and self.absent_box else g
        if self.drift >= 0:
            self.drift += 1
            b = self.last
            assert b is not None
            return FrameResult(Box(b.x + (0.35 + 0.1 * self.drift) * b.w, b.y, b.w, b.h), TrackStatus.UNCERTAIN,
                               max(0.05, 0.5 - 0.05 * self.drift), FrameDiagnostics(self.drift))
        return FrameResult(box, TrackStatus.TRACKING, 0.95, FrameDiagnostics(1))


def run(sim, engine: Scripted, gt: list[Box | None] = GT, **kw):  # type: ignore[no-untyped-def]
    return sim(lambda: engine, FRAMES.__getitem__, gt, 320, 240, **kw)


def test_tool_forward_corrects_each_failure_once_and_tracks_each_frame_once() -> None:
    eng = Scripted(GT, {10, 20})
    r = run(simulate_tool_review, eng)
    # Fix 10 (re-track from it: 11..20), fix 20 (21..29): two boxes after the first.
    assert (r.corrections, r.state_fixes, r.wrong_left, r.drawn) == (2, 0, 0, 3)
    assert r.tracked == 29 and eng.updates == list(range(1, 30)), eng.updates
    assert r.looked_at == N and r.workflow == "tool-forward"


def test_tool_both_retracks_back_to_the_previous_keyframe_too() -> None:
    eng = Scripted(GT, {10, 20})
    r = run(simulate_tool_review, eng, direction="both")
    assert (r.corrections, r.state_fixes, r.wrong_left) == (2, 0, 0)
    # 1..10 (stops at the failure); fix 10: 11..20 forward, then 9..1 back from 10 and
    # 1..9 from keyframe 0 (blended); fix 20: 21..29, 19..11 back, 11..19 from 10.
    assert r.tracked == 10 + (10 + 9 + 9) + (9 + 9 + 9)
    assert eng.updates[10:20] == list(range(11, 21)) and eng.updates[20:29] == list(range(9, 0, -1))


def test_a_box_where_the_target_is_absent_is_a_state_fix() -> None:
    gt: list[Box | None] = [*GT[:25], *([None] * 5)]
    r = run(simulate_tool_review, Scripted(gt, set()), gt=gt)
    assert (r.corrections, r.state_fixes, r.wrong_left) == (0, 5, 0)
    assert label_wrong(FrameLabel(3, Box(0, 0, 5, 5)), None) and not label_wrong(FrameLabel(3, None), None)


def test_queue_review_goes_to_where_each_failure_starts() -> None:
    eng = Scripted(GT, {10, 20})
    r = run(simulate_queue_review, eng)
    # The queue's first entry is the start of the drifting run (10), not its worst frame
    # (29, lowest confidence); after the fix and re-track, the run from 20 leads likewise.
    assert (r.looked_at, r.corrections, r.state_fixes, r.wrong_left) == (2, 2, 0, 0)
    assert r.workflow == "queue-forward" and r.tracked == 29 + 19 + 9


def test_queue_review_stops_when_the_queue_has_nothing_new_and_reports_what_is_left() -> None:
    # A confident box on absent frames: nothing in the queue points at it.
    gt: list[Box | None] = [*GT[:25], *([None] * 5)]
    r = run(simulate_queue_review, Scripted(gt, set()), gt=gt)
    assert (r.looked_at, r.corrections, r.wrong_left) == (0, 0, 5)
    total = sum_reviews([r, r])
    assert (total.frames, total.wrong_left, total.sequences, total.drawn) == (2 * N, 10, 2, 2)


def test_failure_start_entries_lead_the_queue() -> None:
    box = Box(10, 10, 40, 40)
    labs = [FrameLabel(0, box, source=BoxSource.CORRECTED)]
    for f in range(1, 20):
        bad = 8 <= f <= 14
        labs.append(FrameLabel(f, box, source=BoxSource.PROPOSAL, confidence=(0.45 - 0.05 * (f - 8)) if bad else 0.95,
                               status=TrackStatus.UNCERTAIN if bad else TrackStatus.TRACKING))
    q = rank(score_frames(labs), None)
    assert q[0].frame == 8 and q[0].reasons[0] == "failure starts: 7 suspicious frames 8-14"
    # Then the rest of the run, worst (lowest confidence) first.
    assert [it.frame for it in q[1:7]] == [14, 13, 12, 11, 10, 9]
    assert all(a.score >= b.score for a, b in zip(q, q[1:]))


@pytest.mark.parametrize("direction", ["forward", "both"])
def test_real_drotrack_tool_workflow_leaves_no_frame_wrong(direction: str) -> None:
    from drotrack_annotate.tracker.engines import make_engine

    seq = make_small(40, seed=3)
    gt = [b.clipped(seq.width, seq.height) for b in seq.boxes]
    gt = [None if b.is_empty() else b for b in gt]
    r = simulate_tool_review(lambda: make_engine("angular"), seq.frame, gt, seq.width, seq.height, direction=direction)
    assert r.wrong_left == 0 and r.tracked >= 39
    q = simulate_queue_review(lambda: make_engine("angular"), seq.frame, gt, seq.width, seq.height, direction=direction)
    assert q.looked_at >= q.corrections + q.state_fixes and q.tracked >= 39
