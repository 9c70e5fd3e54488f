"""The folded reviewer labels: ``SESSION/annotations.mcap`` (atomic replace on every save).

Layout (format_version 2)
- metadata ``drotrack.annotations``: format_version, last_seq (the journal seq folded into this
  file: replay on open starts after it), counts of stored cells and edits (so a damaged file
  says how much was lost), saved_at, frame_count, fps.
- ``/drotrack/session`` JSON, one message: tracks, next track id, flags.
- ``/drotrack/labels`` JSON, one message per track, layer (``key`` = reviewer keyframes,
  ``imp`` = imported ground truth, ``prop`` = tracker proposals / interpolation) and block of
  :data:`LABEL_BLOCK` frames: ``{"track", "layer", "block", "labels": [label, ...]}``,
  ``log_time`` = the time of the block's first stored frame.
- ``/drotrack/edits`` JSON, one message per run of edits of the history (who changed what,
  when; undo and redo are rebuilt from it; at most :data:`EDIT_BLOCK` edits and 32 KiB, or one
  larger edit alone), oldest first: a JSON array whose compact records are separated by
  ``",\n"`` (a compact record has no raw newline, so a reader splits the array without
  decoding it), ``log_time`` 0. A read-only open leaves these chunks compressed until the
  history is asked for (:class:`DeferredEdits`).
- ``/drotrack/annotations`` ``foxglove.ImageAnnotations``, one per frame at the frame's time:
  the resolved boxes of every track, so Foxglove shows the labels over ``frames.mcap``. In
  chunks of their own (:data:`OVERLAY_BLOCK` frames), after everything else: our readers skip
  them without decompressing.

Every message or run of messages is a chunk of its own, written by
:class:`~drotrack_annotate.store.mcapblocks.BlockWriter` from chunks kept across saves.

Format_version 1 (written up to commit 63a242c) had one message per cell on ``/drotrack/labels``
(the label dict with ``track`` and ``layer``) and one per edit on ``/drotrack/edits``; it is
read as well (``tests/data/annotations_v1``). Why blocks: mcap's Python writer costs a few
microseconds per message and compresses every chunk on every save, so a 5,000-frame track
cost 10,000 messages per save whatever changed, and a reader as many records and JSON
documents per open.

Labels travel as small dicts (:func:`label_to_dict` / :func:`label_from_dict`); the same dicts
are what the journal stores.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

from drotrack_annotate.errors import StoreError
from drotrack_annotate.fileio import atomic_write_under
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.mcapblocks import BlockWriter, encode_chunk
from drotrack_annotate.store.frames import frame_times_ns
from drotrack_annotate.store.salvage import ScannedMessage, ScanResult, scan
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus

log = logging.getLogger(__name__)

ANNOTATIONS_FILE = "annotations.mcap"
ANNOTATIONS_KIND = "drotrack.annotations"
FORMAT_VERSION = 2
CHUNK_SIZE = 32 << 10
#: Frames per ``/drotrack/labels`` message: a save after one edit re-encodes one block of one
#: layer (about 40 KB of JSON for proposals); a torn chunk loses about one block.
LABEL_BLOCK = 256
#: At most this many edits per ``/drotrack/edits`` message (and CHUNK_SIZE bytes of them).
EDIT_BLOCK = 256
#: Frames per chunk of the Foxglove overlay.
OVERLAY_BLOCK = 256

SESSION_TOPIC = "/drotrack/session"
LABELS_TOPIC = "/drotrack/labels"
EDITS_TOPIC = "/drotrack/edits"
ANNOTATIONS_TOPIC = "/drotrack/annotations"

#: Reviewed boxes green, proposals yellow, imported cyan (Foxglove overlay).
COLORS: dict[BoxSource, tuple[float, float, float, float]] = {
    BoxSource.CORRECTED: (0.1, 0.9, 0.2, 1.0),
    BoxSource.ACCEPTED: (0.1, 0.9, 0.2, 1.0),
    BoxSource.PROPOSAL: (1.0, 0.85, 0.0, 1.0),
    BoxSource.INTERPOLATED: (1.0, 0.55, 0.0, 1.0),
    BoxSource.IMPORTED: (0.0, 0.8, 1.0, 1.0),
    BoxSource.NONE: (0.6, 0.6, 0.6, 1.0),
}

_LABEL_SCHEMA = {
    "title": "drotrack.Label",
    "type": "object",
    "properties": {
        "track": {"type": "integer"},
        "layer": {"type": "string", "enum": ["key", "imp", "prop"]},
        "f": {"type": "integer"},
        "box": {"type": ["array", "null"], "items": {"type": "number"}},
        "state": {"type": "string"},
        "src": {"type": "string"},
        "rev": {"type": "string"},
        "time": {"type": "number"},
        "conf": {"type": "number"},
        "status": {"type": "string"},
        "run": {"type": "string"},
    },
}
_LABEL_BLOCK_SCHEMA = {
    "title": "drotrack.LabelBlock",
    "type": "object",
    "properties": {
        "track": {"type": "integer"},
        "layer": {"type": "string", "enum": ["key", "imp", "prop"]},
        "block": {"type": "integer"},
        "labels": {"type": "array", "items": {k: v for k, v in _LABEL_SCHEMA.items() if k != "title"}},
    },
}
_ANY_SCHEMA = {"title": "drotrack.Record", "type": "object"}
_EDITS_SCHEMA = {"title": "drotrack.Edits", "type": "array", "items": {"type": "object"}}


# --------------------------------------------------------------------------------------------
# Labels <-> dicts (the journal and this file share them)
# --------------------------------------------------------------------------------------------
def label_to_dict(lab: FrameLabel) -> dict[str, Any]:
    """A compact JSON-ready dict; None fields are left out. Floats round-trip exactly."""
    d: dict[str, Any] = {"f": lab.frame, "box": None if lab.box is None else list(lab.box.as_tuple())}
    if lab.state is not FrameState.PRESENT:
        d["state"] = lab.state.value
    d["src"] = lab.source.value
    if lab.reviewer is not None:
        d["rev"] = lab.reviewer
    if lab.time is not None:
        d["time"] = lab.time
    if lab.confidence is not None:
        d["conf"] = lab.confidence
    if lab.status is not None:
        d["status"] = lab.status.value
    if lab.run_id is not None:
        d["run"] = lab.run_id
    return d


def label_from_dict(d: Mapping[str, Any]) -> FrameLabel:
    """Inverse of :func:`label_to_dict`; a malformed dict raises StoreError."""
    try:
        b = d.get("box")
        status = d.get("status")
        t = d.get("time")
        conf = d.get("conf")
        return FrameLabel(
            frame=int(d["f"]),
            box=None if b is None else _box(b),
            # Dict look-ups, not Enum(value) calls: a session open decodes every label.
            state=_STATES[d.get("state", "present")],
            source=_SOURCES[d.get("src", "none")],
            reviewer=d.get("rev"),
            time=None if t is None else _finite(t, "time"),
            confidence=None if conf is None else _finite(conf, "conf"),
            status=None if status is None else _STATUSES[status],
            run_id=d.get("run"),
        )
    except KeyError as e:
        raise StoreError(f"bad label record {repr(d)[:200]} (missing or unknown {e})") from None
    except (TypeError, ValueError, AttributeError) as e:
        raise StoreError(f"bad label record {repr(d)[:200]} ({e})") from None


_STATES = {s.value: s for s in FrameState}
_SOURCES = {s.value: s for s in BoxSource}
_STATUSES = {s.value: s for s in TrackStatus}


def _box(b: Any) -> Box:
    if len(b) != 4:
        raise ValueError(f"box {b!r} is not [x, y, w, h]")
    return Box(float(b[0]), float(b[1]), float(b[2]), float(b[3]))


def _finite(v: Any, name: str) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"{name} {v!r} is not a finite number")
    return f


# --------------------------------------------------------------------------------------------
# The folded state
# --------------------------------------------------------------------------------------------
@dataclass(slots=True)
class Folded:
    """What ``annotations.mcap`` holds: the session state as of journal seq ``last_seq``."""

    last_seq: int = 0
    #: ``/drotrack/session`` payload: {"tracks": [{"id", "label"}...], "next_track_id", ...}.
    session: dict[str, Any] = field(default_factory=dict)
    #: (track_id, layer, label) for every stored cell.
    cells: list[tuple[int, str, FrameLabel]] = field(default_factory=list)
    #: The edit history, oldest first, as journal records: dicts, or their compact JSON bytes
    #: (what :func:`read_annotations` gives, left undecoded: a reader that does not need the
    #: history, such as ``info``, never pays for it; a writer passes cached bytes back).
    edits: "list[dict[str, Any] | bytes] | DeferredEdits" = field(default_factory=list)
    #: Read back: False when the file was truncated/damaged and only part was recovered.
    complete: bool = True
    warnings: list[str] = field(default_factory=list)


def write_annotations(
    path: Path,
    folded: Folded,
    *,
    fps: float,
    frame_count: int,
    resolved: Mapping[int, Mapping[int, FrameLabel]] | None = None,
    cache: dict[Any, tuple[Any, Any]] | None = None,
) -> None:
    """Write ``folded`` to ``path`` atomically (temp file, fsync, rename, fsync dir).

    ``resolved``: track_id -> frame -> the resolved label, shown in Foxglove.
    ``cache``: kept by the caller across saves; each chunk (a block of labels, a run of edits,
    a block of overlay frames) is encoded again only when what it holds changed (labels are
    immutable, and tuples compare their items by identity first), so a save after one edit
    encodes two or three chunks, not every frame.
    """
    cache = {} if cache is None else cache
    times = frame_times_ns(frame_count, fps).tolist()
    with atomic_write_under(path.parent, path.name, "wb") as fh:
        w = BlockWriter(fh, library=mcapio.LIBRARY)
        # Metadata first (before the schemas: the protobuf one is KiBs): a damaged file still
        # tells how many messages it should hold.
        mcapio.add_kind_metadata(
            w,
            ANNOTATIONS_KIND,
            FORMAT_VERSION,
            {
                "last_seq": int(folded.last_seq),
                "cells": len(folded.cells),
                "edits": len(folded.edits),
                "saved_at": time.time(),
                # The tracks also here: metadata precedes the chunks, so a torn file keeps them.
                "session": json.dumps(folded.session),
                "fps": float(fps),
                "frame_count": int(frame_count),
            },
        )
        sess_c = mcapio.json_channel(w, SESSION_TOPIC, "drotrack.Session", _ANY_SCHEMA)
        lab_c = mcapio.json_channel(w, LABELS_TOPIC, "drotrack.LabelBlock", _LABEL_BLOCK_SCHEMA)
        edit_c = mcapio.json_channel(w, EDITS_TOPIC, "drotrack.Edits", _EDITS_SCHEMA)
        ann_c = mcapio.protobuf_channel(w, ANNOTATIONS_TOPIC, ImageAnnotations)
        # One chunk per message or run of messages, each kept in ``cache`` with the immutable
        # parts it was made of: a save re-encodes only the chunks whose parts changed.
        w.chunk(encode_chunk([(sess_c, 0, 0, 0, json.dumps(folded.session).encode())]))
        for (track_id, layer, block), labs in _label_blocks(folded.cells):
            key = ("labels", track_id, layer, block)
            hit = cache.get(key)
            if hit is None or hit[0] != labs:
                rec = {"track": track_id, "layer": layer, "block": block, "labels": [label_to_dict(lab) for lab in labs]}
                t = times[labs[0].frame]
                data = json.dumps(rec, separators=(",", ":"), allow_nan=False).encode()
                hit = cache[key] = (labs, encode_chunk([(lab_c, t, t, block, data)]))
            w.chunk(hit[1])
        for k, run in enumerate(_edit_runs([_edit_record(e) for e in folded.edits])):
            key = ("edits", k)
            hit = cache.get(key)
            if hit is None or hit[0] != run:
                hit = cache[key] = (run, encode_chunk([(edit_c, 0, 0, k, b"[" + b",\n".join(run) + b"]")]))
            w.chunk(hit[1])
        if resolved is not None:
            tracks = [resolved[tid] for tid in sorted(resolved)]
            for first in range(0, frame_count, OVERLAY_BLOCK):
                frames = range(first, min(first + OVERLAY_BLOCK, frame_count))
                # Every track's label on every frame of the block, in a fixed order: equal to
                # the kept one, the block's chunk is the kept one (labels compare by identity first).
                labs = tuple(m.get(f) for f in frames for m in tracks)
                key = ("overlay", first)
                hit = cache.get(key)
                if hit is None or hit[0] != labs:
                    msgs = [(ann_c, times[f], times[f], f, _overlay(cache, [m[f] for m in tracks if f in m], f, times[f])) for f in frames]
                    hit = cache[key] = (labs, encode_chunk(msgs))
                w.chunk(hit[1])
        w.finish()


def _overlay(cache: dict[Any, tuple[Any, Any]], labs: list[FrameLabel], frame: int, t: int) -> bytes:
    """The frame's ``foxglove.ImageAnnotations``, encoded again only when its labels changed."""
    key = ("frame", frame)
    hit = cache.get(key)
    if hit is None or hit[0] != labs:
        boxes = [(lab.box, COLORS.get(lab.source, COLORS[BoxSource.NONE])) for lab in labs if lab.box is not None]
        hit = cache[key] = (labs, mcapio.box_annotations(boxes, t).SerializeToString())
    return hit[1]


