"""The review queue ranks real and injected failures first; reviewed frames drop out."""

from __future__ import annotations

from pathlib import Path

import pytest

from drotrack_annotate.review_queue import QueueItem, rank, score_frames
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus
from tests.sessionkit import make_session

HIDDEN = range(30, 36)


def _tracked(root: Path, **kw):  # type: ignore[no-untyped-def]
    root, gt = make_session(root, **kw)
    s = Session.create(root, autosave_s=None)
    t = s.add_track()
    s.set_box(t, 0, gt[0])
    s.retrack(t, 0, preset="angular")
    return s, t, gt


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory):
    s, t, gt = _tracked(tmp_path_factory.mktemp("q") / "s", n=60, hidden=HIDDEN)
    yield s, t, gt
    s.close()


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory):
    s, t, gt = _tracked(tmp_path_factory.mktemp("q") / "c", n=32)
    yield s, t, gt
    s.close()


def test_real_occlusion_heads_the_queue(tracked) -> None:
    s, t, gt = tracked
    top = s.queue(t, n=2)
    # The tracker's own doubt where the square vanishes / reappears puts those frames first.
    assert len(top) == 2, top
    assert top[0].frame in range(HIDDEN.start, HIDDEN.stop + 1), top
    assert any(r.startswith(("tracker", "low confidence", "forward-backward")) for r in top[0].reasons)


def test_injected_failures_ranked_first_and_reviewed_frames_drop_out(clean) -> None:
    s, t, gt = clean
    labs = s.labels(t)
    from drotrack_annotate.review_queue import box_iou

    assert min(box_iou(lab.box, g) for lab, g in zip(labs[1:], gt[1:], strict=True)) > 0.5  # a good run
    shifted = {8: (25, 0), 17: (0, -22)}
    injected = []
    for f, (dx, dy) in shifted.items():
        b = labs[f].box
        injected.append(FrameLabel(f, Box(b.x + dx, b.y + dy, b.w, b.h), source=BoxSource.PROPOSAL,
                                   confidence=labs[f].confidence, status=labs[f].status))
    b = labs[24].box
    injected.append(FrameLabel(24, Box(b.x, b.y, b.w * 1.8, b.h * 1.8), source=BoxSource.PROPOSAL,
                               confidence=labs[24].confidence, status=labs[24].status))
    s.set_proposals(t, injected, reviewer="qa")
    try:
        top = s.queue(t, n=3)
        assert {it.frame for it in top} == {8, 17, 24}, s.queue(t, n=6)
        assert any("centre jump" in r for it in top if it.frame == 8 for r in it.reasons)
        assert any("scale jump" in r for it in top if it.frame == 24 for r in it.reasons)
        # The frame after an outlier is not blamed for jumping back (in a queue that does
        # hold the outliers: an empty queue must not pass).
        everything = {it.frame for it in s.queue(t, n=None)}
        assert {8, 17, 24} <= everything and 9 not in everything
        # Reviewing a frame takes it, and only it, out of the queue.
        s.set_box(t, 8, gt[8], reviewer="qa")
        after = {it.frame for it in s.queue(t, n=None)}
        assert after == everything - {8}
    finally:
        s.undo("qa")
        s.undo("qa")


def test_score_frames_signals() -> None:
    box = Box(10, 10, 20, 20)
    labs = [FrameLabel(0, box, source=BoxSource.CORRECTED)]
    labs += [FrameLabel(f, box, source=BoxSource.PROPOSAL, confidence=0.95, status=TrackStatus.TRACKING) for f in range(1, 10)]
    labs[4] = FrameLabel(4, None, source=BoxSource.PROPOSAL, confidence=0.05, status=TrackStatus.LOST)
    labs[6] = FrameLabel(6, box, source=BoxSource.PROPOSAL, confidence=0.95, status=TrackStatus.TRACKING)
    items = score_frames(labs, {6: {"fb_error": 6.0}, 7: {"fb_iou": 0.1}}, track_id=3)
    by = {it.frame: it for it in items}
    assert 0 not in by and by[4].reasons[0] == "tracker lost the target"
    assert "forward-backward error 6.0 px" in by[6].reasons
    assert any("passes disagree" in r for r in by[7].reasons)
    ranked = rank(items, n=3)
    assert len(ranked) == 3 and [it.frame for it in ranked][:2] == [4, 7]
    assert all(isinstance(it, QueueItem) and it.track_id == 3 for it in ranked)
    assert [it.score for it in ranked] == sorted((it.score for it in ranked), reverse=True), "worst first"
    # Every frame with a signal ranks above every confident, consistent one.
    assert max(by[f].score for f in (1, 2, 3, 5, 8, 9)) < min(by[f].score for f in (4, 6, 7)), by
    # An imported box a confident tracker disagrees with is queued.
    imp = [FrameLabel(0, box, source=BoxSource.IMPORTED)]
    it = score_frames(imp, {0: {"prop_iou": 0.0, "prop_conf": 0.9}})[0]
    assert it.score > 1.0 and "imported box disagrees" in it.reasons[0]
