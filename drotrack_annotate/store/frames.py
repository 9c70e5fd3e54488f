"""The frames file of a session: ``SESSION/frames.mcap``, written once at ingest, never rewritten.

Layout (format_version 1)
- ``/camera/image/compressed``: one protobuf ``foxglove.CompressedImage`` (``format="jpeg"``)
  per frame; frame ``i`` has ``log_time = publish_time = frame_time_ns(i, fps)`` and MCAP
  ``sequence = i``.
- ``/groundtruth/annotations`` (optional): ``foxglove.ImageAnnotations``, one per frame at the
  frame's time (a rectangle, or nothing where the target is absent) so Foxglove overlays it.
- ``/groundtruth/box`` (optional): JSON ``{"frame": i, "x", "y", "w", "h"}`` (0-based) or
  ``{"frame": i, "absent": true}``, one per frame: what :func:`read_imported_gt` returns.
- metadata ``drotrack.frames``: source, name, fps, width, height, frame_count, tool_version,
  format_version, has_gt, gt_source.

Reading is O(log n) per frame and never scans: :class:`FrameStore` builds an in-memory index
(log_time -> file position) at open from the summary's chunk indexes and the per-chunk
MessageIndex records, then fetches a frame with two ``pread`` calls (uncompressed chunks) or
from a small cache of decompressed chunks (compressed files written by other tools).
mcap's own SeekingReader would decompress and parse a whole chunk per seek.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import struct
import threading
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.summary import Summary

from drotrack_annotate.errors import InputError, StoreError
from drotrack_annotate.fileio import atomic_write
from drotrack_annotate.limits import check_fps, check_frame_size, jpeg_header
from drotrack_annotate.store import mcapio
from drotrack_annotate.types import Box, SequenceInfo

T = TypeVar("T")

FRAMES_FILE = "frames.mcap"
FRAMES_KIND = "drotrack.frames"
FORMAT_VERSION = 1

IMAGE_TOPIC = "/camera/image/compressed"
GT_ANNOTATIONS_TOPIC = "/groundtruth/annotations"
GT_BOX_TOPIC = "/groundtruth/box"
FRAME_ID = "camera"

GT_BOX_SCHEMA: dict[str, Any] = {
    "title": "drotrack.GroundTruthBox",
    "description": "Imported ground truth for one frame: 0-based continuous pixels, top-left + size.",
    "type": "object",
    "properties": {
        "frame": {"type": "integer", "minimum": 0},
        "x": {"type": "number"},
        "y": {"type": "number"},
        "w": {"type": "number", "minimum": 0},
        "h": {"type": "number", "minimum": 0},
        "absent": {"type": "boolean"},
    },
    "required": ["frame"],
}

#: Ground-truth rectangles in Foxglove: green, opaque.
GT_COLOR = (0.1, 0.9, 0.2, 1.0)

#: cv2 applies EXIF rotation by default; the stored pixels (and every box file) are relative
#: to the un-rotated image, so decoding ignores it everywhere.
DECODE_FULL = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
#: libjpeg's DCT scaling: half size at a fraction of the decode cost; shape (ceil(H/2), ceil(W/2), 3).
DECODE_HALF = cv2.IMREAD_REDUCED_COLOR_2 | cv2.IMREAD_IGNORE_ORIENTATION


class FrameOutOfRange(InputError, IndexError):
    """A frame index outside ``0 .. len-1`` (an IndexError too, so ``for`` idioms work)."""


# --------------------------------------------------------------------------------------------
# Time
# --------------------------------------------------------------------------------------------
def _fps_fraction(fps: float) -> Fraction:
    if not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps!r}")
    # 29.97 and 30000/1001 both come back as small exact fractions, so times do not drift.
    return Fraction(fps).limit_denominator(1_000_000)


def frame_time_ns(i: int, fps: float) -> int:
    """The ``log_time`` of frame ``i``: ``round(i * 1e9 / fps)`` in exact integer nanoseconds.

    Exact rational arithmetic, so it is the same on every machine, strictly increasing in ``i``
    (for fps below 1e9) and frame ``i`` always maps to the same time.
    """
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
        raise InputError(f"frame index must be a non-negative integer, got {i!r}")
    f = _fps_fraction(fps)
    num, den = f.numerator, f.denominator
    return (2 * int(i) * 1_000_000_000 * den + num) // (2 * num)


def frame_times_ns(n: int, fps: float) -> np.ndarray:
    """``frame_time_ns(i, fps)`` for ``i in range(n)``: int64 ``(n,)`` (fps parsed once)."""
    f = _fps_fraction(fps)
    num, den = f.numerator, f.denominator
    # Python ints: 2 * i * 1e9 * den overflows int64 for long NTSC-like sequences.
    return np.array([(2 * i * 1_000_000_000 * den + num) // (2 * num) for i in range(n)], np.int64)


def frame_at_time(t_ns: int, fps: float) -> int:
    """The frame whose time is nearest ``t_ns`` (the inverse of :func:`frame_time_ns`)."""
    f = _fps_fraction(fps)
    return max(0, int((2 * t_ns * f.numerator + 1_000_000_000 * f.denominator) // (2_000_000_000 * f.denominator)))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
def write_frames(
    path: Path | str,
    jpegs: Iterable[bytes],
    *,
    fps: float,
    width: int,
    height: int,
    source: str = "",
    name: str = "",
    gt: list[Box | None] | None = None,
    gt_source: str = "",
    total: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
) -> SequenceInfo:
    """Write a frames MCAP from an iterable of JPEG bytes (frame 0 first), atomically.

    ``jpegs`` is consumed lazily, so memory stays flat for any length. ``gt`` (0-based boxes,
    ``None`` = absent) must have exactly one entry per frame; it is checked as frames arrive
    and at the end. ``total`` is only for ``progress(done, total)`` (0 when unknown).
    On any error or cancel (``cancel`` set -> InputError) the target is left untouched and
    no temporary file remains.
    """
    path = Path(path)
    check_fps(fps, str(source or path))
    if width <= 0 or height <= 0:
        raise InputError(f"{path}: bad frame size {width}x{height}")
    frames = iter(jpegs)
    try:
        return _write_frames(path, frames, fps=fps, width=width, height=height, source=source, name=name, gt=gt,
                             gt_source=gt_source, total=total, progress=progress, cancel=cancel)
    finally:
        # Stop a read-ahead producer now, not when the garbage collector gets to it.
        close = getattr(frames, "close", None)
        if close is not None:
            close()


def _write_frames(path: Path, frames: Iterator[bytes], *, fps: float, width: int, height: int, source: str,
                  name: str, gt: list[Box | None] | None, gt_source: str, total: int | None,
                  progress: Callable[[int, int], None] | None, cancel: threading.Event | None) -> SequenceInfo:
    n = 0
    with atomic_write(path, "wb") as fh:
        w = mcapio.open_writer(fh)
        img_c = mcapio.protobuf_channel(w, IMAGE_TOPIC, CompressedImage)
        gt_ann_c = gt_box_c = -1
        if gt is not None:
            gt_ann_c = mcapio.protobuf_channel(w, GT_ANNOTATIONS_TOPIC, ImageAnnotations)
            gt_box_c = mcapio.json_channel(w, GT_BOX_TOPIC, "drotrack.GroundTruthBox", GT_BOX_SCHEMA)
        for i, jpg in enumerate(frames):
            if cancel is not None and cancel.is_set():
                raise InputError(f"{path}: cancelled at frame {i}")
            if gt is not None and i >= len(gt):
                # Only videos get here (their count is known after decoding): count the rest
                # so the message says how many lines were needed.
                n_total = i + 1 + sum(1 for _ in frames)
                raise InputError(f"{gt_source or 'ground truth'}: {len(gt)} lines but the sequence has {n_total} frames")
            t = frame_time_ns(i, fps)
            msg = CompressedImage(timestamp=mcapio.timestamp(t), frame_id=FRAME_ID, format="jpeg", data=jpg)
            w.add_message(img_c, log_time=t, publish_time=t, sequence=i, data=msg.SerializeToString())
            if gt is not None:
                _write_gt(w, gt_ann_c, gt_box_c, i, t, gt[i])
            n = i + 1
            if progress is not None:
                progress(n, total or 0)
        if n == 0:
            raise InputError(f"{source or path}: no frames")
        if gt is not None and len(gt) != n:
            raise InputError(f"{gt_source or 'ground truth'}: {len(gt)} lines but the sequence has {n} frames")
        info = SequenceInfo(width=int(width), height=int(height), fps=float(fps), frame_count=n, source=source, name=name)
        mcapio.add_kind_metadata(
            w,
            FRAMES_KIND,
            FORMAT_VERSION,
            {
                "source": source,
                "name": name,
                "fps": float(fps),
                "width": int(width),
                "height": int(height),
                "frame_count": n,
                "has_gt": "true" if gt is not None else "false",
                "gt_source": gt_source,
            },
        )
        w.finish()
    return info


def _write_gt(w: Any, ann_c: int, box_c: int, i: int, t: int, box: Box | None) -> None:
    ann = mcapio.box_annotations([] if box is None else [(box, GT_COLOR)], t)
    w.add_message(ann_c, log_time=t, publish_time=t, sequence=i, data=ann.SerializeToString())
    rec: dict[str, Any] = {"frame": i, "absent": True}
    if box is not None:
        rec = {"frame": i, "x": box.x, "y": box.y, "w": box.w, "h": box.h}
    w.add_message(box_c, log_time=t, publish_time=t, sequence=i, data=json.dumps(rec).encode())


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, length, channel_id, sequence, log_time, publish_time
_REC_HEADER = struct.Struct("<BQ")
#: Bytes before a Chunk record's records: opcode, length, start, end, usize, crc, str len, data len.
_CHUNK_FIXED = 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8


@dataclass(frozen=True, slots=True)
class _Chunk:
    start: int  # file offset of the Chunk record
    length: int
    compression: str
    records_at: int  # file offset of the (possibly compressed) records data
    records_len: int
    uncompressed_len: int


@dataclass(frozen=True, slots=True)
class _ChannelIndex:
    """Where each message of one channel is: sorted by log_time."""

    times: np.ndarray  # (n,) int64 log_time, ascending
    chunks: np.ndarray  # (n,) int32 index into FrameStore._chunks
    offsets: np.ndarray  # (n,) int64 offset inside the chunk's uncompressed records


def _is_torn_mcap(path: Path) -> bool:
    """An MCAP file (right magic) whose summary is unreadable: truncated or damaged, not foreign."""
    try:
        with open(path, "rb") as fh:
            return fh.read(5) == b"\x89MCAP"
    except OSError:
        return False


def count_intact_frames(path: Path) -> int:
    """How many frames a torn frames file holds whole before the damage (for the error message).

    Streams the records (CRCs checked) without keeping the JPEGs, so memory stays flat for
    any file size; stops at the first damaged record.
    """
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    n = 0
    image_channels: set[int] = set()
    try:
        with open(path, "rb") as fh:
            limit = max(1, min(1 << 30, os.fstat(fh.fileno()).st_size))  # no record is larger than its file
            for rec in StreamReader(fh, validate_crcs=True, record_size_limit=limit).records:
                if isinstance(rec, Channel) and rec.topic == IMAGE_TOPIC:
                    image_channels.add(rec.id)
                elif isinstance(rec, Message) and rec.channel_id in image_channels:
                    n += 1
    except Exception:  # noqa: BLE001 - the stream reader raises assorted errors at the damage
        pass
    return n


def session_frames_path(path: Path | str) -> Path:
    """``SESSION/frames.mcap`` for a session folder; a path to an .mcap file is kept as is."""
    p = Path(path)
    if p.is_dir():
        return p / FRAMES_FILE
    return p


class FrameStore:
    """Random and sequential read access to a session's frames. Thread-safe; use as a context.

    >>> with FrameStore.open(session_dir) as fs:
    ...     img = fs.frame(10)            # BGR uint8 (H, W, 3)
    """

    def __init__(self, path: Path, fd: int, info: SequenceInfo, metadata: dict[str, str], summary: Summary,
                 chunks: list[_Chunk], indexes: dict[str, tuple[int, _ChannelIndex]], frame_times: np.ndarray) -> None:
        self.path = path
        self._fd = fd
        self._info = info
        self.metadata = metadata
        self._summary = summary
        self._chunks = chunks
        self._indexes = indexes
        self._frame_times = frame_times
        self._lock = threading.Lock()
        self._chunk_cache: collections.OrderedDict[int, bytes] = collections.OrderedDict()
        self._verified: set[int] = set()  # chunks whose CRC has been checked
        self._closed = False

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def open(cls, path: Path | str) -> "FrameStore":
        """Open ``SESSION/`` (or a frames .mcap file). StoreError/SourceError names the problem."""
        from drotrack_annotate.errors import SourceError

        p = Path(path)
        if not p.exists():
            raise SourceError(f"{p}: no such session")
        mp = session_frames_path(p)
        if not mp.is_file():
            raise SourceError(f"{p}: not a session (no {FRAMES_FILE})")
        try:
            summary, metadata = mcapio.read_summary_and_metadata(mp, FRAMES_KIND, FORMAT_VERSION)
        except StoreError as e:
            if not _is_torn_mcap(mp):
                raise
            # Say how bad it is and how to get back to work: the labels live in other files.
            raise StoreError(
                f"{e}; {count_intact_frames(mp)} frames before the damage are intact. The labels are "
                "separate files: re-ingest the source into a new folder and copy annotations.mcap, "
                "journal.jsonl and runs/ into it"
            ) from None
        try:
            info = SequenceInfo(
                width=int(metadata["width"]),
                height=int(metadata["height"]),
                fps=float(metadata["fps"]),
                frame_count=int(metadata["frame_count"]),
                source=metadata.get("source", ""),
                name=metadata.get("name", ""),
            )
        except (KeyError, ValueError) as e:
            raise StoreError(f"{mp}: bad {FRAMES_KIND} metadata ({e})") from None
        fd = os.open(mp, os.O_RDONLY)
        try:
            _check_declared(mp, info, os.fstat(fd).st_size)  # before anything sized by them is allocated
            chunks, indexes = _build_index(mp, fd, summary)
            frame_times = _check_frame_index(mp, info, indexes)
        except BaseException:
            os.close(fd)
            raise
        return cls(mp, fd, info, metadata, summary, chunks, indexes, frame_times)

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                os.close(self._fd)
                self._chunk_cache.clear()

    def __enter__(self) -> "FrameStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten close must not leak the descriptor
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    # -- what is in it ------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._info.frame_count

    @property
    def info(self) -> SequenceInfo:
        return self._info

    def topics(self) -> dict[str, int]:
        """Message count per topic (from the summary statistics)."""
        stats = self._summary.statistics
        counts = stats.channel_message_counts if stats is not None else {}
        return {ch.topic: int(counts.get(cid, 0)) for cid, ch in sorted(self._summary.channels.items())}

    def has_topic(self, topic: str) -> bool:
        return topic in self._indexes

    # -- single frames ------------------------------------------------------------------------
    def _check_index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise FrameOutOfRange(f"{self.path}: frame index must be an integer, got {i!r}")
        if not 0 <= i < len(self):
            raise FrameOutOfRange(f"{self.path}: frame {i} out of range 0..{len(self) - 1}")
        return int(i)

    def jpeg(self, i: int) -> bytes:
        """The stored JPEG bytes of frame ``i`` (O(log n) lookup, two preads)."""
        i = self._check_index(i)
        channel_id, idx = self._indexes[IMAGE_TOPIC]
        j = int(np.searchsorted(idx.times, self._frame_times[i]))
        seq, log_time, data = self._read_message(channel_id, idx, j)
        if seq != i or log_time != self._frame_times[i]:
            raise StoreError(f"{self.path}: frame {i} is stored with sequence {seq}, time {log_time} (corrupt index)")
        try:
            msg = CompressedImage.FromString(data)
        except Exception:  # noqa: BLE001 - protobuf DecodeError
            raise StoreError(f"{self.path}: frame {i} is not a valid CompressedImage message") from None
        return msg.data

    def frame(self, i: int, half: bool = False) -> np.ndarray:
        """Frame ``i`` decoded: BGR uint8 ``(H, W, 3)``, or ``(ceil(H/2), ceil(W/2), 3)`` if ``half``."""
        return self._decode(i, self.jpeg(i), half)

    def _decode(self, i: int, jpg: bytes, half: bool) -> np.ndarray:
        # The header, not the metadata, says what libjpeg will allocate: a frame declaring more
        # pixels than the session is refused before decoding (a JPEG bomb inside frames.mcap).
        head = jpeg_header(jpg[: 64 * 1024])
        if head is not None and (head[0], head[1]) != (self._info.width, self._info.height):
            raise StoreError(
                f"{self.path}: frame {i} is {head[0]}x{head[1]} but the session is "
                f"{self._info.width}x{self._info.height} (corrupt or crafted frames file)"
            )
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), DECODE_HALF if half else DECODE_FULL)
        if img is None:
            raise StoreError(f"{self.path}: frame {i} does not decode as JPEG")
        return img

    def iter_frames(self, start: int = 0, stop: int | None = None, half: bool = False,
                    read_ahead_depth: int = 8) -> Iterator[tuple[int, np.ndarray]]:
        """Frames ``start .. stop-1`` in order, read and decoded ahead on a background thread.

        At most ``read_ahead_depth`` decoded frames wait in the queue (bounded memory).
        Stopping early (``break``, ``close()``, garbage collection) stops and joins the thread.
        """
        stop = len(self) if stop is None else min(int(stop), len(self))
        start = int(start)
        if start < 0 or start > len(self):
            raise FrameOutOfRange(f"{self.path}: start frame {start} out of range 0..{len(self)}")
        return read_ahead(((i, self.frame(i, half)) for i in range(start, stop)), read_ahead_depth)

    # -- other channels -----------------------------------------------------------------------
    def iter_json(self, topic: str) -> Iterator[tuple[int, int, Any]]:
        """``(sequence, log_time, decoded JSON)`` of every message on a JSON topic, by time."""
        if topic not in self._indexes:
            return
        channel_id, idx = self._indexes[topic]
        for j in range(len(idx.times)):
            seq, log_time, data = self._read_message(channel_id, idx, j)
            try:
                yield seq, log_time, json.loads(data)
            except ValueError:
                raise StoreError(f"{self.path}: message {seq} on {topic} is not valid JSON") from None

    # -- low level ----------------------------------------------------------------------------
    def _read_message(self, channel_id: int, idx: _ChannelIndex, j: int) -> tuple[int, int, bytes]:
        """``(sequence, log_time, data)`` of the ``j``-th message (by time) of a channel."""
        if self._closed:
            raise StoreError(f"{self.path}: frame store is closed")
        k = int(idx.chunks[j])
        chunk = self._chunks[k]
        off = int(idx.offsets[j])
        try:
            if k not in self._verified:
                self._verify_chunk(k)
            if chunk.compression == "":
                pos = chunk.records_at + off
                head = os.pread(self._fd, _MSG_HEADER.size, pos)
                op, length, cid, seq, log_time, _pub = _MSG_HEADER.unpack(head)
                data_len = length - (_MSG_HEADER.size - _REC_HEADER.size)
                if op != _OP_MESSAGE or cid != channel_id or data_len < 0 or off + _REC_HEADER.size + length > chunk.records_len:
                    raise StoreError(f"{self.path}: message index points at garbage (offset {pos})")
                data = os.pread(self._fd, data_len, pos + _MSG_HEADER.size)
                if len(data) != data_len:
                    raise StoreError(f"{self.path}: truncated message at offset {pos}")
                return seq, log_time, data
            records = self._decompressed(int(idx.chunks[j]))
            op, length, cid, seq, log_time, _pub = _MSG_HEADER.unpack_from(records, off)
            if op != _OP_MESSAGE or cid != channel_id:
                raise StoreError(f"{self.path}: message index points at garbage in chunk {chunk.start}")
            return seq, log_time, bytes(records[off + _MSG_HEADER.size: off + _REC_HEADER.size + length])
        except OSError as e:
            raise StoreError(f"{self.path}: cannot read ({e.strerror})") from None
        except struct.error:
            raise StoreError(f"{self.path}: truncated message record") from None

    def _verify_chunk(self, k: int) -> None:
        """Check chunk ``k`` against the CRC it was written with, once per open.

        A frame read by two preads never sees the rest of its chunk, so bit rot or a bad copy
        would otherwise be decoded (libjpeg only warns) and tracked on silently. Costs one read
        of the chunk (<= 512 KiB) the first time any of its frames is read.
        """
        chunk = self._chunks[k]
        (crc,) = struct.unpack("<I", os.pread(self._fd, 4, chunk.start + 1 + 8 + 8 + 8 + 8))
        if crc:  # 0 = the writer computed none
            records = self._decompressed(k) if chunk.compression else _read_chunk_records(self.path, self._fd, chunk)
            if zlib.crc32(records) != crc:
                raise StoreError(
                    f"{self.path}: damaged (chunk at offset {chunk.start} fails its CRC check); "
                    "re-ingest the source into a new folder and copy annotations.mcap, journal.jsonl and runs/ into it"
                )
        with self._lock:
            self._verified.add(k)

    def _decompressed(self, k: int) -> bytes:
        # A few chunks cached: sequential reads hit the same chunk many times in a row.
        with self._lock:
            if k in self._chunk_cache:
                self._chunk_cache.move_to_end(k)
                return self._chunk_cache[k]
        records = _read_chunk_records(self.path, self._fd, self._chunks[k])
        with self._lock:
            self._chunk_cache[k] = records
            while len(self._chunk_cache) > 4:
                self._chunk_cache.popitem(last=False)
        return records


def _read_chunk_records(path: Path, fd: int, chunk: _Chunk) -> bytes:
    raw = os.pread(fd, chunk.records_len, chunk.records_at)
    if len(raw) != chunk.records_len:
        raise StoreError(f"{path}: truncated chunk at offset {chunk.start}")
    if chunk.compression == "":
        return raw
    try:
        # Never more than the chunk index declared (itself bounded in _build_index): a crafted
        # frame header cannot make the decompressor allocate gigabytes.
        if chunk.compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(raw, max_length=chunk.uncompressed_len)
        elif chunk.compression == "zstd":
            import zstandard

            parts: list[bytes] = []
            want = chunk.uncompressed_len + 1  # one byte more than declared tells a lie
            with zstandard.ZstdDecompressor().stream_reader(raw) as r:
                while want > 0 and (piece := r.read(min(want, 1 << 20))):
                    parts.append(piece)
                    want -= len(piece)
            out = b"".join(parts)
        else:
            out = None
        if out is not None:
            if len(out) != chunk.uncompressed_len:
                raise StoreError(
                    f"{path}: chunk at offset {chunk.start} decompresses to {len(out)} bytes, not the "
                    f"{chunk.uncompressed_len} its index declares"
                )
            return out
    except Exception as e:  # noqa: BLE001 - decompressor errors have many types
        raise StoreError(f"{path}: chunk at offset {chunk.start} does not decompress ({e})") from None
    raise StoreError(f"{path}: unsupported chunk compression {chunk.compression!r}")


def _build_index(path: Path, fd: int, summary: Summary) -> tuple[list[_Chunk], dict[str, tuple[int, _ChannelIndex]]]:
    """Per-topic ``log_time -> (chunk, offset)`` from the chunk indexes and MessageIndex records.

    Reads only the small index records (one pread per chunk). A file without message indexes
    (written with them switched off) falls back to walking each chunk's records once.
    """
    if not summary.chunk_indexes:
        raise StoreError(f"{path}: MCAP file has no chunk index")
    chunks: list[_Chunk] = []
    per_channel: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = collections.defaultdict(list)
    size = os.fstat(fd).st_size
    if len(summary.chunk_indexes) > size // _CHUNK_FIXED:
        raise StoreError(f"{path}: declares {len(summary.chunk_indexes)} chunks in a {size}-byte file (corrupt or crafted)")
    for k, ci in enumerate(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)):
        records_at = ci.chunk_start_offset + _CHUNK_FIXED + len(ci.compression.encode())
        records_len = ci.compressed_size
        _check_chunk_index(path, ci, records_at, size)
        chunk = _Chunk(ci.chunk_start_offset, ci.chunk_length, ci.compression, records_at, records_len, ci.uncompressed_size)
        chunks.append(chunk)
        if ci.message_index_offsets:
            block_at = min(ci.message_index_offsets.values())
            block = os.pread(fd, ci.message_index_length, block_at)
            if len(block) != ci.message_index_length:
                raise StoreError(f"{path}: message index of chunk at offset {ci.chunk_start_offset} runs past the end of the file")
            for cid, at in ci.message_index_offsets.items():
                times, offs = _parse_message_index(path, block, at - block_at, cid)
                per_channel[cid].append((times, offs, k))
        else:
            for cid, (times, offs) in _scan_chunk(path, _read_chunk_records(path, fd, chunk)).items():
                per_channel[cid].append((times, offs, k))
    indexes: dict[str, tuple[int, _ChannelIndex]] = {}
    for cid, parts in per_channel.items():
        ch = summary.channels.get(cid)
        if ch is None:
            raise StoreError(f"{path}: message index names unknown channel {cid}")
        times = np.concatenate([p[0] for p in parts])
        offs = np.concatenate([p[1] for p in parts])
        ks = np.concatenate([np.full(len(p[0]), p[2], np.int32) for p in parts])
        order = np.argsort(times, kind="stable")
        indexes[ch.topic] = (cid, _ChannelIndex(times[order], ks[order], offs[order]))
    return chunks, indexes


#: The largest decompressed chunk accepted (our writer makes 256 KiB chunks; other tools a few
#: MiB; one chunk holding a single 8K PNG-compressed frame stays well below this).
MAX_CHUNK_BYTES = 256 << 20
#: The smallest a Message record can be (opcode, length, channel, sequence, two times).
_MIN_MESSAGE_BYTES = _MSG_HEADER.size


def _check_declared(path: Path, info: SequenceInfo, size: int) -> None:
    """The metadata's counts and sizes against the file's own size and the limits, before any
    array or frame is allocated from them (a 118 KB file once declared 200,000,000 frames)."""
    try:
        check_fps(info.fps, str(path))
        check_frame_size(info.width, info.height, str(path))
    except InputError as e:
        raise StoreError(str(e)) from None
    if info.frame_count < 1 or info.frame_count * _MIN_MESSAGE_BYTES > size:
        raise StoreError(
            f"{path}: declares {info.frame_count} frames, which a {size}-byte file cannot hold (corrupt or crafted)"
        )


def _check_chunk_index(path: Path, ci: Any, records_at: int, size: int) -> None:
    """One chunk index's offsets and lengths lie inside the file and within the limits."""
    where = f"{path}: chunk index at offset {ci.chunk_start_offset}"
    if not 0 <= ci.chunk_start_offset <= ci.chunk_start_offset + ci.chunk_length <= size:
        raise StoreError(f"{path}: chunk at offset {ci.chunk_start_offset} runs past the end of the file")
    if not 0 <= ci.compressed_size <= ci.chunk_length or records_at + ci.compressed_size > ci.chunk_start_offset + ci.chunk_length:
        raise StoreError(f"{where} declares {ci.compressed_size} compressed bytes in a {ci.chunk_length}-byte chunk")
    if not 0 <= ci.uncompressed_size <= MAX_CHUNK_BYTES or (ci.compression == "" and ci.uncompressed_size != ci.compressed_size):
        raise StoreError(f"{where} declares {ci.uncompressed_size} uncompressed bytes (limit {MAX_CHUNK_BYTES})")
    offsets = list(ci.message_index_offsets.values())
    if offsets and not (
        0 <= ci.message_index_length <= size
        and all(0 <= o < size for o in offsets)
        and min(offsets) + ci.message_index_length <= size
    ):
        raise StoreError(f"{where} declares a {ci.message_index_length}-byte message index past the end of the file")


