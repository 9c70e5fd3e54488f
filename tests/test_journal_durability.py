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


# -- edges found by mutation testing (benchmarks/MUTATION.md) --------------------------------
def test_a_journal_one_version_newer_is_refused_and_the_current_one_read(tmp_path: Path) -> None:
    from drotrack_annotate.errors import StoreError
    from drotrack_annotate.store.journal import JOURNAL_VERSION

    p = tmp_path / "journal.jsonl"
    p.write_text(f'{{"v":{JOURNAL_VERSION},"seq":1}}\n')
    assert [r["seq"] for r in read_journal(p).records] == [1]
    p.write_text(f'{{"v":{JOURNAL_VERSION + 1},"seq":1}}\n')
    with pytest.raises(StoreError, match="newer"):
        read_journal(p)


def test_a_missing_or_empty_journal_reads_as_nothing(tmp_path: Path) -> None:
    for r in (read_journal(tmp_path / "missing.jsonl"), read_journal(_empty(tmp_path))):
        assert (r.records, r.warnings, r.valid_bytes, r.torn_bytes) == ([], [], 0, 0)


def _empty(tmp_path: Path) -> Path:
    p = tmp_path / "empty.jsonl"
    p.write_bytes(b"")
    return p


def test_repair_says_what_it_cut_off(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "journal.jsonl"
    path.write_bytes(b'{"v":1,"seq":1}\n{"v":1,"se')
    r = read_journal(path)
    assert (r.valid_bytes, r.torn_bytes) == (16, 10)
    with caplog.at_level("WARNING", logger="drotrack_annotate"):
        Journal(path).repair(r)
    assert any("cut a torn last line off" in m and "journal.jsonl.torn" in m for m in caplog.messages)
    assert path.read_bytes() == b'{"v":1,"seq":1}\n'
    assert (tmp_path / "journal.jsonl.torn").read_bytes() == b'{"v":1,"se\n'
    # A read-only journal is never repaired.
    path.write_bytes(b'{"v":1,"seq":1}\n{"v":1,"se')
    Journal(path, read_only=True).repair(read_journal(path))
    assert path.read_bytes().endswith(b'"se')


def test_the_format_version_on_disk_is_1() -> None:
    """Journals written today say v 1; a reader that took v 2 for its own would misread them."""
    from drotrack_annotate.store.journal import JOURNAL_VERSION

    assert JOURNAL_VERSION == 1


def test_a_record_without_seq_before_the_last_line_is_corrupt(tmp_path: Path) -> None:
    from drotrack_annotate.errors import StoreError

    p = tmp_path / "journal.jsonl"
    for bad in (b'{"v":1,"op":"x"}', b"[1, 2]", b'"seq"'):
        p.write_bytes(b'{"v":1,"seq":1}\n' + bad + b'\n{"v":1,"seq":3}\n')
        with pytest.raises(StoreError, match="line 2 is corrupt"):
            read_journal(p)


def test_appends_after_a_rewrite_land_in_the_new_file_and_no_descriptor_leaks(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    for k in range(1, 4):
        j.append({"v": 1, "seq": k, "op": "x"})
    fds = len(os.listdir("/proc/self/fd"))
    for _ in range(3):
        j.rewrite([{"v": 1, "seq": 3, "op": "x"}])
        j.append({"v": 1, "seq": 4, "op": "y"})
        assert [r["seq"] for r in read_journal(path).records] == [3, 4], "the append after a rewrite was lost"
    assert len(os.listdir("/proc/self/fd")) == fds, "the replaced journal's descriptor was closed"
    j.close()


@pytest.mark.parametrize("bad", [b'{"v":"1","seq":2}', b'{"v":1,"seq":"2"}', b'{"v":1,"seq":true}', b'{"v":null,"seq":2}'])
def test_seq_and_v_must_be_integers(tmp_path: Path, bad: bytes) -> None:
    from drotrack_annotate.errors import StoreError

    p = tmp_path / "journal.jsonl"
    p.write_bytes(b'{"v":1,"seq":1}\n' + bad + b'\n{"v":1,"seq":3}\n')
    with pytest.raises(StoreError, match="line 2 is corrupt"):
        read_journal(p)


def test_a_record_without_v_is_version_1(tmp_path: Path) -> None:
    p = tmp_path / "journal.jsonl"
    p.write_bytes(b'{"seq":1,"op":"x"}\n')
    assert read_journal(p).records == [{"seq": 1, "op": "x"}]


def test_an_unreadable_last_line_counts_as_torn_with_its_newline(tmp_path: Path) -> None:
    p = tmp_path / "journal.jsonl"
    p.write_bytes(b'{"v":1,"seq":1}\n\x00\x00\x00\n')
    r = read_journal(p)
    assert (r.valid_bytes, r.torn_bytes) == (16, 4) and len(r.warnings) == 1


def test_a_non_finite_value_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    j.append({"v": 1, "seq": 1, "op": "x"})
    with pytest.raises(ValueError):
        j.append({"v": 1, "seq": 2, "time": float("nan")})
    assert [r["seq"] for r in read_journal(path).records] == [1]
    j.close()


def test_close_releases_the_descriptor_and_a_closed_journal_reopens(tmp_path: Path) -> None:
    import stat

    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    fds = len(os.listdir("/proc/self/fd"))
    j.append({"v": 1, "seq": 1, "op": "x"})
    j.close()
    assert len(os.listdir("/proc/self/fd")) == fds
    j.append({"v": 1, "seq": 2, "op": "x"})
    j.close()
    assert [r["seq"] for r in read_journal(path).records] == [1, 2]
    mode = stat.S_IMODE(path.stat().st_mode)
    assert mode & 0o600 == 0o600 and mode & 0o111 == 0, oct(mode)  # read-write data, never executable


def test_rewrite_refuses_a_non_finite_value_and_keeps_the_journal(tmp_path: Path) -> None:
    path = tmp_path / "journal.jsonl"
    j = Journal(path)
    j.append({"v": 1, "seq": 1, "op": "x"})
    with pytest.raises(ValueError):
        j.rewrite([{"v": 1, "seq": 1, "time": float("inf")}])
    assert [r["seq"] for r in read_journal(path).records] == [1]
    j.close()
