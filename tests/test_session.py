"""Session model: tracks, keyframes, proposals, undo/redo, persistence, multi-client rules."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, SeekingReader

from drotrack_annotate.errors import InputError, SourceError, StoreError
from drotrack_annotate.session import UndoBlocked, Session
from drotrack_annotate.store.annotations import ANNOTATIONS_KIND
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from tests.sessionkit import make_session


@pytest.fixture()
def sess(tmp_path: Path):
    root, boxes = make_session(tmp_path / "s", n=30)
    s = Session.create(root, autosave_s=None)
    yield s
    s.close()


def _prop(frame: int, box: Box | None, conf: float = 0.9) -> FrameLabel:
    return FrameLabel(frame, box, source=BoxSource.PROPOSAL, confidence=conf, status=TrackStatus.TRACKING, run_id="r1")


def test_create_open_and_empty_track(sess: Session) -> None:
    assert len(sess) == 30 and sess.info.width == 160
    assert sess.tracks() == []
    t = sess.add_track("car", reviewer="ann")
    assert t == 1 and sess.tracks()[0].label == "car"
    labs = sess.labels(t)
    assert len(labs) == 30 and all(lab.source is BoxSource.NONE and lab.box is None for lab in labs)
    assert sess.keyframes(t) == []
    with pytest.raises(StoreError, match="already a labelling session"):
        Session.create(sess.root)


def test_ingest_ground_truth_becomes_track_1_imported(tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "s", n=12, gt=True)
    with Session.create(root, autosave_s=None) as s:
        assert [t.track_id for t in s.tracks()] == [1]
        labs = s.labels(1)
        assert [lab.box for lab in labs] == boxes
        assert all(lab.source is BoxSource.IMPORTED and not lab.is_keyframe for lab in labs)
        assert s.keyframes(1) == []
        assert not s.can_undo()  # the ingest's ground truth is not an undoable edit
    # Reopening does not import it twice.
    with Session.open(root, autosave_s=None) as s:
        assert len(s.tracks()) == 1 and len(s.history()) == 1


def test_keyframes_override_proposals_and_clear_restores(sess: Session) -> None:
    t = sess.add_track()
    assert sess.set_proposals(t, [_prop(f, Box(10 + f, 10, 20, 20)) for f in range(30)]) == 30
    sess.set_box(t, 4, Box(1, 2, 30, 40), reviewer="ann")
    lab = sess.label(t, 4)
    assert lab.source is BoxSource.CORRECTED and lab.box == Box(1, 2, 30, 40) and lab.reviewer == "ann"
    assert sess.proposal(t, 4).box == Box(14, 10, 20, 20)  # the proposal is kept under it
    acc = sess.accept(t, 9, reviewer="bob")
    assert acc.source is BoxSource.ACCEPTED and acc.box == Box(19, 10, 20, 20) and acc.confidence == 0.9
    sess.set_state(t, 12, FrameState.ABSENT, reviewer="ann")
    assert sess.label(t, 12).box is None and sess.label(t, 12).state is FrameState.ABSENT
    occ = sess.set_state(t, 13, FrameState.OCCLUDED, reviewer="ann")
    assert occ.box == Box(23, 10, 20, 20) and occ.is_keyframe
    assert sess.keyframes(t) == [4, 9, 12, 13]
    # New proposals never overwrite keyframes.
    assert sess.set_proposals(t, [_prop(f, Box(50, 50, 10, 10)) for f in range(30)]) == 26
    assert sess.label(t, 4).box == Box(1, 2, 30, 40) and sess.label(t, 5).box == Box(50, 50, 10, 10)
    sess.clear(t, 4, reviewer="ann")
    assert sess.label(t, 4).source is BoxSource.PROPOSAL and 4 not in sess.keyframes(t)
    s = sess.summary()["tracks"][0]
    assert (s["keyframes"], s["accepted"], s["corrected"], s["proposed"], s["absent"]) == (3, 1, 2, 27, 1)
    assert s["reviewed_fraction"] == pytest.approx(3 / 30)


@pytest.mark.parametrize(
    "box, match",
    [
        (Box(0, 0, 0, 10), "zero size"),
        (Box(500, 500, 10, 10), "outside"),
    ],
)
def test_bad_boxes_refused(sess: Session, box: Box, match: str) -> None:
    t = sess.add_track()
    with pytest.raises(InputError, match=match):
        sess.set_box(t, 0, box)
    assert sess.keyframes(t) == []


def test_bad_track_frame_and_accept_refused(sess: Session) -> None:
    t = sess.add_track()
    with pytest.raises(InputError, match="no track 7"):
        sess.label(7, 0)
    with pytest.raises(InputError, match="out of range"):
        sess.set_box(t, 30, Box(1, 1, 5, 5))
    with pytest.raises(InputError, match="no proposal to accept"):
        sess.accept(t, 0)
    with pytest.raises(InputError, match="no box"):
        sess.set_state(t, 0, FrameState.OCCLUDED)
    with pytest.raises(InputError, match="non-empty"):
        sess.add_track("  ")


def test_box_partly_outside_is_clipped(sess: Session) -> None:
    t = sess.add_track()
    lab = sess.set_box(t, 0, Box(150, 100, 20, 40))
    assert lab.box == Box(150, 100, 10, 20)


def test_undo_redo_every_edit(sess: Session) -> None:
    t = sess.add_track(reviewer="ann")
    sess.set_proposals(t, [_prop(f, Box(10, 10, 20, 20)) for f in range(30)], reviewer="ann")
    sess.set_box(t, 3, Box(1, 1, 9, 9), reviewer="ann")
    sess.set_box(t, 3, Box(2, 2, 9, 9), reviewer="ann")
    sess.accept(t, 5, reviewer="ann")
    sess.set_state(t, 6, FrameState.OUT_OF_VIEW, reviewer="ann")
    sess.clear(t, 5, reviewer="ann")
    snapshots = []
    while True:
        snapshots.append(sess.labels(t) if sess.tracks() else None)
        if not sess.undo():
            break
    assert sess.tracks() == [] and not sess.can_undo()
    # 7 edits undone (clear, set_state, accept, set_box x2, proposals, add_track).
    assert len(snapshots) == 8
    redone = [None]
    while sess.redo():
        redone.append(sess.labels(t))
    assert redone == list(reversed(snapshots))
    assert sess.label(t, 3).box == Box(2, 2, 9, 9) and sess.label(t, 6).state is FrameState.OUT_OF_VIEW
    # A new edit ends the redo chain.
    sess.undo()
    sess.set_box(t, 7, Box(3, 3, 9, 9), reviewer="ann")
    assert not sess.can_redo()


def test_undo_per_reviewer_and_last_writer_wins(sess: Session) -> None:
    t = sess.add_track(reviewer="ann")
    sess.set_box(t, 1, Box(1, 1, 10, 10), reviewer="ann")
    sess.set_box(t, 2, Box(2, 2, 10, 10), reviewer="bob")
    sess.set_box(t, 1, Box(5, 5, 10, 10), reviewer="bob")  # bob overwrites ann's frame 1
    # Ann's newest edit is under bob's: her undo is refused, naming him, and changes nothing.
    with pytest.raises(UndoBlocked, match="bob changed it since"):
        sess.undo(reviewer="ann")
    assert sess.label(t, 1).box == Box(5, 5, 10, 10)
    assert sess.label(t, 2).box == Box(2, 2, 10, 10)
    hist = sess.history(t, 1)
    assert [(e.op, e.reviewer) for e in hist] == [("set_box", "ann"), ("set_box", "bob")]
    assert sess.undo(reviewer="bob")  # bob's frame-1 box goes, back to ann's (which she never withdrew)
    assert sess.label(t, 1).box == Box(1, 1, 10, 10)
    assert sess.undo(reviewer="ann")  # now hers is on top again
    assert sess.label(t, 1).box is None


def test_persistence_fold_and_journal_replay(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s", n=20)
    s = Session.create(root, autosave_s=None)
    t = s.add_track("boat", reviewer="ann")
    s.set_box(t, 2, Box(3, 4, 20, 20), reviewer="ann")
    s.save()
    assert (root / "journal.jsonl").stat().st_size == 0
    s.set_box(t, 8, Box(5, 6, 20, 20), reviewer="bob")  # journal only
    s.undo(reviewer="ann")  # undo survives reopen too
    s._release()  # simulate a process end without save
    with Session.open(root, autosave_s=None) as s2:
        assert s2.replayed == 2
        assert s2.keyframes(t) == [8] and s2.label(t, 8).reviewer == "bob"
        assert s2.redo(reviewer="ann") and s2.keyframes(t) == [2, 8]
        assert [e.op for e in s2.history()] == ["add_track", "set_box", "set_box", "undo", "redo"]
    # The fold is a finished MCAP that the mcap library's own readers read.
    with open(root / "annotations.mcap", "rb") as fh:
        r = SeekingReader(fh)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta[ANNOTATIONS_KIND]["last_seq"] == "5"
        topics = {ch.topic for ch in r.get_summary().channels.values()}
        assert {"/drotrack/labels", "/drotrack/edits", "/drotrack/annotations"} <= topics
    with open(root / "annotations.mcap", "rb") as fh:
        n = sum(1 for _ in NonSeekingReader(fh).iter_messages())
        assert n > 20


def test_crash_after_fold_before_truncate_does_not_double_apply(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s", n=10)
    s = Session.create(root, autosave_s=None)
    t = s.add_track()
    s.set_box(t, 1, Box(1, 1, 5, 5))
    journal = (root / "journal.jsonl").read_bytes()
    s.save()
    s._release()
    # Put the already-folded lines back, as if the crash hit between rename and truncate.
    (root / "journal.jsonl").write_bytes(journal)
    with Session.open(root, autosave_s=None) as s2:
        assert s2.replayed == 0 and len(s2.history()) == 2
        s2.set_box(t, 2, Box(1, 1, 5, 5))
        assert s2.history()[-1].seq == 3


def test_newer_format_refused(tmp_path: Path) -> None:
    from drotrack_annotate.store.annotations import Folded, write_annotations
    from drotrack_annotate.store import annotations as ann

    root, _ = make_session(tmp_path / "s", n=5)
    old = ann.FORMAT_VERSION
    ann.FORMAT_VERSION = 99
    try:
        write_annotations(root / "annotations.mcap", Folded(), fps=30.0, frame_count=5)
    finally:
        ann.FORMAT_VERSION = old
    with pytest.raises(StoreError, match="newer"):
        Session.open(root, autosave_s=None)


def test_second_writer_process_refused_read_only_allowed(sess: Session) -> None:
    import subprocess
    import sys

    code = "from drotrack_annotate.session import Session; import sys; Session.open(sys.argv[1])"
    r = subprocess.run([sys.executable, "-c", code, str(sess.root)], capture_output=True, text=True)
    assert r.returncode != 0 and "open in another process" in r.stderr
    sess.add_track("x")
    with Session.open(sess.root, read_only=True) as ro:
        assert [t.label for t in ro.tracks()] == ["x"]
        with pytest.raises(StoreError, match="read-only"):
            ro.add_track("y")


def test_not_a_session(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="no such session"):
        Session.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no frames.mcap"):
        Session.open(tmp_path / "empty")


def test_subscribe_and_threads(sess: Session) -> None:
    t = sess.add_track()
    seen: list[tuple[int, tuple[int, ...]]] = []
    lock = threading.Lock()

    def cb(track_id: int, frames: tuple[int, ...]) -> None:
        with lock:
            seen.append((track_id, frames))

    unsub = sess.subscribe(cb)

    def work(k: int) -> None:
        for f in range(k, 30, 4):
            sess.set_box(t, f, Box(f, k, 10, 10), reviewer=f"r{k}")

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sess.keyframes(t) == list(range(30))
    assert sorted(f for _, fr in seen for f in fr) == list(range(30))
    seqs = [e.seq for e in sess.history()]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    unsub()
    sess.set_box(t, 0, Box(1, 1, 4, 4))
    assert len(seen) == 30


def test_edits_during_a_fold_stay_in_the_journal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import drotrack_annotate.session_store as session_mod

    root, _ = make_session(tmp_path / "s", n=10)
    s = Session.create(root, autosave_s=None)
    t = s.add_track()
    s.set_box(t, 1, Box(1, 1, 5, 5))
    real = session_mod.write_annotations

    def slow_write(*a, **kw):  # another reviewer edits while the fold is being written
        th = threading.Thread(target=lambda: s.set_box(t, 2, Box(2, 2, 5, 5), reviewer="bob"))
        th.start()
        th.join(timeout=10)
        assert not th.is_alive(), "an edit blocked behind the fold"
        return real(*a, **kw)

    monkeypatch.setattr(session_mod, "write_annotations", slow_write)
    s.save()
    monkeypatch.setattr(session_mod, "write_annotations", real)
    lines = (root / "journal.jsonl").read_text().splitlines()
    assert len(lines) == 1 and '"seq":3' in lines[0]  # only the unfolded edit is left
    s._release()
    with Session.open(root, autosave_s=None) as s2:
        assert s2.keyframes(t) == [1, 2] and s2.replayed == 1


def test_session_folder_copied_elsewhere_opens(tmp_path: Path) -> None:
    import shutil

    root, _ = make_session(tmp_path / "a" / "s", n=10)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("kite")
        s.set_box(t, 3, Box(1, 2, 8, 8))
    s = Session.open(root, autosave_s=None)
    s.set_box(t, 4, Box(2, 2, 8, 8))  # unsaved: only in the journal
    s._release()
    dest = tmp_path / "elsewhere" / "copy"
    shutil.copytree(root, dest)
    shutil.rmtree(tmp_path / "a")
    with Session.open(dest, autosave_s=None) as s2:
        assert s2.tracks()[0].label == "kite" and s2.keyframes(t) == [3, 4]


def test_truncated_annotations_recovered_and_original_kept(tmp_path: Path) -> None:
    from drotrack_annotate.store.annotations import read_annotations

    root, _ = make_session(tmp_path / "s", n=400)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_proposals(t, [_prop(f, Box(f % 100, 1, 8, 8)) for f in range(400)])
        for f in range(0, 400, 2):
            s.set_box(t, f, Box(f % 100, 1, 8, 8))
    ann = root / "annotations.mcap"
    data = ann.read_bytes()
    # Cut the file (an interrupted copy) at growing lengths: what is recovered only grows and
    # is always counted against what the file should hold.
    cut = tmp_path / "cut.mcap"
    got = []
    for k in range(1, 10):
        cut.write_bytes(data[: len(data) * k // 10])
        f = read_annotations(cut)
        assert not f.complete and f"recovered {len(f.cells)} of 600 labels" in f.warnings[0]
        assert f.session["tracks"] == [{"id": t, "label": "object"}]  # kept in the metadata
        got.append((len(data) * k // 10, len(f.cells)))
    assert [n for _, n in got] == sorted(n for _, n in got)
    size, n = next((size, n) for size, n in got if 0 < n < 600)
    ann.write_bytes(data[:size])
    with Session.open(root, autosave_s=None) as s:
        assert any(f"recovered {n} of 600 labels" in w for w in s.warnings)
        assert sum(1 for lab in s.labels(t) if lab.source is not BoxSource.NONE) > 0
        kept = list(root.glob("annotations.damaged-*.mcap"))
        assert len(kept) == 1 and kept[0].read_bytes() == data[:size]


def test_annotations_overlay_at_frame_times(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s", n=12, fps=25.0)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 5, Box(1, 2, 8, 8))
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    with open(root / "frames.mcap", "rb") as fh:
        times = [m.log_time for _s, _c, m in SeekingReader(fh).iter_messages(topics=["/camera/image/compressed"])]
    with open(root / "annotations.mcap", "rb") as fh:
        anns = [(m.log_time, ImageAnnotations.FromString(m.data)) for _s, _c, m in SeekingReader(fh).iter_messages(topics=["/drotrack/annotations"])]
    assert [t for t, _ in anns] == times
    assert [len(a.points) for _, a in anns] == [1 if i == 5 else 0 for i in range(12)]
    ts = anns[5][1].points[0].timestamp
    assert ts.seconds * 10**9 + ts.nanos == times[5]


def test_listener_may_wait_on_another_thread_reading_the_session(sess: Session) -> None:
    t = sess.add_track()
    got: list[int] = []

    def cb(track_id: int, frames: tuple[int, ...]) -> None:
        # What a UI does: hand the redraw to another thread and wait for it.
        th = threading.Thread(target=lambda: got.append(len(sess.labels(track_id))))
        th.start()
        th.join(timeout=60)  # a deadlock, not a speed: the read takes milliseconds
        assert not th.is_alive(), "listener ran under the session lock"

    sess.subscribe(cb)
    sess.set_box(t, 1, Box(1, 1, 5, 5))
    sess.undo()
    assert got == [30, 30]


def test_interpolate_and_accept_range(sess: Session) -> None:
    t = sess.add_track()
    sess.set_box(t, 2, Box(0, 0, 10, 10))
    sess.set_box(t, 6, Box(40, 20, 30, 10))
    sess.set_state(t, 4, FrameState.ABSENT)
    with pytest.raises(InputError, match="need a box"):
        sess.interpolate(t, 2, 4)
    sess.clear(t, 4)
    assert sess.interpolate(t, 2) == 3
    labs = sess.labels(t)
    assert labs[4].box == Box(20, 10, 20, 10) and labs[4].source is BoxSource.INTERPOLATED
    assert labs[3].box == Box(10, 5, 15, 10) and labs[2].source is BoxSource.CORRECTED
    with pytest.raises(InputError, match="no keyframe after"):
        sess.interpolate(t, 6)
    assert sess.accept_range(t, 0, 30) == 3  # 3, 4, 5; keyframes and empty frames skipped
    assert sess.keyframes(t) == [2, 3, 4, 5, 6] and sess.label(t, 4).source is BoxSource.ACCEPTED
    assert sess.undo() and sess.keyframes(t) == [2, 6]  # one edit