def _parse_message_index(path: Path, block: bytes, at: int, cid: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        op, _length = _REC_HEADER.unpack_from(block, at)
        got_cid, n_bytes = struct.unpack_from("<HI", block, at + _REC_HEADER.size)
    except struct.error:
        raise StoreError(f"{path}: truncated message index") from None
    start = at + _REC_HEADER.size + 6
    if op != _OP_MESSAGE_INDEX or got_cid != cid or n_bytes % 16 or start + n_bytes > len(block):
        raise StoreError(f"{path}: corrupt message index for channel {cid}")
    pairs = np.frombuffer(block, dtype="<u8", count=n_bytes // 8, offset=start).reshape(-1, 2)
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def _scan_chunk(path: Path, records: bytes) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    found: dict[int, tuple[list[int], list[int]]] = collections.defaultdict(lambda: ([], []))
    off = 0
    try:
        while off < len(records):
            op, length = _REC_HEADER.unpack_from(records, off)
            if op == _OP_MESSAGE:
                _op, _len, cid, _seq, log_time, _pub = _MSG_HEADER.unpack_from(records, off)
                found[cid][0].append(log_time)
                found[cid][1].append(off)
            off += _REC_HEADER.size + length
    except struct.error:
        raise StoreError(f"{path}: truncated chunk records") from None
    return {cid: (np.array(t, np.int64), np.array(o, np.int64)) for cid, (t, o) in found.items()}


def _check_frame_index(path: Path, info: SequenceInfo, indexes: dict[str, tuple[int, _ChannelIndex]]) -> np.ndarray:
    """Every frame ``i`` is present exactly once at ``frame_time_ns(i)``; returns those times."""
    if IMAGE_TOPIC not in indexes:
        raise StoreError(f"{path}: no {IMAGE_TOPIC} messages")
    _cid, idx = indexes[IMAGE_TOPIC]
    if len(idx.times) != info.frame_count:  # compared before frame_times_ns allocates that many
        raise StoreError(f"{path}: holds {len(idx.times)} frames but its metadata says {info.frame_count}")
    expected = frame_times_ns(info.frame_count, info.fps)
    if not np.array_equal(idx.times, expected):
        raise StoreError(
            f"{path}: holds {len(idx.times)} frames whose times do not match the "
            f"{info.frame_count} frames at {info.fps:g} fps in its metadata"
        )
    return expected


# --------------------------------------------------------------------------------------------
# Read-ahead (shared with video sources)
# --------------------------------------------------------------------------------------------
_END = object()


class _Failed:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


def read_ahead(items: Iterable[T], depth: int = 8) -> Iterator[T]:
    """Yield ``items`` in order while a background thread produces them up to ``depth`` ahead.

    ``items`` is iterated on the background thread only (a generator that reads and decodes
    frames is fine: cv2 releases the GIL, so decoding overlaps the consumer's work). The
    thread starts on the first ``next()``; when the consumer stops early (``break``,
    ``close()``, garbage collection) it is told to stop and is joined, so nothing leaks.
    An exception in the producer is re-raised in the consumer.
    """
    q: queue.Queue[object] = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if stop.is_set() or not put(item):
                    return
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            put(_Failed(e))
            return
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()  # run a generator's own cleanup now (e.g. release a VideoCapture)
        put(_END)

    def gen() -> Iterator[T]:
        t = threading.Thread(target=work, name="frame-read-ahead", daemon=True)
        t.start()
        try:
            while True:
                item = q.get()
                if item is _END:
                    return
                if isinstance(item, _Failed):
                    raise item.exc
                yield item  # type: ignore[misc]
        finally:
            stop.set()
            t.join()

    return gen()


# --------------------------------------------------------------------------------------------
# Imported ground truth
# --------------------------------------------------------------------------------------------
def read_imported_gt(session_dir: Path | str) -> list[Box | None] | None:
    """The ground truth imported at ingest (``--gt``): one Box or None (absent) per frame.

    ``None`` when the session was ingested without ground truth.
    """
    with FrameStore.open(session_dir) as fs:
        if not fs.has_topic(GT_BOX_TOPIC):
            return None
        out: list[Box | None] = [None] * len(fs)
        seen = 0
        for _seq, _t, rec in fs.iter_json(GT_BOX_TOPIC):
            try:
                i = int(rec["frame"])
                if not 0 <= i < len(fs):
                    raise ValueError(i)
                out[i] = None if rec.get("absent") else Box(float(rec["x"]), float(rec["y"]), float(rec["w"]), float(rec["h"]))
            except (KeyError, TypeError, ValueError, InputError):
                raise StoreError(f"{fs.path}: bad {GT_BOX_TOPIC} message {rec!r}") from None
            seen += 1
        if seen != len(fs):
            raise StoreError(f"{fs.path}: {seen} ground-truth boxes for {len(fs)} frames")
        return out
