"""Retrack semantics with the real DroTrack on a synthetic clip with exact ground truth."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.session import Pass, Session, blend_passes, plan_passes, result_label
from drotrack_annotate.tracker import FrameDiagnostics, FrameResult
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from tests.sessionkit import make_session

PRESET = "angular"  # the fastest variant; the session logic is the same for every preset


@pytest.fixture()
def clip(tmp_path: Path):
    root, boxes = make_session(tmp_path / "s", n=40)
    s = Session.create(root, autosave_s=None)
    t = s.add_track("square", reviewer="ann")
    yield s, t, boxes
    s.close()


def test_forward_retrack_stops_at_next_keyframe(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0], reviewer="ann")
    kf = Box(gt[25].x + 3, gt[25].y, gt[25].w, gt[25].h)  # a reviewer's (slightly off) box
    s.set_box(t, 25, kf, reviewer="ann")
    seen: list[int] = []
    prog: list[tuple[int, int]] = []
    run_id = s.retrack(t, 0, preset=PRESET, on_proposal=lambda f, lab: seen.append(f), progress=lambda d, n: prog.append((d, n)))
    labs = s.labels(t)
    assert seen == list(range(1, 25)) and prog[-1] == (24, 24)
    assert all(labs[f].source is BoxSource.PROPOSAL and labs[f].run_id == run_id for f in range(1, 25))
    assert all(labs[f].source is BoxSource.NONE for f in range(26, 40))  # beyond the keyframe: untouched
    assert labs[0].box == gt[0] and labs[25].box == kf and s.keyframes(t) == [0, 25]
    ious = [box_iou(labs[f].box, gt[f]) for f in range(1, 25)]
    assert min(ious) > 0.5, ious  # the tracker actually follows the square
    # Retrack from the second keyframe to the end: frames 1..24 keep their proposals.
    before = labs[1:25]
    run2 = s.retrack(t, 25, preset=PRESET)
    labs2 = s.labels(t)
    assert labs2[1:25] == before
    assert all(labs2[f].run_id == run2 for f in range(26, 40))
    assert [r.run_id for r in s.runs(t)] == [run_id, run2]
    # A retrack is one undoable edit.
    assert s.undo()
    assert all(lab.source is BoxSource.NONE for lab in s.labels(t)[26:])
    assert s.redo() and s.labels(t)[26:] == labs2[26:]


def test_keyframes_inside_span_are_never_overwritten(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 10, gt[10])
    s.retrack(t, 10, preset=PRESET)
    s.accept(t, 20)
    s.set_state(t, 30, FrameState.OCCLUDED)
    accepted, occluded = s.label(t, 20), s.label(t, 30)
    s.retrack(t, 10, preset=PRESET)  # now stops at 20
    assert s.label(t, 20) == accepted and s.label(t, 30) == occluded
    assert s.history()[-1].frames == tuple(range(11, 20))


def test_backward_and_both(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 5, gt[5])
    s.set_box(t, 30, gt[30])
    run_b = s.retrack(t, 30, preset=PRESET, direction="backward")
    labs = s.labels(t)
    assert all(labs[f].run_id == run_b for f in range(6, 30)) and labs[4].source is BoxSource.NONE
    assert min(box_iou(labs[f].box, gt[f]) for f in range(6, 30)) > 0.5
    run_both = s.retrack(t, 5, preset=PRESET, direction="both")
    labs = s.labels(t)
    info = [r for r in s.runs() if r.run_id == run_both][0]
    assert info.direction == "both" and info.span == (0, 29) and not info.cancelled
    assert all(labs[f].run_id == run_both for f in range(0, 30) if f != 5)
    # Two passes met on 6..29: their diagnostics are both kept, the agreement is recorded.
    d = s.diagnostics(t, 15)
    assert d is not None and {p["direction"] for p in d["passes"]} == {"forward", "backward"}
    data = s.run_data(run_both)
    assert all("fb_iou" in data.proposals[f] for f in range(6, 30))
    assert min(box_iou(labs[f].box, gt[f]) for f in range(0, 30) if f != 5) > 0.5


def test_cancel_keeps_what_was_proposed(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0])
    cancel = threading.Event()

    def on_prop(frame: int, lab: FrameLabel) -> None:
        if frame == 12:
            cancel.set()

    run_id = s.retrack(t, 0, preset=PRESET, cancel=cancel, on_proposal=on_prop)
    labs = s.labels(t)
    assert [f for f, lab in enumerate(labs) if lab.run_id == run_id] == list(range(1, 13))
    info = s.runs()[-1]
    assert info.cancelled and info.complete and info.frames == 12


def test_retrack_needs_a_box(clip) -> None:
    s, t, gt = clip
    with pytest.raises(InputError, match="no box to start"):
        s.retrack(t, 3, preset=PRESET)
    with pytest.raises(InputError, match="direction"):
        s.set_box(t, 3, gt[3])
        s.retrack(t, 3, direction="sideways")
    with pytest.raises(InputError, match="unknown preset"):
        s.retrack(t, 3, preset="nope")


class _ScriptedLoss:
    """A tracker double whose LOST frames are known, to pin the LOST -> proposal mapping."""

    def __init__(self, lost: set[int]) -> None:
        self.lost, self.n = lost, 0

    def init(self, frame, box: Box) -> None:
        self.box, self.n = box, 0

    def update(self, frame) -> FrameResult:
        self.n += 1
        d = FrameDiagnostics(frame=self.n)
        if self.n in self.lost:
            return FrameResult(None, TrackStatus.LOST, 0.05, d)
        return FrameResult(self.box, TrackStatus.TRACKING, 0.9, d)


def test_lost_frames_become_absent_low_confidence_proposals(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0])
    s.retrack(t, 0, preset=PRESET, tracker_factory=lambda: _ScriptedLoss({3, 4}))
    for f in (3, 4):
        lab = s.label(t, f)
        assert (lab.box, lab.state, lab.status, lab.source) == (None, FrameState.ABSENT, TrackStatus.LOST, BoxSource.PROPOSAL)
        assert lab.confidence <= 0.1
    assert s.queue(t, n=2)[0].frame in (3, 4) and "tracker lost the target" in s.queue(t, n=1)[0].reasons


def test_plan_and_blend_are_interpolation_with_equal_confidence() -> None:
    a, b = Box(0, 0, 10, 10), Box(20, 0, 10, 10)
    passes = plan_passes(11, 0, a, [0, 10], {0: a, 10: b}, "both")
    assert [(p.direction, p.init_frame, p.frames[0], p.frames[-1], p.partner) for p in passes] == [
        ("forward", 0, 1, 9, 1),
        ("backward", 10, 9, 1, 0),
    ]
    assert isinstance(passes[0], Pass)
    # Two passes that stayed on their anchors' boxes agree enough -> blended linearly.
    la = FrameLabel(2, Box(4, 0, 10, 10), source=BoxSource.PROPOSAL, confidence=1.0, status=TrackStatus.TRACKING)
    lb = FrameLabel(2, Box(4, 0, 10, 10), source=BoxSource.PROPOSAL, confidence=1.0, status=TrackStatus.TRACKING)
    out, iou = blend_passes(la, 0, lb, 10, 2)
    assert out.box == Box(4, 0, 10, 10) and iou == 1.0
    la = FrameLabel(2, Box(0, 0, 10, 10), confidence=1.0)
    lb = FrameLabel(2, Box(2, 0, 10, 10), confidence=1.0)
    out, _ = blend_passes(la, 0, lb, 10, 2)  # weights 0.8 / 0.2
    assert out.box.x == pytest.approx(0.4)
    # Disagreement keeps the better-weighted pass, marked uncertain with a lower confidence.
    lb = FrameLabel(2, Box(60, 60, 10, 10), confidence=1.0)
    out, iou = blend_passes(la, 0, lb, 10, 2)
    # Frame 2 of 0..10: ambiguity 0.4, so the confidence drops by 0.4 * (0.5 - IoU 0) = 20 %.
    assert out.box == la.box and iou == 0.0 and out.status is TrackStatus.UNCERTAIN and out.confidence == pytest.approx(0.8)
    out, _ = blend_passes(FrameLabel(1, la.box, confidence=1.0), 0, FrameLabel(1, lb.box, confidence=1.0), 10, 1)
    assert out.confidence == pytest.approx(0.9)


def test_result_label_out_of_view() -> None:
    res = FrameResult(Box(500, 10, 20, 20), TrackStatus.TRACKING, 0.8, FrameDiagnostics(frame=1))
    lab = result_label(3, res, 160, 120, "r", 0.0, "run")
    assert lab.state is FrameState.OUT_OF_VIEW and lab.box is None and lab.confidence <= 0.1
    res = FrameResult(Box(150, 10, 20, 20), TrackStatus.TRACKING, 0.8, FrameDiagnostics(frame=1))
    assert result_label(3, res, 160, 120, "r", 0.0, "run").box == Box(150, 10, 10, 20)


def test_runs_keep_params_and_diagnostics_per_preset(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0])
    r_ang = s.retrack(t, 0, preset="angular")
    r_fcm = s.retrack(t, 0, preset="fcm-norc")
    infos = {r.run_id: r for r in s.runs(t)}
    assert infos[r_ang].preset == "angular" and infos[r_fcm].preset == "fcm-norc"
    assert infos[r_ang].params["scaling"]["enabled"] and not infos[r_fcm].params["scaling"]["enabled"]
    assert not infos[r_fcm].params["correction"]["enabled"]
    # The current labels come from the newest run; older runs stay comparable frame by frame.
    assert s.diagnostics(t, 7)["run_id"] == r_fcm
    d_ang, d_fcm = s.diagnostics(t, 7, r_ang), s.diagnostics(t, 7, r_fcm)
    assert d_ang["run_id"] == r_ang and d_ang["scaling"]["enabled"] and not d_fcm["scaling"]["enabled"]
    assert d_fcm["timing"]["total"] > 0 and isinstance(d_fcm["flow"]["fb_error"], (float, type(None)))
    assert s.diagnostics(t, 0) is None  # the keyframe itself was never tracked into
    with pytest.raises(InputError, match="no run"):
        s.diagnostics(t, 7, "nope")


def test_autosave_folds_in_the_background(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import time

    root, gt = make_session(tmp_path / "a", n=10)
    with Session.create(root, autosave_s=0.05) as s:
        t = s.add_track()
        s.set_box(t, 2, gt[2])
        deadline = time.time() + 120  # a hang, not a speed: the fold takes milliseconds
        while s.pending_edits and time.time() < deadline:
            time.sleep(0.02)
        assert s.pending_edits == 0 and (root / "journal.jsonl").stat().st_size == 0
        s._release()  # crash after the autosave: nothing to replay, nothing lost
    with Session.open(root, autosave_s=None) as s2:
        assert s2.replayed == 0 and s2.keyframes(t) == [2]


def test_ctrl_c_finishes_the_run_keeps_proposals_and_reraises(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0])

    def on_prop(frame: int, lab: FrameLabel) -> None:
        if frame == 9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        s.retrack(t, 0, preset=PRESET, on_proposal=on_prop)
    (info,) = s.runs(t)
    assert info.cancelled and info.complete and info.frames == 9
    assert not list((s.root / "runs").glob(".*.part"))
    assert [f for f, lab in enumerate(s.labels(t)) if lab.source is BoxSource.PROPOSAL] == list(range(1, 10))


def test_remove_track_is_undoable(clip) -> None:
    s, t, gt = clip
    s.set_box(t, 0, gt[0])
    s.retrack(t, 0, preset=PRESET)
    before = s.labels(t)
    s.remove_track(t)
    assert s.tracks() == []
    assert s.undo()
    assert s.labels(t) == before


def test_keyframe_made_during_a_run_stops_its_proposals_there(clip) -> None:
    """A reviewer corrects frame 20 while a run from 0 is still tracking: frames after 20 were
    tracked from the run's own (uncorrected) box at 20, so they must not become proposals, as
    if the keyframe had been there when the run started (the retrack stops at keyframes)."""
    s, t, gt = clip
    s.set_box(t, 0, gt[0], reviewer="ann")
    fix = Box(gt[20].x + 4, gt[20].y + 2, gt[20].w, gt[20].h)

    def on_proposal(f: int, lab: FrameLabel) -> None:
        if f == 5:
            s.set_box(t, 20, fix, reviewer="bob")  # the other reviewer, mid-run

    run_id = s.retrack(t, 0, preset=PRESET, on_proposal=on_proposal)
    labs = s.labels(t)
    assert labs[20].box == fix and labs[20].source is BoxSource.CORRECTED
    assert all(labs[f].run_id == run_id for f in range(1, 20))
    assert all(labs[f].source is BoxSource.NONE for f in range(21, 40)), [labs[f].source for f in range(21, 40)]


def test_drop_beyond_new_keys_two_passes_keep_their_own_side() -> None:
    from drotrack_annotate.session import drop_beyond_new_keys

    b0, b9 = Box(0, 0, 10, 10), Box(90, 0, 10, 10)
    passes = plan_passes(10, 0, b0, [9], {9: b9}, "both")  # frames 1..8, forward from 0, backward from 9
    fwd = {f: FrameLabel(f, Box(f, 0, 10, 10), source=BoxSource.PROPOSAL) for f in range(1, 9)}
    bwd = {f: FrameLabel(f, Box(f + 50, 0, 10, 10), source=BoxSource.PROPOSAL) for f in range(1, 9)}
    blended = {f: FrameLabel(f, Box(f + 25, 0, 10, 10), source=BoxSource.PROPOSAL) for f in range(1, 9)}
    assert drop_beyond_new_keys(passes, [fwd, bwd], blended, {0, 9}) == blended  # no new keyframe
    got = drop_beyond_new_keys(passes, [fwd, bwd], blended, {0, 9, 5})
    # Frames 1..4 only the forward pass reached validly, 6..8 only the backward one; 5 is the key.
    assert got == {**{f: fwd[f] for f in range(1, 5)}, **{f: bwd[f] for f in range(6, 9)}}


def test_between_retracks_only_the_span_after_the_frame_both_ways() -> None:
    """``between`` (the UI's B): forward from the frame and backward from the next keyframe,
    paired for blending, and nothing before the frame (``both`` also re-proposes that side)."""
    from drotrack_annotate.session_plan import plan_passes
    from drotrack_annotate.types import Box

    box = Box(10, 10, 20, 20)
    keys, boxes = [2, 8, 14], {2: box, 8: box, 14: box}
    between = plan_passes(20, 8, box, keys, boxes, "between")
    assert [(p.direction, p.init_frame, p.frames) for p in between] == [
        ("forward", 8, tuple(range(9, 14))), ("backward", 14, tuple(range(13, 8, -1)))]
    assert between[0].partner == 1 and between[1].partner == 0
    both = plan_passes(20, 8, box, keys, boxes, "both")
    assert {f for p in both for f in p.frames} == set(range(3, 8)) | set(range(9, 14))
    # No keyframe after: one way, as ``forward`` would.
    assert [p.frames for p in plan_passes(20, 14, box, keys, boxes, "between")] == [tuple(range(15, 20))]
