"""The values a session is made of: tracks, cell changes, edits and their journal records.

Shared by every part of :class:`~drotrack_annotate.session.Session` (layers, history, store,
re-track); nothing here touches a file.
"""

from __future__ import annotations

import getpass
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drotrack_annotate.errors import InputError, StoreError
from drotrack_annotate.store.annotations import label_from_dict, label_to_dict
from drotrack_annotate.types import Box, BoxSource, FrameLabel

log = logging.getLogger(__name__)

KEY = "key"
IMP = "imp"
PROP = "prop"
LAYERS = (KEY, IMP, PROP)  # resolution order: a reviewer, then imported truth, then the tracker
TRACK = "track"
LOCK_FILE = ".lock"

#: What the prop layer may hold (reviewer sources live in ``key``, IMPORTED in ``imp``).
_PROP_SOURCES = (BoxSource.PROPOSAL, BoxSource.INTERPOLATED)


def _new_layers() -> dict[str, dict[int, FrameLabel]]:
    return {layer: {} for layer in LAYERS}


class NothingToTrack(InputError):
    """A retrack whose span is empty (the next frame is a keyframe, or the clip ends)."""


def default_reviewer() -> str:
    """Who is editing when the caller does not say: $DROTRACK_REVIEWER, else the OS user."""
    env = os.environ.get("DROTRACK_REVIEWER")
    if env:
        return env
    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no passwd entry in some containers
        return "unknown"


# --------------------------------------------------------------------------------------------
# Public values
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Track:
    """One labelled object."""

    track_id: int
    label: str


@dataclass(frozen=True, slots=True)
class Change:
    """One cell changed by an edit. ``frame`` is -1 and ``layer`` TRACK for track changes."""

    track_id: int
    frame: int
    layer: str  # "key" | "imp" | "prop" | "track"
    before: FrameLabel | Track | None
    after: FrameLabel | Track | None


@dataclass(frozen=True, slots=True)
class Edit:
    """One journalled edit: who changed what, when."""

    edit_id: str
    seq: int
    op: str  # set_box, accept, set_state, clear, import, add_track, retrack, undo, redo, ...
    reviewer: str
    time: float  # unix seconds
    changes: tuple[Change, ...]
    target: str | None = None  # undo: the edit undone; redo: the undo redone
    run_id: str | None = None
    #: Cells this edit changed that the history no longer holds (compacted: see
    #: :data:`~drotrack_annotate.session_history.HISTORY_CELLS`); such an edit cannot be undone.
    forgotten: int = 0

    @property
    def track_ids(self) -> tuple[int, ...]:
        return tuple(sorted({c.track_id for c in self.changes}))

    @property
    def frames(self) -> tuple[int, ...]:
        return tuple(sorted({c.frame for c in self.changes if c.frame >= 0}))


# --------------------------------------------------------------------------------------------
# (De)serialisation of edits
# --------------------------------------------------------------------------------------------
def _value_to_json(layer: str, v: FrameLabel | Track | None) -> Any:
    if v is None:
        return None
    if layer == TRACK:
        assert isinstance(v, Track)
        return {"id": v.track_id, "label": v.label}
    assert isinstance(v, FrameLabel)
    return label_to_dict(v)


def _value_from_json(layer: str, d: Any) -> FrameLabel | Track | None:
    if d is None:
        return None
    if layer == TRACK:
        return Track(int(d["id"]), str(d["label"]))
    return label_from_dict(d)


def edit_to_record(e: Edit) -> dict[str, Any]:
    rec: dict[str, Any] = {
        "v": 1,
        "seq": e.seq,
        "id": e.edit_id,
        "op": e.op,
        "rev": e.reviewer,
        "time": e.time,
        "changes": [
            {"t": c.track_id, "f": c.frame, "l": c.layer, "b": _value_to_json(c.layer, c.before), "a": _value_to_json(c.layer, c.after)}
            for c in e.changes
        ],
    }
    if e.target is not None:
        rec["target"] = e.target
    if e.run_id is not None:
        rec["run"] = e.run_id
    if e.forgotten:
        rec["forgotten"] = e.forgotten
    return rec