def _edit_runs(records: list[bytes]) -> list[tuple[bytes, ...]]:
    """The edit records in runs of at most EDIT_BLOCK records and CHUNK_SIZE bytes (a larger
    record alone): fixed by the records themselves, so unchanged runs keep their chunks."""
    runs: list[tuple[bytes, ...]] = []
    run: list[bytes] = []
    size = 0
    for r in records:
        if run and (len(run) == EDIT_BLOCK or size + len(r) > CHUNK_SIZE):
            runs.append(tuple(run))
            run, size = [], 0
        run.append(r)
        size += len(r)
    if run:
        runs.append(tuple(run))
    return runs


def _label_blocks(cells: list[tuple[int, str, FrameLabel]]) -> list[tuple[tuple[int, str, int], tuple[FrameLabel, ...]]]:
    """The cells grouped by (track, layer, frame // LABEL_BLOCK), each group in frame order."""
    groups: dict[tuple[int, str, int], list[FrameLabel]] = {}
    for track_id, layer, lab in cells:
        groups.setdefault((track_id, layer, lab.frame // LABEL_BLOCK), []).append(lab)
    return [(k, tuple(sorted(v, key=lambda lab: lab.frame))) for k, v in sorted(groups.items())]


def _edit_record(e: dict[str, Any] | bytes) -> bytes:
    """One edit's compact JSON, with no raw newline (the separator of an edits block)."""
    if isinstance(e, bytes) and b"\n" not in e:
        return e
    rec = json.loads(e) if isinstance(e, bytes) else e
    return json.dumps(rec, separators=(",", ":"), allow_nan=False).encode()


def _count(raw: str | None, file_size: int) -> int | None:
    """The metadata's edit count, when it is one a file of this size can hold."""
    try:
        n = int(raw) if raw is not None else -1
    except ValueError:
        return None
    return n if 0 <= n <= file_size else None


def _history_records(messages: list[ScannedMessage]) -> list[bytes]:
    """The edit records of the ``/drotrack/edits`` messages, oldest first, undecoded. One message
    at a time is split and let go: the history can hold megabytes."""
    out: list[bytes] = []
    pending = [m.data for m in messages if m.topic == EDITS_TOPIC][::-1]
    messages.clear()
    while pending:
        out.extend(_edit_records(pending.pop()))
    return out


def _edit_records(data: bytes) -> list[bytes]:
    """The edit records of one ``/drotrack/edits`` message, undecoded: a block (version 2) is
    split on its separators; a single record (version 1) is itself."""
    if not data.startswith(b"["):
        return [data]
    # Split on the newline alone (a one-byte search; ",\n" is a slow one in JSON full of commas),
    # then trim the separator's comma and the brackets: the history can hold megabytes.
    parts = data.split(b"\n")
    parts[0] = parts[0][1:]
    parts[-1] = parts[-1][:-1] if parts[-1].endswith(b"]") else b""
    return [r[:-1] if r.endswith(b",") else r for r in parts if r]


class DeferredEdits:
    """The history of a finished fold, still compressed: its records come on first iteration.

    A read-only open (``info``, ``queue``, export) rarely needs the history; decompressing and
    splitting its megabytes cost more than the rest of the open. ``len`` is the count the
    file's metadata declares (the file is whole: its data-section CRC was checked)."""

    def __init__(self, res: ScanResult, count: int) -> None:
        self._res: ScanResult | None = res
        self._count = count
        self._records: list[bytes] | None = None

    def __len__(self) -> int:
        return self._count if self._records is None else len(self._records)

    def __iter__(self) -> Iterator[bytes]:
        if self._records is None:
            assert self._res is not None
            messages = self._res.deferred_messages()
            if self._res.error:
                log.warning("%s: history damaged (%s); read up to the damage", self._res.path, self._res.error)
            self._records = _history_records(messages)
            self._res = None
        return iter(self._records)


def read_annotations(path: Path, defer_history: bool = False) -> Folded:
    """Read ``path`` back; a damaged file gives what could be recovered (and warnings).

    ``defer_history``: a finished file's history is left compressed until first iterated
    (:class:`DeferredEdits`); a damaged one is always read now, so its warning counts it.
    A file from a newer format version raises StoreError.
    """
    res = scan(path, skip_topics=frozenset({ANNOTATIONS_TOPIC}), defer_topics=frozenset({EDITS_TOPIC}))
    meta = res.metadata.get(ANNOTATIONS_KIND)
    if meta is None:
        raise StoreError(f"{path}: not a drotrack-annotate annotations file (no {ANNOTATIONS_KIND!r} metadata)")
    mcapio.check_format_version(path, meta, FORMAT_VERSION)
    out = Folded(last_seq=int(meta.get("last_seq", "0")), complete=res.complete)
    sessions = res.json_on(SESSION_TOPIC)
    if sessions:
        out.session = sessions[-1]
    else:
        try:
            out.session = json.loads(meta.get("session", "{}"))
        except ValueError:
            out.session = {}
    bad = 0
    for rec in res.json_on(LABELS_TOPIC):
        try:
            track_id, layer = int(rec["track"]), str(rec["layer"])
            # Version 2: a block of labels; version 1: the message is the label.
            labels = rec["labels"] if "labels" in rec else [rec]
            if not isinstance(labels, list):
                raise ValueError("labels is not a list")
        except (KeyError, ValueError, TypeError):
            bad += 1
            continue
        for d in labels:
            try:
                out.cells.append((track_id, layer, label_from_dict(d)))
            except StoreError:
                bad += 1
    if bad:
        out.warnings.append(f"{path}: skipped {bad} bad label records")
    res.messages.clear()  # decoded above; the history's own messages are in res.deferred
    count = _count(meta.get("edits"), path.stat().st_size)
    if res.complete and defer_history and count is not None:
        out.edits = DeferredEdits(res, count)
        return out
    edit_messages = res.deferred_messages()
    out.complete = res.complete
    recovered = res.recovered + len(edit_messages)
    out.edits = _history_records(edit_messages)
    if not res.complete:
        want_cells = int(meta.get("cells", "0"))
        want_edits = int(meta.get("edits", "0"))
        out.warnings.append(
            f"{path}: damaged ({res.error}); recovered {len(out.cells)} of {want_cells} labels "
            f"and {len(out.edits)} of {want_edits} history entries ({recovered} messages)"
        )
    for w in out.warnings:
        log.warning("%s", w)
    return out
