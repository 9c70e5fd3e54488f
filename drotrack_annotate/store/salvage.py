"""Reading the small MCAP files of a session (runs, annotations) whole, even when torn.

:func:`scan` reads every record of a file in file order and survives a truncated or unfinished
file (no summary, torn last chunk): it returns every complete message it could recover and says
how many, instead of raising like the seeking reader does. Writer set-up, schemas, metadata and
box annotations are in :mod:`drotrack_annotate.store.mcapio`.

Runs and annotations are small (a few KiB per frame at most), so reading one whole file once per
open is cheaper and simpler than seeking; the frames file, which is large, has its own index in
:mod:`drotrack_annotate.store.frames`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, MessageIndex, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from drotrack_annotate.errors import StoreError


@dataclass(frozen=True, slots=True)
class ScannedMessage:
    """One message recovered from a file: its topic, timestamps, sequence and raw bytes."""

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass(slots=True)
class ScanResult:
    """Everything recovered from one MCAP file, in file order."""

    path: Path
    messages: list[ScannedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: True when the footer was reached: the file was finished by its writer.
    complete: bool = False
    #: Why reading stopped early (None for a complete file).
    error: str | None = None
    #: The messages of ``defer_topics``, in file order: chunks of theirs alone still compressed,
    #: messages of mixed chunks decoded. :meth:`deferred_messages` decodes the rest.
    deferred: list[Chunk | ScannedMessage] = field(default_factory=list)
    channels: dict[int, Channel] = field(default_factory=dict)

    @property
    def recovered(self) -> int:
        return len(self.messages)

    def on(self, topic: str) -> list[ScannedMessage]:
        return [m for m in self.messages if m.topic == topic]

    def deferred_messages(self) -> list[ScannedMessage]:
        """The deferred messages, oldest first; each chunk's CRC checked as it is decompressed.

        A chunk that fails its CRC or does not parse ends the list there: ``complete`` turns
        False and ``error`` says why, as for damage found by :func:`scan` itself."""
        out = []
        for d in self.deferred:
            if isinstance(d, ScannedMessage):
                out.append(d)
                continue
            try:
                records = breakup_chunk(d, validate_crc=True)
            except Exception as e:  # noqa: BLE001 - the mcap reader raises assorted errors on garbage
                self.complete = False
                self.error = self.error or (f"{type(e).__name__}: {e}" if str(e) else type(e).__name__)
                break
            for rec in records:
                ch = self.channels.get(rec.channel_id) if isinstance(rec, Message) else None
                if ch is not None:
                    out.append(ScannedMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence, rec.data))
        return out

    def json_on(self, topic: str) -> list[dict]:
        """Decode the JSON messages of one topic (a corrupt message is skipped, not fatal)."""
        out = []
        for m in self.on(topic):
            try:
                out.append(json.loads(m.data))
            except (ValueError, UnicodeDecodeError):
                continue
        return out


def scan(path: Path | str, skip_topics: frozenset[str] = frozenset(), defer_topics: frozenset[str] = frozenset()) -> ScanResult:
    """Read every complete record of ``path`` in file order; never raises for a torn file.

    ``skip_topics``: messages the caller does not need. A chunk whose message indexes name only
    channels of these topics is not decompressed at all (the annotations file keeps its
    per-frame Foxglove overlay in chunks of its own, which no reader of ours needs). A chunk
    without message indexes (a torn file) is read whole, as any other.
    ``defer_topics``: messages the caller may need later (the edit history of a read-only
    open): kept in ``deferred`` instead of ``messages``, their own chunks undecompressed.

    Raises :class:`StoreError` only when the file is missing or is not MCAP at all.
    """
    path = Path(path)
    res = ScanResult(path=path)
    channels = res.channels
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise StoreError(f"{path}: file not found") from None

    def take(rec: object) -> None:
        if isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is not None and ch.topic not in skip_topics:
                m = ScannedMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence, rec.data)
                (res.deferred if ch.topic in defer_topics else res.messages).append(m)
        elif isinstance(rec, Metadata):
            res.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Footer):
            res.complete = True

    def take_chunk(chunk: Chunk, indexed: set[int]) -> None:
        if indexed and all(i in channels and channels[i].topic in skip_topics for i in indexed):
            return
        if indexed and all(i in channels and channels[i].topic in defer_topics for i in indexed):
            res.deferred.append(chunk)
            return
        for rec in breakup_chunk(chunk, validate_crc=True):
            take(rec)

    with fh:
        if fh.read(8)[:5] != b"\x89MCAP":
            raise StoreError(f"{path}: not an MCAP file")
        fh.seek(0)
        # CRC validation turns a chunk torn by a crash into an error rather than garbage.
        # No record is larger than its file: a crafted length is an error, never an allocation.
        limit = max(1, min(1 << 30, os.fstat(fh.fileno()).st_size))
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=limit, emit_chunks=True)
        # A chunk is held until the records after it show its message indexes (the channels
        # it holds); then it is read or skipped.
        chunk: Chunk | None = None
        indexed: set[int] = set()
        try:
            try:
                for rec in reader.records:
                    if isinstance(rec, MessageIndex) and chunk is not None:
                        indexed.add(rec.channel_id)
                        continue
                    if chunk is not None:
                        pending, chunk = chunk, None
                        take_chunk(pending, indexed)
                    if isinstance(rec, Chunk):
                        chunk, indexed = rec, set()
                    else:
                        take(rec)
            finally:
                if chunk is not None:  # complete, and the file ended (or broke) right after it
                    take_chunk(chunk, indexed)
        except (McapError, EOFError, ValueError, OSError, MemoryError) as e:
            res.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        except Exception as e:  # noqa: BLE001 - the mcap reader raises assorted errors on garbage
            res.error = f"{type(e).__name__}: {e}"
    return res
