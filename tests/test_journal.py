"""The fsynced edit journal: torn last lines, corruption, repair, exactly-once replay."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drotrack_annotate.errors import StoreError
from drotrack_annotate.session import Session
from drotrack_annotate.store.journal import Journal, read_journal
from drotrack_annotate.types import Box
from tests.sessionkit import make_session


def _write(path: Path, *recs: dict, tail: bytes = b"") -> None:
    path.write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in recs) + tail)


def test_append_read_round_trip(tmp_path: Path) -> None:
    j = Journal(tmp_path / "journal.jsonl")
    for k in range(1, 4):
        j.append({"v": 1, "seq": k, "op": "x"})
    j.close()
    r = read_journal(tmp_path / "journal.jsonl")
    assert [x["seq"] for x in r.records] == [1, 2, 3] and r.warnings == []
    assert read_journal(tmp_path / "missing.jsonl").records == []


@pytest.mark.parametrize(
    "tail",
    [b'{"v":1,"seq":3,"op":"set_bo', b'{"v":1,"seq":3}garbage\n', b"\x00\x00\x00\x00\n"],
    ids=["no-newline", "unparsable-last-line", "zero-filled"],
)
def test_torn_last_line_ignored_then_cut_off(tmp_path: Path, tail: bytes) -> None:
    p = tmp_path / "journal.jsonl"
    _write(p, {"v": 1, "seq": 1}, {"v": 1, "seq": 2}, tail=tail)
    r = read_journal(p)
    assert [x["seq"] for x in r.records] == [1, 2]
    assert len(r.warnings) == 1 and "ignored" in r.warnings[0]
    j = Journal(p)
    j.repair(r)
    j.append({"v": 1, "seq": 3})
    j.close()
    # The torn bytes never glue onto the new line; a copy of them is kept.
    assert [x["seq"] for x in read_journal(p).records] == [1, 2, 3]
    assert (tmp_path / "journal.jsonl.torn").read_bytes().startswith(tail.rstrip(b"\n"))


def test_corruption_before_the_last_line_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "journal.jsonl"
    p.write_bytes(b'{"v":1,"seq":1}\nnot json\n{"v":1,"seq":3}\n')
    with pytest.raises(StoreError, match="line 2 is corrupt"):
        read_journal(p)


def test_newer_journal_version_refused(tmp_path: Path) -> None:
    p = tmp_path / "journal.jsonl"
    _write(p, {"v": 9, "seq": 1})
    with pytest.raises(StoreError, match="newer"):
        read_journal(p)


def test_session_ignores_torn_edit_and_keeps_acknowledged_ones(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s", n=10)
    s = Session.create(root, autosave_s=None)
    t = s.add_track()
    s.set_box(t, 1, Box(1, 1, 5, 5))
    s.set_box(t, 2, Box(2, 2, 5, 5))
    s._release()  # crash: no fold
    jp = root / "journal.jsonl"
    lines = jp.read_bytes().split(b"\n")
    # The last edit's line is torn half-way, as by a crash inside write().
    jp.write_bytes(b"\n".join(lines[:-2]) + b"\n" + lines[-2][: len(lines[-2]) // 2])
    with Session.open(root, autosave_s=None) as s2:
        assert s2.keyframes(t) == [1]
        assert any("torn" in w for w in s2.warnings)
        s2.set_box(t, 3, Box(3, 3, 5, 5))
        assert s2.history()[-1].seq == 3  # the torn edit's seq was never acknowledged
    with Session.open(root, autosave_s=None) as s3:
        assert s3.keyframes(t) == [1, 3] and s3.warnings == []


def test_disk_full_mid_edit_is_refused_and_leaves_no_partial_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno
    import os

    from drotrack_annotate.store import journal as journal_mod

    root, _ = make_session(tmp_path / "s", n=10)
    s = Session.create(root, autosave_s=None)
    t = s.add_track()
    real_write = os.write

    def full(fd: int, data) -> int:  # type: ignore[no-untyped-def]
        real_write(fd, bytes(data[: len(data) // 2]))  # half the line reaches the disk...
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(journal_mod.os, "write", full)
    with pytest.raises(OSError, match="No space"):
        s.set_box(t, 1, Box(1, 1, 5, 5))
    monkeypatch.setattr(journal_mod.os, "write", real_write)
    assert s.keyframes(t) == []  # not applied: it was never durable
    s.set_box(t, 2, Box(2, 2, 5, 5))
    r = read_journal(root / "journal.jsonl")
    assert r.warnings == [] and [x["op"] for x in r.records] == ["add_track", "set_box"]
    s._release()
    with Session.open(root, autosave_s=None) as s2:
        assert s2.keyframes(t) == [2]
