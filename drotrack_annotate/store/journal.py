"""The reviewer-edit journal: ``SESSION/journal.jsonl``, fsynced, append-only.

Every edit is one JSON line ``{"v": 1, "seq": N, "id": ..., "op": ..., ...}`` written with a
single ``write`` on an ``O_APPEND`` descriptor and ``fsync``-ed before the edit call returns, so
an acknowledged edit survives a crash or a power cut.

Crash rules (what makes replay exactly-once):

* ``seq`` grows by one per edit and is never reused. ``annotations.mcap`` records the last seq
  it folded; on open only records with a larger seq are replayed, so a crash between the fold's
  rename and the journal's truncation never applies an edit twice.
* A last line without its newline, or that is not valid JSON, is a write torn by a crash: it
  was never acknowledged. It is ignored with a warning and cut off (saved beside the journal as
  ``journal.jsonl.torn``) before anything new is appended, so it can never glue onto a new line.
* A bad line *before* the last one is not a crash artefact: opening refuses with a
  :class:`StoreError` naming the line rather than silently replaying edits out of order.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

from drotrack_annotate.errors import StoreError
from drotrack_annotate.fileio import fsync_dir_under, open_under, read_under, replace_under, unlink_under

log = logging.getLogger(__name__)

JOURNAL_NAME = "journal.jsonl"
JOURNAL_VERSION = 1


@dataclass(slots=True)
class JournalRead:
    """The records of a journal file, in order, and what was wrong with its tail."""

    records: list[dict] = field(default_factory=list)
    #: The 1-based line number of each record (for messages naming the line).
    lines: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: Byte length of the valid prefix (everything after it is a torn last line).
    valid_bytes: int = 0
    torn_bytes: int = 0


def read_journal(path: Path) -> JournalRead:
    """Parse ``path``; a missing file is an empty journal. See the module doc for crash rules."""
    out = JournalRead()
    try:
        data = read_under(path.parent, path.name)  # a link planted as the journal is refused
    except FileNotFoundError:
        return out
    pos = 0
    lines = data.split(b"\n")
    # split leaves a final element: b"" when the file ends with "\n", the torn tail otherwise.
    for i, raw in enumerate(lines):
        last = i == len(lines) - 1
        if last:
            if raw.strip():
                out.torn_bytes = len(raw)
                out.warnings.append(
                    f"{path}: ignored a torn last line ({len(raw)} bytes, no newline): "
                    "an edit interrupted by a crash before it was acknowledged"
                )
            break
        try:
            rec = json.loads(raw)
            if not isinstance(rec, dict) or "seq" not in rec:
                raise ValueError("not an edit record")
            # seq and v are compared as integers below and on replay: anything else (null, a
            # string, a list) is a corrupt line, not a TypeError for the user.
            if not all(isinstance(rec.get(k, 1), int) and not isinstance(rec.get(k, 1), bool) for k in ("seq", "v")):
                raise ValueError("seq and v must be integers")
        except ValueError as e:
            if i == len(lines) - 2 and not lines[-1].strip():
                # A complete but unparsable last line: also a torn write (e.g. zero-filled
                # blocks after a power cut). Ignore it like a line without its newline.
                out.torn_bytes = len(raw) + 1
                out.warnings.append(f"{path}: ignored an unreadable last line {i + 1} ({e})")
                break
            raise StoreError(
                f"{path}: line {i + 1} is corrupt ({e}); move the file aside to open the "
                "session without its unsaved edits"
            ) from None
        if int(rec.get("v", 1)) > JOURNAL_VERSION:
            raise StoreError(
                f"{path}: line {i + 1} has journal version {rec.get('v')}, newer than this "
                f"tool supports ({JOURNAL_VERSION}); upgrade drotrack-annotate"
            )
        out.records.append(rec)
        out.lines.append(i + 1)
        pos += len(raw) + 1
    out.valid_bytes = pos
    return out


class Journal:
    """An open journal: :meth:`append` is durable when it returns. Thread-safe."""

    def __init__(self, path: Path, read_only: bool = False) -> None:
        self.path = path
        self.read_only = read_only
        self._lock = threading.Lock()
        self._fd: int | None = None
        #: The size the journal must have before our next append (None: not known yet). Any
        #: other size means another process wrote to it: a second writer that got past the
        #: lock (another copy of the tool on a network share, an old version), caught here.
        self._expect: int | None = None

    def expect_size(self, size: int) -> None:
        """The journal's size as read (and repaired) on open: what the first append must find."""
        self._expect = size

    def _check_alone(self, fd: int) -> None:
        st = os.fstat(fd)
        try:
            cur = os.stat(self.path, follow_symlinks=False)
            same = (cur.st_ino, cur.st_dev) == (st.st_ino, st.st_dev)
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            self._fd = None
            raise StoreError(
                f"{self.path}: was deleted or replaced while the session was open, so this edit was not saved; "
                "save the session (Save, or close it) to write what it holds, then reopen it"
            )
        if self._expect is not None and st.st_size != self._expect:
            raise StoreError(
                f"{self.path}: another process wrote to the journal while this session was open (a second writer), "
                "so this edit was not saved; close every other program using this session, then reopen it"
            )

    def repair(self, read: JournalRead) -> None:
        """Cut a torn tail off (keeping a copy) so that new lines start on a fresh line."""
        if self.read_only or read.torn_bytes == 0:
            return
        root, name = self.path.parent, self.path.name
        data = read_under(root, name)
        torn = self.path.with_name(name + ".torn")
        with os.fdopen(open_under(root, torn.name, os.O_WRONLY | os.O_APPEND | os.O_CREAT), "ab") as fh:
            fh.write(data[read.valid_bytes :] + b"\n")
            fh.flush()
            os.fsync(fh.fileno())
        fd = open_under(root, name, os.O_WRONLY)
        try:
            os.ftruncate(fd, read.valid_bytes)
            os.fsync(fd)
        finally:
            os.close(fd)
        log.warning("%s: cut a torn last line off (copy in %s)", self.path, torn)

    def _open(self) -> int:
        if self._fd is None:
            existed = os.path.lexists(self.path)
            self._fd = open_under(self.path.parent, self.path.name, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            if not existed:
                fsync_dir_under(self.path.parent)
        return self._fd

    def append(self, record: dict) -> None:
        """Write one record as one line and fsync it. Raises OSError (disk full...) as is."""
        if self.read_only:
            raise StoreError(f"{self.path}: session is open read-only")
        line = json.dumps(record, separators=(",", ":"), allow_nan=False).encode() + b"\n"
        with self._lock:
            fd = self._open()
            self._check_alone(fd)
            end = os.lseek(fd, 0, os.SEEK_END)
            try:
                # O_APPEND: the line lands whole at the end or (crash) torn at the very end,
                # never in the middle of another line.
                view = memoryview(line)
                while view:
                    n = os.write(fd, view)
                    view = view[n:]
                os.fsync(fd)
            except BaseException:
                # Disk full mid-line: cut the partial line off so the next edit starts clean;
                # the caller sees the error and the edit is not applied.
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, end)
                raise
            self._expect = end + len(line)

    def truncate(self) -> None:
        """Empty the journal after a successful fold (the fold recorded the last seq)."""
        if self.read_only:
            return
        with self._lock:
            fd = self._open()
            with contextlib.suppress(StoreError):
                self._check_alone(fd)  # replaced: the fold holds everything, start a fresh journal
            if self._fd is None:
                fd = self._open()
            os.ftruncate(fd, 0)
            os.fsync(fd)
            self._expect = 0

    def rewrite(self, records: list[dict]) -> None:
        """Replace the journal by ``records`` atomically (temp + fsync + rename).

        Used after a fold that ran while edits kept coming: only the unfolded tail is kept.
        """
        if self.read_only:
            return
        data = b"".join(json.dumps(r, separators=(",", ":"), allow_nan=False).encode() + b"\n" for r in records)
        root, name = self.path.parent, self.path.name
        tmp = name + ".tmp"
        with self._lock:
            unlink_under(root, tmp)  # a leftover (or a planted link) is removed, never followed
            with os.fdopen(open_under(root, tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL), "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
            replace_under(root, tmp, name)
            fsync_dir_under(root)
            self._expect = len(data)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
