"""The folded reviewer labels: ``SESSION/annotations.mcap`` (atomic replace on every save).

Layout (format_version 1)
- metadata ``drotrack.annotations``: format_version, last_seq (the journal seq folded into this
  file: replay on open starts after it), counts of every topic below (so a damaged file says
  how much was lost), saved_at, frame_count, fps.
- ``/drotrack/session`` JSON, one message: tracks, next track id, flags.
- ``/drotrack/labels`` JSON, one message per stored cell (track, layer ``key`` = reviewer
  keyframes, ``imp`` = imported ground truth, ``prop`` = tracker proposals / interpolation),
  ``log_time`` = the frame's time.
- ``/drotrack/edits`` JSON, one message per edit of the history (who changed what, when; undo
  and redo are rebuilt from it), ``log_time`` = the edit's wall-clock time.
- ``/drotrack/annotations`` ``foxglove.ImageAnnotations``, one per frame at the frame's time:
  the resolved boxes of every track, so Foxglove shows the labels over ``frames.mcap``.

Labels travel as small dicts (:func:`label_to_dict` / :func:`label_from_dict`); the same dicts
are what the journal stores.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.writer import CompressionType, Writer

from drotrack_annotate.errors import StoreError
from drotrack_annotate.fileio import atomic_write_under
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.frames import frame_times_ns
from drotrack_annotate.store.salvage import scan
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus

log = logging.getLogger(__name__)

ANNOTATIONS_FILE = "annotations.mcap"
ANNOTATIONS_KIND = "drotrack.annotations"
FORMAT_VERSION = 1
CHUNK_SIZE = 32 << 10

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
_ANY_SCHEMA = {"title": "drotrack.Record", "type": "object"}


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
        return FrameLabel(
            frame=int(d["f"]),
            box=None if b is None else Box(*(float(v) for v in b)),
            state=FrameState(d.get("state", FrameState.PRESENT.value)),
            source=BoxSource(d.get("src", BoxSource.NONE.value)),
            reviewer=d.get("rev"),
            time=None if d.get("time") is None else _finite(d["time"], "time"),
            confidence=None if d.get("conf") is None else _finite(d["conf"], "conf"),
            status=None if d.get("status") is None else TrackStatus(d["status"]),
            run_id=d.get("run"),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise StoreError(f"bad label record {repr(d)[:200]} ({e})") from None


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
    edits: list[dict[str, Any] | bytes] = field(default_factory=list)
    #: Read back: False when the file was truncated/damaged and only part was recovered.
    complete: bool = True
    warnings: list[str] = field(default_factory=list)


def write_annotations(
    path: Path,
    folded: Folded,
    *,
    fps: float,
    frame_count: int,
    resolved: Mapping[int, list[tuple[int, FrameLabel]]] | None = None,
    cache: dict[Any, tuple[Any, bytes]] | None = None,
) -> None:
    """Write ``folded`` to ``path`` atomically (temp file, fsync, rename, fsync dir).

    ``resolved``: frame -> [(track_id, label)] of resolved boxes to show in Foxglove.
    ``cache``: kept by the caller across saves; each cell's JSON and each frame's overlay are
    encoded again only when their labels changed (labels are immutable: compared by identity),
    so a save after one edit encodes one cell, not every frame.
    """
    cache = {} if cache is None else cache
    with atomic_write_under(path.parent, path.name, "wb") as fh:
        # zstd: this file is all JSON, which compresses ~10x. Small chunks: a torn copy loses
        # at most one 32 KiB run of labels, not the whole file.
        w = Writer(fh, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_crcs=True)
        w.start(profile="", library=mcapio.LIBRARY)
        sess_c = mcapio.json_channel(w, SESSION_TOPIC, "drotrack.Session", _ANY_SCHEMA)
        lab_c = mcapio.json_channel(w, LABELS_TOPIC, "drotrack.Label", _LABEL_SCHEMA)
        edit_c = mcapio.json_channel(w, EDITS_TOPIC, "drotrack.Edit", _ANY_SCHEMA)
        ann_c = mcapio.protobuf_channel(w, ANNOTATIONS_TOPIC, ImageAnnotations)
        # Metadata first: a damaged file still tells how many messages it should hold.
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
        w.add_message(sess_c, 0, json.dumps(folded.session).encode(), 0, 0)
        times = frame_times_ns(frame_count, fps).tolist()
        for track_id, layer, lab in sorted(folded.cells, key=lambda c: (c[2].frame, c[0], c[1])):
            t = times[lab.frame]
            key = ("cell", track_id, layer, lab.frame)
            hit = cache.get(key)
            if hit is None or hit[0] is not lab:
                hit = cache[key] = (lab, json.dumps({"track": track_id, "layer": layer, **label_to_dict(lab)}).encode())
            w.add_message(lab_c, t, hit[1], t, lab.frame)
        for k, e in enumerate(folded.edits):
            # log_time 0: the edit's wall-clock time is inside the record; reading its bytes
            # back is all a writer of cached records needs (no decode per save).
            data = e if isinstance(e, bytes) else json.dumps(e, separators=(",", ":"), allow_nan=False).encode()
            w.add_message(edit_c, 0, data, 0, k)
        if resolved is not None:
            for frame in range(frame_count):
                t = times[frame]
                labs = tuple(lab for _tid, lab in resolved.get(frame, []))
                key = ("overlay", frame)
                hit = cache.get(key)
                if hit is None or len(hit[0]) != len(labs) or any(a is not b for a, b in zip(hit[0], labs)):
                    boxes = [(lab.box, COLORS.get(lab.source, COLORS[BoxSource.NONE])) for lab in labs if lab.box is not None]
                    hit = cache[key] = (labs, mcapio.box_annotations(boxes, t).SerializeToString())
                w.add_message(ann_c, t, hit[1], t, frame)
        w.finish()


def read_annotations(path: Path) -> Folded:
    """Read ``path`` back; a damaged file gives what could be recovered (and warnings).

    A file from a newer format version raises StoreError.
    """
    res = scan(path)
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
    for rec in res.json_on(LABELS_TOPIC):
        try:
            out.cells.append((int(rec["track"]), str(rec["layer"]), label_from_dict(rec)))
        except (KeyError, ValueError, StoreError):
            out.warnings.append(f"{path}: skipped a bad label record")
    out.edits = [m.data for m in res.on(EDITS_TOPIC)]
    if not res.complete:
        want_cells = int(meta.get("cells", "0"))
        want_edits = int(meta.get("edits", "0"))
        out.warnings.append(
            f"{path}: damaged ({res.error}); recovered {len(out.cells)} of {want_cells} labels "
            f"and {len(out.edits)} of {want_edits} history entries ({res.recovered} messages)"
        )
    for w in out.warnings:
        log.warning("%s", w)
    return out
