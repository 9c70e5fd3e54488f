"""Blending two re-track passes over a span between two correct keyframes (session_plan.blend_span).

The failure this guards against, seen on the real sequences: a pass that has failed keeps
reporting a high confidence (silent drift) while the right pass's confidence sags, so a
per-frame "higher weighted confidence wins" blend handed dozens of frames the forward pass
had right to the wrong backward pass (Gull2 frames 134-170 after a fix on 179), and re-tracking
both ways cost more corrections than forward alone. Synthetic spans (exact truth, scripted
failures) pin the rule; a real DroTrack re-track on Gull2 checks it where it went wrong.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from drotrack_annotate.effort import _iou1, simulate_tool_review
from drotrack_annotate.session_plan import AGREE_IOU, SAME_TARGET_IOU, blend_passes, blend_span, result_label
from drotrack_annotate.synth import index_frames, read_frame_index
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult
from drotrack_annotate.types import Box, FrameLabel, TrackStatus

N = 40
GT = [Box(40 + 3 * f, 60, 40, 40) for f in range(N)]
FRAMES = list(index_frames(N))


def off(b: Box, k: float) -> Box:
    """``b`` slid sideways by ``k`` of its width (IoU 0.38 at k = 0.45, 0 from k = 1)."""
    return Box(b.x + k * b.w, b.y, b.w, b.h)


def lab(f: int, box: Box | None, conf: float) -> FrameLabel:
    if box is None:
        return FrameLabel(f, None, confidence=0.05, status=TrackStatus.LOST)
    return FrameLabel(f, box, confidence=conf, status=TrackStatus.TRACKING)


def right(labels: dict[int, FrameLabel] | dict[int, tuple[FrameLabel, float | None]], f: int) -> bool:
    v = labels[f]
    box = v[0].box if isinstance(v, tuple) else v.box
    return _iou1(box, GT[f]) >= 0.5


def test_a_confident_wrong_pass_does_not_take_frames_the_other_pass_has_right() -> None:
    # Span 0..30. Forward from 0: right up to 24, then slides off (silently: confidence
    # stays 0.9), while its confidence on the right frames sags to 0.2 (as DroTrack's does
    # under blur). Backward from 30: right down to 18, then off, confident (0.9) all along.
    a = {f: lab(f, GT[f] if f <= 24 else off(GT[f], 0.5 + 0.05 * (f - 24)), 0.2 if f <= 24 else 0.9) for f in range(1, 30)}
    b = {f: lab(f, GT[f] if f >= 18 else off(GT[f], -0.5 - 0.05 * (18 - f)), 0.9) for f in range(1, 30)}
    out = blend_span(a, 0, b, 30)
    assert sorted(out) == list(range(1, 30))
    assert all(right(out, f) for f in out), [f for f in out if not right(out, f)]
    # The per-frame choice this replaces gives the wrong pass the frames where it is more
    # confident: what a regression to it looks like.
    per_frame = {f: blend_passes(a[f], 0, b[f], 30, f)[0] for f in a}
    assert not all(right(per_frame, f) for f in per_frame)
    # Frames where the passes disagree are still flagged for review (lower confidence).
    assert all(out[f][0].confidence < a[f].confidence for f in range(10, 15))


def test_a_pass_that_loses_the_target_early_leaves_the_other_pass_alone() -> None:
    # The backward pass is lost one frame from its keyframe; the forward pass is right on
    # every frame but with a low confidence: nothing it had right may change.
    a = {f: lab(f, GT[f], 0.15) for f in range(1, 20)}
    b = {f: lab(f, GT[f] if f == 19 else (None if f > 5 else off(GT[f], 1.5)), 0.95) for f in range(1, 20)}
    out = blend_span(a, 0, b, 20)
    assert all(right(out, f) for f in out)
    assert all(out[f][0].box == a[f].box for f in range(1, 19))


def test_without_an_agreeing_frame_the_crossover_is_where_the_passes_are_closest() -> None:
    # Neither pass is ever within IoU 0.5 of the other: forward right to 12, backward right
    # from 13 (both drift apart away from there); they are closest around 12-13.
    a = {f: lab(f, GT[f] if f <= 12 else off(GT[f], 0.3 + 0.1 * (f - 12)), 0.5) for f in range(1, 25)}
    b = {f: lab(f, off(GT[f], -0.3) if f >= 13 else off(GT[f], -0.3 - 0.1 * (13 - f)), 0.9) for f in range(1, 25)}
    b = {f: lab(f, GT[f] if f >= 13 else b[f].box, 0.9) for f in b}
    assert max(_iou1(a[f].box, b[f].box) for f in a) < 0.5
    out = blend_span(a, 0, b, 25)
    assert all(right(out, f) for f in out), [f for f in out if not right(out, f)]


def test_agreeing_passes_are_linear_interpolation_and_partial_passes_blend_what_both_reached() -> None:
    a = {f: lab(f, Box(0, 0, 10, 10), 1.0) for f in range(1, 10)}
    b = {f: lab(f, Box(2, 0, 10, 10), 1.0) for f in range(5, 10)}  # a cancelled second pass
    out = blend_span(a, 0, b, 10)
    assert sorted(out) == list(range(5, 10))
    assert out[5][0].box.x == pytest.approx(1.0) and out[8][0].box.x == pytest.approx(1.6)
    assert blend_span({}, 0, b, 10) == {}


class SilentDrift:
    """Exact boxes until ``fail_after`` updates since the last init, then a drift that keeps
    a high confidence (a silent failure), while the right boxes report a middling one."""

    def __init__(self, fail_after: int, gt: list[Box] = GT, index=read_frame_index) -> None:  # type: ignore[no-untyped-def]
        self.fail_after, self.gt, self.index = fail_after, gt, index
        self.since = self.start = 0

    def init(self, frame, box: Box) -> FrameResult:  # type: ignore[no-untyped-def]
        self.since, self.start = 0, self.index(frame)
        return FrameResult(box, TrackStatus.TRACKING, 1.0, FrameDiagnostics(0))

    def update(self, frame) -> FrameResult:  # type: ignore[no-untyped-def]
        f = self.index(frame)
        self.since += 1
        k = self.since - self.fail_after
        sign = 1.0 if f > self.start else -1.0
        if k >= 0:
            return FrameResult(off(self.gt[f], sign * (0.5 + 0.05 * k)), TrackStatus.TRACKING, 0.9, FrameDiagnostics(self.since))
        return FrameResult(self.gt[f], TrackStatus.TRACKING, 0.4, FrameDiagnostics(self.since))


def test_both_ways_between_correct_keyframes_is_never_worse_than_forward_frame_by_frame() -> None:
    # Keyframes 0 and 39 (true boxes); any tracker run fails after 25 frames. Forward alone
    # is right on 1..24 and wrong on 25..38; both ways must keep 1..24 and fix the rest.
    eng = SilentDrift(25)
    res = {}
    for start, frames in ((0, range(1, 39)), (39, range(38, 0, -1))):
        eng.init(FRAMES[start], GT[start])
        res[start] = {f: result_label(f, eng.update(FRAMES[f]), 320, 240, "t", 0.0, "r") for f in frames}
    fwd, out = res[0], blend_span(res[0], 0, res[39], 39)
    assert [f for f in fwd if not right(fwd, f)] == list(range(25, 39))
    assert all(right(out, f) for f in out)


def test_tool_workflow_both_ways_needs_no_more_boxes_than_forward() -> None:
    # The simulated reviewer re-tracking both ways after each fix used to have the frames
    # before the fix re-blended wrong, and drew them again.
    sim = lambda d: simulate_tool_review(lambda: SilentDrift(12), FRAMES.__getitem__, GT, 320, 240, direction=d)  # noqa: E731
    fwd, both = sim("forward"), sim("both")
    assert fwd.corrections == 3 and both.corrections == fwd.corrections and both.wrong_left == 0


def test_session_retrack_between_keyframes_blends_the_span_whole(tmp_path: Path) -> None:
    # What the UI's B runs: Session.retrack(direction="between") on a real session (frames
    # in MCAP, proposals read back), with the silently drifting engine.
    from drotrack_annotate.session import Session
    from tests.sessionkit import make_session

    root, gt = make_session(tmp_path / "s", n=N)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("square", reviewer="ann")
        index = {s.frames.frame(f).tobytes(): f for f in range(N)}
        make = lambda: SilentDrift(25, gt, lambda img: index[img.tobytes()])  # noqa: E731
        s.set_box(t, 0, gt[0])
        s.set_box(t, N - 1, gt[N - 1])
        s.retrack(t, 0, direction="forward", tracker_factory=make)
        wrong = lambda: [f for f in range(1, N - 1) if _iou1(s.labels(t)[f].box, gt[f]) < 0.5]  # noqa: E731
        assert wrong() == list(range(25, N - 1))
        seen: list[int] = []
        s.retrack(t, 0, direction="between", tracker_factory=make, on_proposal=lambda f, lab: seen.append(f))
        assert wrong() == []
        assert sorted(set(seen)) == list(range(1, N - 1))


def _gull2(shared_data: Path, frames: range) -> tuple[dict[int, object], list[Box | None]]:
    from drotrack_annotate.boxio import read_boxes

    d = shared_data / "Gull2"
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / "Gull2.txt", expected=len(files))
    return {f: cv2.imread(str(files[f])) for f in frames}, gt


@pytest.mark.parametrize("span", [(95, 179), (212, 231)])
def test_real_gull2_retrack_between_keyframes_keeps_what_forward_had_right(shared_data: Path, span: tuple[int, int]) -> None:
    # Where the tool workflow's both-ways re-track spoiled frames the forward pass had right
    # (the reviewer fixed 179, then 231: their backward passes fail within a few frames
    # while confident, and the forward ones fail only at the far keyframe).
    from drotrack_annotate.tracker.engines import make_engine

    a, b = span
    img, gt = _gull2(shared_data, range(a, b + 1))
    h, w = img[a].shape[:2]  # type: ignore[attr-defined]
    eng = make_engine("angular")
    res = {}
    for start, frames in ((a, range(a + 1, b)), (b, range(b - 1, a, -1))):
        eng.init(img[start], gt[start])
        res[start] = {f: result_label(f, eng.update(img[f]), w, h, "t", 0.0, "r") for f in frames}
    out = blend_span(res[a], a, res[b], b)
    ok = lambda lab, f: _iou1(lab.box, gt[f]) >= 0.5  # noqa: E731
    # No frame the forward pass had right is handed to the backward one: the only frames
    # that may change for the worse are averages of two boxes on the same target a few
    # pixels apart (passes' IoU between SAME_TARGET_IOU and AGREE_IOU), which pays overall.
    spoiled = [f for f in out if ok(res[a][f], f) and not ok(out[f][0], f)]
    assert all(SAME_TARGET_IOU <= out[f][1] < AGREE_IOU for f in spoiled), [(f, out[f][1]) for f in spoiled]
    assert len(spoiled) <= 0.05 * len(out)
