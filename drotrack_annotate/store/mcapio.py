"""Small MCAP helpers every store module shares: writer set-up, schemas, metadata, boxes.

Kept generic on purpose: the frames file, the run files and the annotations file all use
them, so a rule (``format_version`` in the metadata, a newer version refused, a truncated
file reported as such) is written once.

Conventions
- Protobuf ``foxglove.*`` messages use Foxglove's own schemas (``mcap_protobuf`` builds the
  FileDescriptorSet), so the Foxglove app shows them with no plug-in.
- JSON channels carry a ``jsonschema`` schema, so Foxglove can plot any field.
- Every file has one metadata record named after its kind (``drotrack.frames``, ...) with a
  ``format_version`` key; readers refuse a version newer than the one they know.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.decoder import DecoderFactory
from mcap.reader import SeekingReader
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from drotrack_annotate import __version__
from drotrack_annotate.errors import StoreError
from drotrack_annotate.types import Box

if TYPE_CHECKING:
    from drotrack_annotate.store.mcapblocks import BlockWriter

#: Chunk size for every file we write. Foxglove and mcap's SeekingReader read a whole chunk
#: per seek, so small chunks keep their random access fast (0.8 ms at 256 KiB vs 3.9 ms at
#: 1 MiB in /work/shared/notes/viser-mcap.md); our own FrameStore reads single records.
CHUNK_SIZE = 256 * 1024

#: MCAP ``library`` header field.
LIBRARY = f"drotrack-annotate {__version__}"


def open_writer(fh: IO[bytes], compression: CompressionType = CompressionType.NONE) -> Writer:
    """A started :class:`mcap.writer.Writer` with our chunking; CRCs on (cheap, catch bit rot).

    ``compression`` defaults to none: JPEG bytes do not compress, and uncompressed chunks let
    a reader fetch one message with one ``pread`` instead of decompressing its whole chunk.
    """
    w = Writer(fh, chunk_size=CHUNK_SIZE, compression=compression, enable_crcs=True)
    w.start(profile="", library=LIBRARY)
    return w


def protobuf_channel(writer: "Writer | BlockWriter", topic: str, message_class: Any) -> int:
    """Register ``message_class``'s schema (e.g. ``foxglove.CompressedImage``) and a channel."""
    schema_id = register_schema(writer, message_class)
    return writer.register_channel(topic, MessageEncoding.Protobuf, schema_id)


