"""Undo and redo with several reviewers, and the bounded history behind them.

The rules: a reviewer's undo/redo takes back only their own newest edit, only while nobody
has changed its cells since (otherwise it is refused, saying whose edit is in the way); a
withdrawn box never comes back as reviewed; one reviewer's new edit never ends another's redo
chain. All of it holds the same after a reopen (the stacks are rebuilt from the history).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from drotrack_annotate import session_history
from drotrack_annotate.session import Session, UndoBlocked
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState
from tests.sessionkit import make_session

A, B, C = Box(1, 1, 10, 10), Box(20, 20, 10, 10), Box(40, 40, 10, 10)


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    return make_session(tmp_path / "s", n=30)[0]


@pytest.fixture()
def sess(root: Path) -> Session:
    s = Session.create(root, autosave_s=None)
    yield s
    s.close()


def _reopen(s: Session) -> Session:
    s.close()
    return Session.open(s.root, autosave_s=None)


def test_the_reported_case_ana_undoes_under_bobs_box_then_bob_undoes(sess: Session) -> None:
    """Issue 13 item 7: ana's undo after bob redrew 'reported Undone and changed nothing', then
    bob's undo brought ana's withdrawn box back as a reviewed keyframe."""
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 5, A, reviewer="ana")
    sess.set_box(t, 5, B, reviewer="bob")
    n_hist = len(sess.history())
    with pytest.raises(UndoBlocked) as e:
        sess.undo(reviewer="ana")
    assert "track 1 frame 5" in str(e.value) and "bob changed it since (set_box)" in str(e.value)
    assert sess.label(t, 5).box == B and len(sess.history()) == n_hist  # nothing changed, nothing journalled
    assert sess.can_undo("ana")  # still hers to undo, once bob's edit is out of the way
    assert sess.undo(reviewer="bob")
    assert sess.label(t, 5).box == A and sess.label(t, 5).reviewer == "ana"  # never withdrawn: legitimately back
    assert sess.undo(reviewer="ana")
    assert sess.label(t, 5).source is BoxSource.NONE and not sess.keyframes(t)


def test_a_withdrawn_box_never_comes_back_as_reviewed(sess: Session) -> None:
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 5, A, reviewer="ana")
    assert sess.undo(reviewer="ana")  # ana withdraws her box
    sess.set_box(t, 5, B, reviewer="bob")
    assert sess.undo(reviewer="bob")
    assert sess.label(t, 5).box is None and sess.keyframes(t) == []
    s2 = _reopen(sess)
    try:
        assert s2.label(t, 5).box is None
        # Ana's redo would bring A back over bob's undo of B: allowed only because the cell is
        # exactly what her undo left (empty), and it is her own box.
        assert s2.redo(reviewer="ana") and s2.label(t, 5).box == A
    finally:
        s2.close()


def test_redo_is_refused_when_someone_changed_the_cells_since(sess: Session) -> None:
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 5, A, reviewer="ana")
    sess.undo(reviewer="ana")
    sess.set_box(t, 5, B, reviewer="bob")
    with pytest.raises(UndoBlocked, match="cannot redo ana's undo of set_box on track 1 frame 5: bob changed it since"):
        sess.redo(reviewer="ana")
    assert sess.label(t, 5).box == B
    assert sess.can_redo("ana")  # bob's edit did not end ana's redo chain


def test_one_reviewers_new_edit_keeps_the_others_redo_chain(sess: Session) -> None:
    """Issue 16: 'any new edit wiping every reviewer's redo chain' went unnoticed."""
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 1, A, reviewer="ana")
    sess.set_box(t, 2, B, reviewer="ana")
    assert sess.undo("ana") and sess.undo("ana")
    sess.set_box(t, 9, C, reviewer="bob")  # elsewhere
    sess.accept_range(t, 20, 22, reviewer="bob")
    assert sess.can_redo("ana") and not sess.can_redo("bob")
    assert sess.redo("ana") and sess.label(t, 1).box == A
    sess.set_box(t, 12, C, reviewer="ana")  # her own new edit ends her own chain
    assert not sess.can_redo("ana")
    assert sess.keyframes(t) == [1, 9, 12]


