"""A session is data from elsewhere: links planted in it, a deleted lock, leftovers, durability.

Every test builds a real session (frames written by the ingest writer), plants what an
attacker or an accident would, and checks the files outside the session afterwards, byte for
byte: nothing outside is truncated, written or created.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from drotrack_annotate.errors import StoreError
from drotrack_annotate.fileio import SymlinkRefused, open_under
from drotrack_annotate.session import Session
from drotrack_annotate.store.journal import JOURNAL_NAME
from drotrack_annotate.types import Box
from tests.sessionkit import make_session


@pytest.fixture()
def labelled(tmp_path: Path) -> Path:
    """A session with one track, a keyframe, a run and one unfolded journal edit."""
    root, boxes = make_session(tmp_path / "s.session", n=12)
    with Session.open(root, autosave_s=None) as s:
        t = s.add_track("boat", reviewer="ann")
        s.set_box(t, 0, boxes[0], reviewer="ann")
        s.retrack(t, 0, preset="angular")
    s = Session.open(root, autosave_s=None)
    s.set_box(1, 5, boxes[5], reviewer="ann")
    s._release()  # as if killed: the edit stays in the journal
    return root


@pytest.fixture()
def outside(tmp_path: Path) -> Path:
    d = tmp_path / "outside"
    d.mkdir()
    (d / "victim.txt").write_text("precious one-line file\n")
    return d


def _tree(d: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(d)): (None if p.is_dir() else p.read_bytes()) for p in sorted(d.rglob("*"))}


def _plant(root: Path, name: str, target: Path) -> None:
    p = root / name
    if p.is_dir() and not p.is_symlink():
        for q in p.iterdir():
            q.unlink()
        p.rmdir()
    elif os.path.lexists(p):
        p.unlink()
    p.symlink_to(target)


# Each file a writable session writes, as a link to an existing file, a dangling one and a folder.
PLANTS = [
    (".lock", "victim.txt"),
    (".lock", "new-lock"),
    (JOURNAL_NAME, "victim.txt"),
    (JOURNAL_NAME, "new-journal"),
    (f"{JOURNAL_NAME}.torn", "victim.txt"),
    (f"{JOURNAL_NAME}.tmp", "victim.txt"),
    ("annotations.mcap", "victim.txt"),
    ("runs", "."),
]


@pytest.mark.parametrize(("name", "target"), PLANTS, ids=[f"{n}->{t}" for n, t in PLANTS])
@pytest.mark.parametrize("read_only", [False, True], ids=["write", "read"])
def test_a_planted_link_is_refused_and_nothing_outside_changes(
    labelled: Path, outside: Path, name: str, target: str, read_only: bool
) -> None:
    if name == f"{JOURNAL_NAME}.torn":  # the torn copy is written when the journal has a torn tail
        with open(labelled / JOURNAL_NAME, "ab") as fh:
            fh.write(b'{"v":1,"seq":99,"id":"x"')
    _plant(labelled, name, outside / target if target != "." else outside)
    before = _tree(outside)
    with pytest.raises(SymlinkRefused, match=f"{name}: is a symbolic link"):
        Session.open(labelled, read_only=read_only, autosave_s=None)
    assert _tree(outside) == before


def test_a_link_inside_runs_is_refused(labelled: Path, outside: Path) -> None:
    (labelled / "runs" / ".x-t1-000000.mcap.part").symlink_to(outside / "victim.txt")
    before = _tree(outside)
    with pytest.raises(SymlinkRefused, match="x-t1-000000.mcap.part: is a symbolic link"):
        Session.open(labelled, autosave_s=None)
    assert _tree(outside) == before


def test_links_planted_after_open_are_not_followed_by_any_write(labelled: Path, outside: Path) -> None:
    """The check on open is not the guard: every write opens its path without following links
    (O_NOFOLLOW through folder descriptors), so a link made while the session is open fails too."""
    s = Session.open(labelled, autosave_s=None)
    try:
        _plant(labelled, "runs", outside)
        before = _tree(outside)
        with pytest.raises(SymlinkRefused, match="runs: is a symbolic link"):
            s.retrack(1, 5, preset="angular")
        s._journal.close()  # the next append reopens the journal by name
        _plant(labelled, JOURNAL_NAME, outside / "victim.txt")
        with pytest.raises(SymlinkRefused, match=f"{JOURNAL_NAME}: is a symbolic link"):
            s.set_box(1, 7, Box(10, 10, 20, 20), reviewer="ann")
        assert s.label(1, 7).box != Box(10, 10, 20, 20)  # refused before it was applied
        s._journal.rewrite([])  # rename replaces the link itself: the target keeps its bytes
        assert not (labelled / JOURNAL_NAME).is_symlink()
        _plant(labelled, "annotations.mcap", outside / "victim.txt")
        s.save()  # the fold replaces the link itself by a file: the target is untouched
        assert not (labelled / "annotations.mcap").is_symlink()
        assert _tree(outside) == before
    finally:
        s._release()


def test_open_under_refuses_every_link_component(tmp_path: Path) -> None:
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    (tmp_path / "real" / "f").write_text("x")
    (tmp_path / "flink").symlink_to(tmp_path / "real" / "f")
    for rel in ("link/f", "flink", "link/new"):
        with pytest.raises(SymlinkRefused, match=rel.split("/")[0]):
            os.close(open_under(tmp_path, rel, os.O_RDWR | os.O_CREAT))
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["f"]
    with pytest.raises(ValueError):
        open_under(tmp_path, "../escape", os.O_RDONLY)


# --------------------------------------------------------------------------------------------
# The writer lock
# --------------------------------------------------------------------------------------------
def test_deleting_the_lock_file_does_not_let_a_second_writer_in(labelled: Path) -> None:
    first = Session.open(labelled, autosave_s=None)
    try:
        assert (labelled / ".lock").read_text().strip() == str(os.getpid())
        (labelled / ".lock").unlink()  # what a user does with a "stale" lock file
        with pytest.raises(StoreError, match=r"open in another process.*deleting \.lock does not release it"):
            Session.open(labelled, autosave_s=None)
        first.set_box(1, 3, Box(5, 5, 20, 20), reviewer="ann")
    finally:
        first.close()
    with Session.open(labelled, autosave_s=None) as again:  # released with the holder
        assert again.label(1, 3).box == Box(5, 5, 20, 20)


def test_lock_message_names_the_holder_and_what_to_do(labelled: Path) -> None:
    first = Session.open(labelled, autosave_s=None)
    try:
        with pytest.raises(StoreError) as e:
            Session.open(labelled, autosave_s=None)
        msg = str(e.value)
        assert f"pid {os.getpid()}" in msg and "read-only" in msg and "Ctrl-C" in msg
        with Session.open(labelled, read_only=True, autosave_s=None) as ro:  # readers are never locked out
            assert ro.label(1, 5).is_keyframe
    finally:
        first.close()


# --------------------------------------------------------------------------------------------
# Leftovers of killed saves
# --------------------------------------------------------------------------------------------
def test_stale_temporary_files_are_removed_on_a_writable_open_only(labelled: Path, outside: Path) -> None:
    stale = [labelled / ".annotations.mcap.abc123.tmp", labelled / ".annotations.mcap.zz_9.tmp",
             labelled / f"{JOURNAL_NAME}.tmp", labelled / "runs" / ".r-t1-aaaaaa.mcap.mcap.recover"]
    for p in stale:
        p.write_bytes(b"half a save")
    mine = labelled / "notes.tmp"  # not ours: kept
    mine.write_text("user file")
    link = labelled / ".annotations.mcap.link.tmp"
    link.symlink_to(outside / "victim.txt")  # ours by name: the link goes, never its target
    before = _tree(outside)
    with Session.open(labelled, read_only=True, autosave_s=None):
        assert all(p.exists() for p in stale)  # a reader writes nothing
    with Session.open(labelled, autosave_s=None):
        pass
    assert not any(os.path.lexists(p) for p in [*stale, link])
    assert mine.read_text() == "user file" and _tree(outside) == before


# --------------------------------------------------------------------------------------------
# Durability: the journal line is fsynced before the edit call returns
# --------------------------------------------------------------------------------------------
def test_an_edit_returns_only_after_its_journal_line_is_fsynced(labelled: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    s = Session.open(labelled, autosave_s=None)
    try:
        events: list[tuple[str, int, bytes]] = []
        real_write, real_fsync = os.write, os.fsync

        def write(fd: int, data) -> int:
            events.append(("write", fd, bytes(data)))
            return real_write(fd, data)

        def fsync(fd: int) -> None:
            events.append(("fsync", fd, b""))
            real_fsync(fd)

        monkeypatch.setattr(os, "write", write)
        monkeypatch.setattr(os, "fsync", fsync)
        s.set_box(1, 8, Box(30, 30, 20, 20), reviewer="ann")
        seq = s.last_seq
        monkeypatch.undo()
        (k, (_, fd, line)) = next((k, e) for k, e in enumerate(events) if e[0] == "write" and f'"seq":{seq},'.encode() in e[2])
        assert line.endswith(b"\n")
        assert os.path.samefile(f"/proc/self/fd/{fd}", labelled / JOURNAL_NAME)
        assert ("fsync", fd, b"") in events[k + 1 :], "the journal line was not fsynced before set_box returned"
    finally:
        s._release()


def test_an_edit_whose_fsync_fails_is_not_applied(labelled: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    s = Session.open(labelled, autosave_s=None)
    try:
        before = s.label(1, 9)

        def failing_fsync(fd: int) -> None:
            raise OSError(5, "Input/output error")

        monkeypatch.setattr(os, "fsync", failing_fsync)
        with pytest.raises(OSError):
            s.set_box(1, 9, Box(30, 30, 20, 20), reviewer="ann")
        monkeypatch.undo()
        assert s.label(1, 9) == before
        assert b'"f":9' not in (labelled / JOURNAL_NAME).read_bytes()  # the unacknowledged line was cut off
    finally:
        s._release()


def test_the_journal_catches_a_second_writer_that_got_past_the_lock(labelled: Path) -> None:
    """A writer the lock cannot stop (another machine on a network share, an old version)
    appends to the journal: the next edit of this session is refused, not interleaved."""
    s = Session.open(labelled, autosave_s=None)
    try:
        s.set_box(1, 2, Box(5, 5, 20, 20), reviewer="ann")
        with open(labelled / JOURNAL_NAME, "ab") as fh:  # the other writer's line
            fh.write(b'{"v":1,"seq":99,"id":"other","op":"clear","rev":"x","time":0,"changes":[]}\n')
        before = s.label(1, 3)
        with pytest.raises(StoreError, match="another process wrote to the journal"):
            s.set_box(1, 3, Box(6, 6, 20, 20), reviewer="ann")
        assert s.label(1, 3) == before
    finally:
        s._release()


def test_a_journal_deleted_while_open_refuses_edits_and_save_keeps_everything(labelled: Path) -> None:
    s = Session.open(labelled, autosave_s=None)
    s.set_box(1, 2, Box(5, 5, 20, 20), reviewer="ann")
    (labelled / JOURNAL_NAME).unlink()
    with pytest.raises(StoreError, match="deleted or replaced"):
        s.set_box(1, 3, Box(6, 6, 20, 20), reviewer="ann")
    s.save()  # the fold writes what the session holds, and a fresh journal starts
    s.set_box(1, 4, Box(7, 7, 20, 20), reviewer="ann")
    s._release()  # as if killed: the new edit must be in the new journal
    with Session.open(labelled, autosave_s=None) as again:
        assert again.label(1, 2).box == Box(5, 5, 20, 20) and again.label(1, 4).box == Box(7, 7, 20, 20)
        assert again.label(1, 3).box != Box(6, 6, 20, 20)
