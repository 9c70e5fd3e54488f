"""An MCAP writer for a file rewritten whole on every save from mostly unchanged chunks.

``annotations.mcap`` is replaced on every save, and a save after one edit changes one or two
of its chunks. mcap's :class:`~mcap.writer.Writer` costs a few microseconds of Python per
message (record building, indexes, statistics) and compresses every chunk again, so a save
of a 5,000-frame session (a Foxglove overlay message per frame) paid for 5,000 messages
whatever changed. Here a chunk is encoded once (:func:`encode_chunk`: its messages, zstd,
CRC, message indexes) into an :class:`EncodedChunk` the caller keeps; writing a kept chunk
again is one ``write`` and a CRC over its bytes.

The file is standard MCAP, as mcap's own writer makes it (chunked, zstd, CRCs, message and
chunk indexes, statistics, summary offsets, metadata index): schemas and channels are records
of the data section ahead of the chunks and repeated in the summary. mcap's Python readers,
Foxglove's ``@mcap/core`` (``tests/test_session_mcap_ts.py``) and our salvaging
:func:`~drotrack_annotate.store.salvage.scan` read it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

_MAGIC = b"\x89MCAP0\r\n"

#: One message: (channel id, log_time, publish_time, sequence, data).
MessageTuple = tuple[int, int, int, int, bytes]


@dataclass(frozen=True, slots=True)
class EncodedChunk:
    """One chunk, ready to be written at any offset (nothing in it depends on where)."""

    #: The whole Chunk record (opcode, length, body).
    record: bytes
    #: (channel id, its MessageIndex record), in channel order; offsets are inside the chunk.
    indexes: tuple[tuple[int, bytes], ...]
    #: (channel id, message count) for the file's statistics.
    counts: tuple[tuple[int, int], ...]
    start: int
    end: int
    compressed_size: int
    uncompressed_size: int

    @property
    def messages(self) -> int:
        return sum(n for _c, n in self.counts)


def encode_chunk(messages: Iterable[MessageTuple], level: int = 3) -> EncodedChunk:
    """Encode ``messages`` (at least one) as one zstd chunk with its message indexes."""
    rb = RecordBuilder()
    index: dict[int, list[tuple[int, int]]] = {}
    start = end = None
    for channel_id, log_time, publish_time, sequence, data in messages:
        index.setdefault(channel_id, []).append((log_time, rb.count))
        Message(channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence).write(rb)
        start = log_time if start is None else min(start, log_time)
        end = log_time if end is None else max(end, log_time)
    if start is None or end is None:
        raise ValueError("a chunk needs at least one message")
    raw = rb.end()
    data = zstandard.ZstdCompressor(level=level).compress(raw)
    chunk = Chunk(compression="zstd", data=data, message_start_time=start, message_end_time=end,
                  uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw))
    chunk.write(rb)
    record = rb.end()
    indexes = []
    for channel_id in sorted(index):
        MessageIndex(channel_id=channel_id, records=index[channel_id]).write(rb)
        indexes.append((channel_id, rb.end()))
    return EncodedChunk(record, tuple(indexes), tuple((c, len(v)) for c, v in sorted(index.items())),
                        start, end, len(data), len(raw))


class BlockWriter:
    """Writes one MCAP file: schemas, channels and metadata first, then chunks, then ``finish``.

    ``fh`` is written sequentially (an atomic-replace temporary file); nothing is seeked.
    """

    def __init__(self, fh: IO[bytes], library: str, profile: str = "") -> None:
        self._fh = fh
        self._pos = 0
        self._crc = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._start: int | None = None
        self._end = 0
        self._write(_MAGIC)
        self._record(Header(profile=profile, library=library))

    # -- the data section ---------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._fh.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _record(self, rec: object) -> int:
        """Write one record; returns its offset."""
        rb = RecordBuilder()
        rec.write(rb)  # type: ignore[attr-defined]
        at = self._pos
        self._write(rb.end())
        return at

    # Named as mcap's Writer names them, so mcapio.json_channel / protobuf_channel serve both.
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        s = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(s)
        self._record(s)
        return s.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        c = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={})
        self._channels.append(c)
        self._record(c)
        self._counts[c.id] = 0
        return c.id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        rb = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(rb)
        rec = rb.end()
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
        self._write(rec)

    def chunk(self, c: EncodedChunk) -> None:
        """Append an encoded chunk (new or kept from an earlier file) and its message indexes."""
        chunk_at = self._pos
        self._write(c.record)
        index_at = self._pos
        offsets = {}
        for channel_id, rec in c.indexes:
            offsets[channel_id] = self._pos
            self._write(rec)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=c.start, message_end_time=c.end, chunk_start_offset=chunk_at,
            chunk_length=len(c.record), message_index_offsets=offsets, message_index_length=self._pos - index_at,
            compression="zstd", compressed_size=c.compressed_size, uncompressed_size=c.uncompressed_size,
        ))
        for channel_id, n in c.counts:
            if channel_id not in self._counts:
                raise ValueError(f"chunk holds messages of unregistered channel {channel_id}")
            self._counts[channel_id] += n
        self._start = c.start if self._start is None else min(self._start, c.start)
        self._end = max(self._end, c.end)

    # -- the summary --------------------------------------------------------------------------
    def finish(self) -> None:
        """DataEnd (with the data section's CRC), the summary, its offsets, the footer."""
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        rb = RecordBuilder()
        offsets = []
        groups: list[tuple[int, list]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [Statistics(
                message_count=sum(self._counts.values()), schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=0, metadata_count=len(self._metadata_indexes),
                chunk_count=len(self._chunk_indexes), message_start_time=self._start or 0, message_end_time=self._end,
                channel_message_counts=dict(self._counts),
            )]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:
            if not records:
                continue
            at = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + at, group_length=rb.count - at))
        offsets_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        self._fh.write(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offsets_start), zlib.crc32(summary))
        Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc).write(rb)
        self._fh.write(rb.end())
        self._fh.write(_MAGIC)