def json_channel(writer: "Writer | BlockWriter", topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
    """Register a JSON-schema schema and a JSON channel for it."""
    schema_id = writer.register_schema(
        schema_name, SchemaEncoding.JSONSchema, json.dumps(schema, sort_keys=True).encode()
    )
    return writer.register_channel(topic, MessageEncoding.JSON, schema_id)


def add_kind_metadata(writer: "Writer | BlockWriter", kind: str, format_version: int, fields: Mapping[str, object]) -> None:
    """Write the file's one metadata record: ``kind`` with ``format_version`` + ``fields``.

    MCAP metadata values are strings; numbers are written with ``repr`` so floats round-trip.
    """
    data = {k: (v if isinstance(v, str) else repr(v)) for k, v in fields.items()}
    data["format_version"] = str(format_version)
    data.setdefault("tool_version", __version__)
    writer.add_metadata(kind, data)


def timestamp(t_ns: int) -> Timestamp:
    """A protobuf Timestamp for integer nanoseconds (exact; no float round trip)."""
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def box_annotations(
    boxes: list[tuple[Box, tuple[float, float, float, float]]],
    t_ns: int,
    thickness: float = 2.0,
) -> ImageAnnotations:
    """A ``foxglove.ImageAnnotations`` with one closed rectangle per ``(box, rgba)``.

    Foxglove draws annotation points in image pixels with the origin at the top-left corner of
    the top-left pixel, which is our 0-based continuous convention: no offset. The message and
    every annotation carry the frame's timestamp, because Foxglove's "sync annotations" only
    pairs an image and annotations whose timestamps match exactly. An empty list gives an
    empty message, which clears the overlay on frames where the object is absent.
    """
    ts = timestamp(t_ns)
    msg = ImageAnnotations(timestamp=ts)
    for box, (r, g, b, a) in boxes:
        pa = PointsAnnotation(
            timestamp=ts,
            type=PointsAnnotation.Type.LINE_LOOP,
            outline_color=Color(r=r, g=g, b=b, a=a),
            thickness=thickness,
        )
        for px, py in ((box.x, box.y), (box.x2, box.y), (box.x2, box.y2), (box.x, box.y2)):
            pa.points.append(Point2(x=px, y=py))
        msg.points.append(pa)
    return msg


class JsonDecoderFactory(DecoderFactory):
    """Lets ``iter_decoded_messages`` decode our JSON channels (mcap has none built in)."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        if message_encoding == MessageEncoding.JSON:
            return lambda data: json.loads(data)
        return None


@contextlib.contextmanager
def open_reader(path: Path) -> Iterator[tuple[SeekingReader, Summary]]:
    """A SeekingReader and its summary; a truncated/corrupt/unfinished file -> StoreError.

    mcap raises many exception types on damaged input (``RecordLengthLimitExceeded`` when it
    reads garbage as a footer, ``struct.error``, ``EndOfFile``...), hence the broad catch: any
    failure to read the summary means the file is not a finished MCAP file.
    """
    path = Path(path)
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise StoreError(f"{path}: no such file") from None
    except OSError as e:
        raise StoreError(f"{path}: cannot open ({e.strerror})") from None
    with fh:
        try:
            reader = SeekingReader(fh)
            summary = reader.get_summary()
        except Exception as e:  # noqa: BLE001 - see docstring
            raise StoreError(f"{path}: not a complete MCAP file (truncated or corrupt: {_why(e)})") from None
        if summary is None:
            raise StoreError(f"{path}: MCAP file has no summary section (unfinished write?)")
        yield reader, summary


def _why(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def read_kind_metadata(path: Path, kind: str, supported_version: int) -> dict[str, str]:
    """The file's ``kind`` metadata record, checked: present and not newer than we know.

    Raises StoreError naming the file when it is damaged, has no such record, or was written
    by a newer version of the tool (whose layout this version cannot promise to read).
    """
    return read_summary_and_metadata(path, kind, supported_version)[1]


def read_summary_and_metadata(path: Path, kind: str, supported_version: int) -> tuple[Summary, dict[str, str]]:
    """The summary and the checked ``kind`` metadata of a finished MCAP file, in one open."""
    with open_reader(path) as (reader, summary):
        try:
            records = [m for m in reader.iter_metadata() if m.name == kind]
        except Exception as e:  # noqa: BLE001 - damaged metadata section
            raise StoreError(f"{path}: cannot read MCAP metadata ({_why(e)})") from None
    if not records:
        raise StoreError(f"{path}: not a drotrack-annotate {kind} file (no {kind!r} metadata)")
    return summary, check_format_version(path, records[-1].metadata, supported_version)


def check_format_version(path: Path, metadata: Mapping[str, str], supported_version: int) -> dict[str, str]:
    """Return ``metadata`` as a dict after checking its ``format_version`` (StoreError if bad)."""
    raw = metadata.get("format_version")
    try:
        version = int(raw) if raw is not None else -1
    except ValueError:
        version = -1
    if version < 1:
        raise StoreError(f"{path}: missing or bad format_version {raw!r} in metadata")
    if version > supported_version:
        raise StoreError(
            f"{path}: written with format_version {version} by a newer drotrack-annotate "
            f"(this is {__version__}, reads up to {supported_version}); upgrade to open it"
        )
    return dict(metadata)


# --------------------------------------------------------------------------------------------
# Metadata only, from the summary's MetadataIndex (no chunk index parsed)
# --------------------------------------------------------------------------------------------
_FOOTER = struct.Struct("<BQQQI")  # opcode 0x02, length 20, summary_start, summary_offset_start, crc
_MAGIC = b"\x89MCAP0\r\n"


def read_metadata_only(path: Path) -> dict[str, dict[str, str]] | None:
    """Every metadata record of a finished MCAP file, found through its summary offsets.

    Reads the footer, the summary-offset section and the metadata records themselves: a few
    small preads, whatever the number of chunks (mcap's ``get_summary`` parses every chunk
    index first: 35 ms for a 5,000-frame run file). Every offset and length is checked against
    the file's size. None when the file has no usable summary offsets (the caller falls back).
    """
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        size = os.fstat(fd).st_size
        if size < 8 + _FOOTER.size + 8:
            return None
        tail = os.pread(fd, _FOOTER.size + 8, size - _FOOTER.size - 8)
        if tail[-8:] != _MAGIC:
            return None
        op, length, _summary_start, offsets_at, _crc = _FOOTER.unpack_from(tail)
        footer_at = size - _FOOTER.size - 8
        if op != 0x02 or length != 20 or not 0 < offsets_at < footer_at:
            return None
        section = os.pread(fd, footer_at - offsets_at, offsets_at)
        groups = [(gs, gl) for gop, gs, gl in _records(section, 0x0E, "<BQQ") if gop == 0x0D]
        out: dict[str, dict[str, str]] = {}
        for gs, gl in groups:
            if not 0 < gs <= gs + gl <= size:
                return None
            for body in _bodies(os.pread(fd, gl, gs), 0x0D):
                at, rec_len = struct.unpack_from("<QQ", body)
                if not 0 < at <= at + rec_len <= size or rec_len < 9:
                    return None
                rec = os.pread(fd, rec_len, at)
                if rec[0] != 0x0C:
                    return None
                name, pos = _string(rec, 9)
                (map_len,) = struct.unpack_from("<I", rec, pos)
                pos += 4
                end = pos + map_len
                if end > len(rec):
                    return None
                meta: dict[str, str] = {}
                while pos < end:
                    k, pos = _string(rec, pos)
                    v, pos = _string(rec, pos)
                    meta[k] = v
                out[name] = meta
        return out if groups else None
    except (struct.error, UnicodeDecodeError, ValueError, OSError):
        return None
    finally:
        os.close(fd)


def _bodies(data: bytes, opcode: int) -> Iterator[bytes]:
    pos = 0
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + n > len(data):
            raise ValueError("record runs past its section")
        if op == opcode:
            yield data[pos + 9 : pos + 9 + n]
        pos += 9 + n


def _records(data: bytes, opcode: int, fmt: str) -> Iterator[tuple]:
    for body in _bodies(data, opcode):
        yield struct.unpack_from(fmt, body)


def _string(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    if pos + 4 + n > len(data):
        raise ValueError("string runs past its record")
    return data[pos + 4 : pos + 4 + n].decode(), pos + 4 + n
