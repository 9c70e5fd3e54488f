"""The power-cut promise: an edit is on the disk (fsynced) before the call that made it returns.

A crash test cannot show it (the page cache survives a kill -9), so the system calls are
watched instead: ``os.fsync`` is wrapped to record, for every call, which file it synced and
how many bytes that file held. An acknowledged edit is durable when the journal was fsynced
after its line was written, before the edit call returned. Without the fsync, or with it
before the write, these tests fail.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from drotrack_annotate.session import Session
from drotrack_annotate.store.journal import Journal, read_journal
from drotrack_annotate.types import Box, FrameState
from tests.sessionkit import make_session


class FsyncLog:
    """Every os.fsync: (the file's path, its size at that moment)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls: list[tuple[str, int]] = []
        real = os.fsync

        def fsync(fd: int) -> None:
            real(fd)  # record only what really reached the disk
            path = os.readlink(f"/proc/self/fd/{fd}")
            self.calls.append((path, os.fstat(fd).st_size))

        monkeypatch.setattr(os, "fsync", fsync)

    def synced_size(self, path: Path) -> int | None:
        """The size of ``path`` at its last fsync (None: never fsynced)."""
        sizes = [size for p, size in self.calls if p == str(path.resolve())]
        return sizes[-1] if sizes else None

    def synced(self, path: Path) -> bool:
        return any(p == str(path.resolve()) for p, _ in self.calls)


def test_each_append_is_fsynced_whole_before_it_returns(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "journal.jsonl"
    log = FsyncLog(monkeypatch)
    j = Journal(path)
    for k in range(1, 4):
        j.append({"v": 1, "seq": k, "op": "x"})
        assert log.synced_size(path) == path.stat().st_size, f"append {k} returned before its line was fsynced"
    assert log.synced(tmp_path), "the journal's creation was made durable (its folder fsynced)"
    j.close()


def test_every_session_edit_is_durable_when_it_returns(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root, gt = make_session(tmp_path / "s", n=10)
    s = Session.create(root, autosave_s=None)
    journal = root / "journal.jsonl"
    log = FsyncLog(monkeypatch)
    edits = [
        lambda: s.add_track("boat", reviewer="ann"),
        lambda: s.set_box(1, 2, gt[2], reviewer="ann"),
        lambda: s.set_state(1, 3, FrameState.ABSENT, reviewer="ann"),
        lambda: s.set_box(1, 4, Box(1, 2, 30, 30), reviewer="bob"),
        lambda: s.undo("bob"),
    ]
    for k, edit in enumerate(edits, 1):
        before = journal.stat().st_size if journal.exists() else 0
        edit()
        size = journal.stat().st_size
        assert size > before, f"edit {k} wrote nothing to the journal"
        assert log.synced_size(journal) == size, f"edit {k} returned before the journal was fsynced"
    # What was fsynced is the whole story: every edit is in the journal as read back.
    assert len(read_journal(journal).records) == len(edits)
    s.close()


def test_rewrite_syncs_the_new_file_before_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    for k in range(1, 4):
        j.append({"v": 1, "seq": k, "op": "x"})
    log = FsyncLog(monkeypatch)
    j.rewrite([{"v": 1, "seq": 3, "op": "x"}])
    tmp = str((tmp_path / "journal.jsonl.tmp").resolve())
    # The temporary file is fsynced full (the size of the kept record), then the folder
    # after the rename: a crash leaves either journal, never an empty one.
    assert (tmp, path.stat().st_size) in log.calls
    assert log.calls[-1][0] == str(tmp_path.resolve()), "the rename made durable last"
    assert [r["seq"] for r in read_journal(path).records] == [3]
    j.close()


def test_truncate_and_repair_are_synced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    j.append({"v": 1, "seq": 1, "op": "x"})
    with open(path, "ab") as fh:
        fh.write(b'{"v":1,"seq":2,"op":"torn')
    log = FsyncLog(monkeypatch)
    r = read_journal(path)
    j.repair(r)
    assert log.synced_size(path) == r.valid_bytes == path.stat().st_size
    torn = tmp_path / "journal.jsonl.torn"
    assert log.synced_size(torn) == torn.stat().st_size > 0
    j.truncate()
    assert log.synced_size(path) == 0 == path.stat().st_size
    j.close()