def edit_from_record(rec: dict[str, Any]) -> Edit:
    try:
        changes = tuple(
            Change(int(c["t"]), int(c["f"]), str(c["l"]), _value_from_json(c["l"], c["b"]), _value_from_json(c["l"], c["a"]))
            for c in rec["changes"]
        )
        return Edit(
            edit_id=str(rec["id"]),
            seq=int(rec["seq"]),
            op=str(rec["op"]),
            reviewer=str(rec.get("rev", "unknown")),
            time=float(rec.get("time", 0.0)),
            changes=changes,
            target=None if rec.get("target") is None else str(rec["target"]),
            run_id=None if rec.get("run") is None else str(rec["run"]),
            forgotten=int(rec.get("forgotten", 0)),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise StoreError(f"bad edit record seq={rec.get('seq')!r} ({type(e).__name__}: {e})") from None


def check_edit(e: Edit, frame_count: int) -> None:
    """StoreError naming the problem when ``e`` could not have been written by this tool: an
    unknown layer, a frame outside ``0 .. frame_count - 1``, a non-finite time or confidence,
    a label filed under another frame. Replaying such a record would break every later save
    (or raise deep inside the session), so it is refused where it is read."""
    if not math.isfinite(e.time):
        raise StoreError(f"time {e.time!r} is not a finite number")
    if e.forgotten < 0:
        raise StoreError(f"bad forgotten count {e.forgotten}")
    for c in e.changes:
        if c.layer not in (*LAYERS, TRACK):
            raise StoreError(f"unknown layer {c.layer!r} (known: {', '.join((*LAYERS, TRACK))})")
        if c.track_id < 1:
            raise StoreError(f"bad track id {c.track_id}")
        values = [v for v in (c.before, c.after) if v is not None]
        if c.layer == TRACK:
            if c.frame != -1 or any(not isinstance(v, Track) or v.track_id != c.track_id or not v.label.strip() for v in values):
                raise StoreError(f"bad track change for track {c.track_id}")
            continue
        if not 0 <= c.frame < frame_count:
            raise StoreError(f"frame {c.frame} out of range 0..{frame_count - 1}")
        for v in values:
            assert isinstance(v, FrameLabel)
            if v.frame != c.frame:
                raise StoreError(f"a label of frame {v.frame} filed under frame {c.frame}")
            if any(x is not None and not math.isfinite(x) for x in (v.time, v.confidence)):
                raise StoreError(f"frame {c.frame}: time or confidence is not a finite number")


# --------------------------------------------------------------------------------------------
# The session
# --------------------------------------------------------------------------------------------
class _StateLock:
    """A reentrant lock that runs callbacks queued while it is held once the outermost holder
    (per thread) has released it: change notifications never run under the lock."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._local = threading.local()

    def __enter__(self) -> "_StateLock":
        self._lock.acquire()
        self._local.depth = getattr(self._local, "depth", 0) + 1
        return self

    def __exit__(self, *exc: object) -> None:
        self._local.depth -= 1
        pending: list[Callable[[], None]] = []
        if self._local.depth == 0:
            pending, self._local.pending = getattr(self._local, "pending", []), []
        self._lock.release()
        for fn in pending:
            fn()

    def defer(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` when this thread no longer holds the lock (now if it does not)."""
        if getattr(self._local, "depth", 0) == 0:
            fn()
            return
        if not hasattr(self._local, "pending"):
            self._local.pending = []
        self._local.pending.append(fn)


Subscriber = Callable[[int, tuple[int, ...]], None]


def lerp_box(a: Box, b: Box, t: float) -> Box:
    """Linear interpolation of corners-and-size between two boxes, ``t`` in [0, 1]."""
    return Box(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.w + (b.w - a.w) * t, a.h + (b.h - a.h) * t)