def test_undo_says_when_the_edit_in_the_way_is_your_own_undo_target(sess: Session) -> None:
    t = sess.add_track(reviewer="ana")
    sess.set_proposals(t, [FrameLabel(f, A, source=BoxSource.PROPOSAL, confidence=0.9) for f in range(10)],
                       op="retrack", reviewer="bob")
    sess.set_proposals(t, [FrameLabel(f, B, source=BoxSource.PROPOSAL, confidence=0.9) for f in range(5, 10)],
                       op="retrack", reviewer="ana")
    with pytest.raises(UndoBlocked, match=r"cannot undo bob's retrack on track 1 frame 5: ana changed it since \(retrack\); ask ana"):
        sess.undo("bob")
    assert sess.undo("ana") and sess.label(t, 7).box == A
    assert sess.undo("bob") and sess.label(t, 7).box is None


def test_a_reviewer_name_none_undoes_the_newest_edit_with_the_same_rule(sess: Session) -> None:
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 3, A, reviewer="ana")
    sess.set_state(t, 3, FrameState.OCCLUDED, reviewer="bob")
    assert sess.undo() and sess.label(t, 3).state is FrameState.PRESENT  # bob's, the newest
    assert sess.undo() and sess.label(t, 3).box is None  # then ana's


def test_the_rules_hold_after_a_reopen(sess: Session) -> None:
    t = sess.add_track(reviewer="ana")
    sess.set_box(t, 5, A, reviewer="ana")
    sess.set_box(t, 5, B, reviewer="bob")
    sess.set_box(t, 6, A, reviewer="ana")
    sess.undo("ana")  # frame 6
    s2 = _reopen(sess)
    try:
        with pytest.raises(UndoBlocked, match="bob"):
            s2.undo("ana")  # frame 5 under bob's box
        assert s2.can_redo("ana") and s2.redo("ana") and s2.label(t, 6).box == A
    finally:
        s2.close()


# --------------------------------------------------------------------------------------------
# History compaction: bounded undo depth, so saves and opens do not grow with past runs
# --------------------------------------------------------------------------------------------
def _retrack_like(s: Session, t: int, box: Box, reviewer: str = "ana") -> None:
    s.set_proposals(t, [FrameLabel(f, box, source=BoxSource.PROPOSAL, confidence=0.8) for f in range(1, len(s))],
                    op="retrack", reviewer=reviewer)


def test_history_keeps_at_most_history_cells_values_and_old_edits_are_not_undoable(
        root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(session_history, "HISTORY_CELLS", 100)  # 29 cells per re-track: 3 fit
    s = Session.create(root, autosave_s=None)
    t = s.add_track(reviewer="ana")
    s.set_box(t, 0, A, reviewer="ana")
    for k in range(8):
        _retrack_like(s, t, Box(1 + k, 1, 10, 10))
    hist = s.history()
    assert len(hist) == 10  # every edit stays in the history (who, what, when)...
    kept = sum(len(e.changes) for e in hist)
    assert kept <= 100 + 29 and all(e.forgotten == 29 for e in hist[2:6])  # ...but only the newest values
    assert [e.op for e in hist if not e.changes and e.forgotten] == ["add_track", "set_box", *["retrack"] * 5]
    undone = 0
    while s.undo("ana"):
        undone += 1
    # The undo depth: 3 re-tracks fit; each undo's own cells count too, so the first undo
    # pushes the oldest kept re-track out of the budget.
    assert undone == 2
    assert s.label(t, 5).box == Box(6, 1, 10, 10) and s.keyframes(t) == [0]
    s.close()
    with Session.open(root, autosave_s=None) as s2:  # the fold holds the compacted history
        assert len(s2.history()) == 12 and sum(len(e.changes) for e in s2.history()) <= 100 + 29
        assert not s2.can_undo("ana") and s2.can_redo("ana")
        assert s2.label(t, 5).box == Box(6, 1, 10, 10)


def test_a_single_edit_larger_than_the_budget_stays_undoable(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(session_history, "HISTORY_CELLS", 10)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track(reviewer="ana")
        _retrack_like(s, t, A)
        assert s.undo("ana") and s.label(t, 3).box is None


def test_info_reads_run_summaries_not_run_files(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``info`` lists runs from each file's summary; it never decodes a run's messages."""
    from drotrack_annotate.session import labelling_info
    from drotrack_annotate.store import runs

    with Session.create(root, autosave_s=None) as s:
        t = s.add_track(reviewer="ana")
        s.set_box(t, 0, Box(8, 51, 28, 28), reviewer="ana")
        s.retrack(t, 0, preset="angular")
        s.retrack(t, 0, preset="angular")

    def no_decode(path):
        raise AssertionError(f"info decoded {path}")

    monkeypatch.setattr(runs, "read_run", no_decode)
    monkeypatch.setattr(runs, "scan", no_decode)
    info = labelling_info(root)
    assert len(info["runs"]) == 2 and all(r["proposals"] == 29 for r in info["runs"].values())
