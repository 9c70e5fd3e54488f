"""The annotation session: tracks, per-frame labels, keyframes, retrack, undo/redo, queue.

The model under the review UI, the CLI and export. A session is a folder (see
docs/ARCHITECTURE.md): ``frames.mcap`` (never rewritten), ``annotations.mcap`` (the folded
labels), ``journal.jsonl`` (edits since the last fold, fsynced) and ``runs/*.mcap``.

State, per track, in two layers:

* ``key``: what a reviewer said (CORRECTED box, ACCEPTED proposal, or an explicit state such as
  ABSENT). These are the keyframes; tracker output never overwrites them.
* ``prop``: proposals (tracker PROPOSAL, INTERPOLATED, IMPORTED ground truth). A retrack
  replaces proposals only. A frame's label is the key cell if any, else the prop cell.

Every edit is a list of cell changes (before -> after). It is appended to the journal and
fsynced *before* it is applied, so an acknowledged edit survives a crash; undo applies the
inverse as a new edit (cells changed since by someone else are left alone: last writer wins,
the history keeps both). Replay on open applies the ``after`` values of journal records newer
than the fold's ``last_seq``: exactly once, whatever the crash point.
"""

from __future__ import annotations

import contextlib
import fcntl
import getpass
import logging
import math
import os
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError, SourceError, StoreError
from drotrack_annotate.store.annotations import (
    ANNOTATIONS_FILE,
    Folded,
    label_from_dict,
    label_to_dict,
    read_annotations,
    write_annotations,
)
from drotrack_annotate.store.frames import FRAMES_FILE, FrameStore
from drotrack_annotate.store.journal import JOURNAL_NAME, Journal, read_journal
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo, TrackStatus

log = logging.getLogger(__name__)

KEY = "key"
PROP = "prop"
TRACK = "track"
LOCK_FILE = ".lock"

#: Reviewer sources live in the key layer; everything else is a proposal.
_KEY_SOURCES = (BoxSource.CORRECTED, BoxSource.ACCEPTED)
_PROP_SOURCES = (BoxSource.PROPOSAL, BoxSource.INTERPOLATED, BoxSource.IMPORTED)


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
    layer: str  # "key" | "prop" | "track"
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
            target=rec.get("target"),
            run_id=rec.get("run"),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise StoreError(f"bad edit record seq={rec.get('seq')!r} ({e})") from None


# --------------------------------------------------------------------------------------------
# The session
# --------------------------------------------------------------------------------------------
Subscriber = Callable[[int, tuple[int, ...]], None]


class Session:
    """An open annotation session. Thread-safe (one RLock around all state).

    Use :meth:`create` after ingest, :meth:`open` afterwards; :meth:`close` (or ``with``) saves.
    """

    def __init__(self, root: Path, frames: FrameStore, read_only: bool, autosave_s: float | None) -> None:
        self.root = root
        self.frames = frames
        self.read_only = read_only
        self._lock = threading.RLock()
        self._tracks: dict[int, Track] = {}
        self._layers: dict[int, dict[str, dict[int, FrameLabel]]] = {}
        self._history: list[Edit] = []
        self._by_id: dict[str, Edit] = {}
        self._undo: list[str] = []
        self._redo: list[str] = []
        self._seq = 0
        self._folded_seq = 0
        self._next_track_id = 1
        self._flags: dict[str, Any] = {}
        self._subscribers: list[Subscriber] = []
        self._journal = Journal(root / JOURNAL_NAME, read_only=read_only)
        self._lock_fd: int | None = None
        self._closed = False
        #: Problems met on open (torn journal line, damaged files); also logged.
        self.warnings: list[str] = []
        self._autosave_s = autosave_s
        self._autosave_stop = threading.Event()
        self._autosave_thread: threading.Thread | None = None
        self._runs_cache: dict[str, Any] = {}

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def create(cls, session_dir: Path | str, **kw: Any) -> "Session":
        """Start labelling a freshly ingested session (``frames.mcap`` must exist)."""
        root = Path(session_dir)
        if (root / ANNOTATIONS_FILE).exists() or (root / JOURNAL_NAME).exists():
            raise StoreError(f"{root}: already a labelling session (open it instead)")
        return cls.open(root, **kw)

    @classmethod
    def open(cls, session_dir: Path | str, read_only: bool = False, autosave_s: float | None = 60.0) -> "Session":
        """Open a session: load the fold, replay the journal, import ingest ground truth once.

        ``read_only``: no lock, no writes (``info``, ``queue``, export). Otherwise the session
        is locked against a second writing process. ``autosave_s``: fold the journal into
        ``annotations.mcap`` this often in a background thread (None: only on save/close).
        """
        root = Path(session_dir)
        if not root.is_dir():
            raise SourceError(f"{root}: no such session folder")
        if not (root / FRAMES_FILE).is_file():
            raise SourceError(f"{root}: not a session (no {FRAMES_FILE}; run `drotrack-annotate ingest` first)")
        lock_fd = None if read_only else _lock_session(root)
        try:
            frames = FrameStore.open(root)
        except BaseException:
            if lock_fd is not None:
                os.close(lock_fd)
            raise
        s = cls(root, frames, read_only, autosave_s)
        s._lock_fd = lock_fd
        try:
            s._load()
            if not read_only:
                (root / "runs").mkdir(exist_ok=True)
                s._import_ingest_gt()
                if not (root / ANNOTATIONS_FILE).exists():
                    s.save()
                s._start_autosave()
        except BaseException:
            s._release()
            raise
        return s

    def _load(self) -> None:
        ann = self.root / ANNOTATIONS_FILE
        if ann.exists():
            folded = read_annotations(ann)
            self.warnings.extend(folded.warnings)
            self._folded_seq = self._seq = folded.last_seq
            sess = folded.session
            for t in sess.get("tracks", []):
                tr = Track(int(t["id"]), str(t["label"]))
                self._tracks[tr.track_id] = tr
                self._layers[tr.track_id] = {KEY: {}, PROP: {}}
            self._next_track_id = int(sess.get("next_track_id", max(self._tracks, default=0) + 1))
            self._flags = dict(sess.get("flags", {}))
            for track_id, layer, lab in folded.cells:
                self._layers.setdefault(track_id, {KEY: {}, PROP: {}})[layer][lab.frame] = lab
            for rec in folded.edits:
                self._remember(edit_from_record(rec))
        jr = read_journal(self._journal.path)
        for w in jr.warnings:
            log.warning("%s", w)
        self.warnings.extend(jr.warnings)
        replayed = 0
        for rec in jr.records:
            seq = int(rec["seq"])
            if seq <= self._seq:
                continue  # already folded (crash between the fold's rename and truncation)
            e = edit_from_record(rec)
            self._apply(e.changes)
            self._remember(e)
            self._seq = seq
            replayed += 1
        if replayed:
            log.info("%s: replayed %d journalled edits", self.root, replayed)
        self.replayed = replayed
        self._journal.repair(jr)

    def _import_ingest_gt(self) -> None:
        """Ground truth given to ``ingest --gt`` becomes track 1 (IMPORTED), once per session."""
        if self._flags.get("gt_imported"):
            return
        from drotrack_annotate.store.frames import read_imported_gt

        gt = read_imported_gt(self.root)
        with self._lock:
            if gt is None:
                return
            now = time.time()
            labels = [
                FrameLabel(
                    frame=i,
                    box=b,
                    state=FrameState.PRESENT if b is not None else FrameState.ABSENT,
                    source=BoxSource.IMPORTED,
                    reviewer="ingest",
                    time=now,
                )
                for i, b in enumerate(gt)
            ]
            track_id = self._next_track_id
            changes = [self._track_change(track_id, "object")]
            changes += self._import_changes(track_id, labels, "ingest", now)
            self._commit("import_gt", "ingest", changes)

    def _start_autosave(self) -> None:
        if self._autosave_s is None or self._autosave_s <= 0:
            return

        def loop() -> None:
            while not self._autosave_stop.wait(self._autosave_s):
                try:
                    if self._seq != self._folded_seq:
                        self.save()
                except Exception as e:  # noqa: BLE001 - keep editing even if a fold fails
                    log.warning("%s: autosave failed: %s", self.root, e)

        self._autosave_thread = threading.Thread(target=loop, name="session-autosave", daemon=True)
        self._autosave_thread.start()

    # -- closing ------------------------------------------------------------------------------
    def close(self) -> None:
        """Save (fold the journal) and release the session. Idempotent."""
        if self._closed:
            return
        self._autosave_stop.set()
        if self._autosave_thread is not None:
            self._autosave_thread.join(timeout=10)
        try:
            if not self.read_only:
                self.save()
        finally:
            self._release()

    def _release(self) -> None:
        self._closed = True
        self._journal.close()
        with contextlib.suppress(Exception):
            self.frames.close()
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is in it ------------------------------------------------------------------------
    @property
    def info(self) -> SequenceInfo:
        return self.frames.info

    def __len__(self) -> int:
        return self.frames.info.frame_count

    def tracks(self) -> list[Track]:
        with self._lock:
            return [self._tracks[k] for k in sorted(self._tracks)]

    def track(self, track_id: int) -> Track:
        with self._lock:
            self._check_track(track_id)
            return self._tracks[track_id]

    def labels(self, track_id: int) -> list[FrameLabel]:
        """One resolved label per frame (keyframe > proposal > nothing)."""
        with self._lock:
            self._check_track(track_id)
            keys = self._layers[track_id][KEY]
            props = self._layers[track_id][PROP]
            return [keys.get(i) or props.get(i) or FrameLabel(i, None) for i in range(len(self))]

    def label(self, track_id: int, frame: int) -> FrameLabel:
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            return self._resolved(track_id, frame)

    def proposal(self, track_id: int, frame: int) -> FrameLabel | None:
        """The proposal under a keyframe (what the tracker/import said), or None."""
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            return self._layers[track_id][PROP].get(frame)

    def keyframes(self, track_id: int) -> list[int]:
        with self._lock:
            self._check_track(track_id)
            return sorted(self._layers[track_id][KEY])

    def history(self, track_id: int | None = None, frame: int | None = None) -> list[Edit]:
        """Every edit (oldest first) touching ``track_id`` / ``frame`` (None: any)."""
        with self._lock:
            out = []
            for e in self._history:
                if track_id is not None and track_id not in e.track_ids:
                    continue
                if frame is not None and not any(
                    c.frame == frame and (track_id is None or c.track_id == track_id) for c in e.changes
                ):
                    continue
                out.append(e)
            return out

    @property
    def last_seq(self) -> int:
        """The seq of the newest acknowledged edit."""
        return self._seq

    @property
    def pending_edits(self) -> int:
        """Edits in the journal not yet folded into ``annotations.mcap``."""
        return self._seq - self._folded_seq

    def can_undo(self, reviewer: str | None = None) -> bool:
        with self._lock:
            return self._find(self._undo, reviewer) is not None

    def can_redo(self, reviewer: str | None = None) -> bool:
        with self._lock:
            return self._find(self._redo, reviewer) is not None

    # -- edits --------------------------------------------------------------------------------
    def add_track(self, label: str = "object", reviewer: str | None = None) -> int:
        """A new empty track; returns its id (ids are never reused)."""
        if not isinstance(label, str) or not label.strip():
            raise InputError(f"track label must be a non-empty string, got {label!r}")
        with self._lock:
            track_id = self._next_track_id
            self._commit("add_track", reviewer, [self._track_change(track_id, label.strip())])
            return track_id

    def rename_track(self, track_id: int, label: str, reviewer: str | None = None) -> None:
        if not isinstance(label, str) or not label.strip():
            raise InputError(f"track label must be a non-empty string, got {label!r}")
        with self._lock:
            self._check_track(track_id)
            before = self._tracks[track_id]
            self._commit("rename_track", reviewer, [Change(track_id, -1, TRACK, before, Track(track_id, label.strip()))])

    def set_box(self, track_id: int, frame: int, box: Box, reviewer: str | None = None) -> FrameLabel:
        """A reviewer's box (drawn or corrected): the frame becomes a CORRECTED keyframe.

        A box partly outside the frame is clipped; one entirely outside or of zero size is
        refused (InputError).
        """
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            if not isinstance(box, Box):
                raise InputError(f"set_box needs a Box, got {type(box).__name__}")
            box = box.validate_in_frame(self.info.width, self.info.height)
            cur = self._resolved(track_id, frame)
            state = cur.state if cur.state is FrameState.OCCLUDED and cur.is_keyframe else FrameState.PRESENT
            lab = self._reviewer_label(frame, box, state, BoxSource.CORRECTED, reviewer)
            self._commit("set_box", reviewer, [self._key_change(track_id, frame, lab)])
            return lab

    def accept(self, track_id: int, frame: int, reviewer: str | None = None) -> FrameLabel:
        """Accept the frame's proposal (or imported box) as it is: an ACCEPTED keyframe.

        Accepting a frame that already is a keyframe changes nothing. Nothing to accept (no
        proposal, no state) is an InputError.
        """
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            cur = self._resolved(track_id, frame)
            if cur.is_keyframe:
                return cur
            if cur.source is BoxSource.NONE:
                raise InputError(f"track {track_id} frame {frame}: no proposal to accept (draw a box)")
            lab = self._reviewer_label(frame, cur.box, cur.state, BoxSource.ACCEPTED, reviewer, cur.confidence, cur.status, cur.run_id)
            self._commit("accept", reviewer, [self._key_change(track_id, frame, lab)])
            return lab

    def accept_range(self, track_id: int, start: int, stop: int, reviewer: str | None = None) -> int:
        """Accept every proposal in ``[start, stop)`` in one undoable edit; returns how many."""
        with self._lock:
            self._check_track(track_id)
            self._check_frame(start)
            stop = min(int(stop), len(self))
            changes = []
            for f in range(start, stop):
                cur = self._resolved(track_id, f)
                if cur.is_keyframe or cur.source is BoxSource.NONE:
                    continue
                lab = self._reviewer_label(f, cur.box, cur.state, BoxSource.ACCEPTED, reviewer, cur.confidence, cur.status, cur.run_id)
                changes.append(self._key_change(track_id, f, lab))
            self._commit("accept_range", reviewer, changes)
            return len(changes)

    def set_state(self, track_id: int, frame: int, state: FrameState, reviewer: str | None = None) -> FrameLabel:
        """A reviewer's statement about visibility: a keyframe (CORRECTED) with that state.

        ABSENT / OUT_OF_VIEW drop the box. OCCLUDED and PRESENT keep the frame's current box
        and need one (InputError otherwise: draw the box instead).
        """
        try:
            state = FrameState(state)
        except ValueError:
            raise InputError(f"unknown frame state {state!r}") from None
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            cur = self._resolved(track_id, frame)
            if state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
                box = None
            else:
                box = cur.box
                if box is None:
                    raise InputError(f"track {track_id} frame {frame}: no box to mark {state.value} (draw one)")
            lab = self._reviewer_label(frame, box, state, BoxSource.CORRECTED, reviewer)
            self._commit("set_state", reviewer, [self._key_change(track_id, frame, lab)])
            return lab

    def clear(self, track_id: int, frame: int, reviewer: str | None = None) -> None:
        """Drop the frame's keyframe: the proposal (if any) shows again."""
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            before = self._layers[track_id][KEY].get(frame)
            if before is None:
                return
            self._commit("clear", reviewer, [Change(track_id, frame, KEY, before, None)])

    def import_labels(self, track_id: int, labels: Iterable[FrameLabel], reviewer: str | None = None) -> int:
        """Store ``labels`` as IMPORTED proposals (not keyframes); returns how many changed."""
        with self._lock:
            self._check_track(track_id)
            now = time.time()
            rev = reviewer or default_reviewer()
            labs = list(labels)
            for lab in labs:
                self._check_frame(lab.frame)
            changes = self._import_changes(track_id, labs, rev, now)
            self._commit("import", reviewer, changes)
            return len(changes)

    def set_proposals(
        self, track_id: int, labels: Iterable[FrameLabel], op: str = "propose", reviewer: str | None = None, run_id: str | None = None
    ) -> int:
        """Replace proposals with ``labels`` (PROPOSAL/INTERPOLATED) in one undoable edit.

        Frames that are keyframes are skipped: tracker output never overwrites a reviewer.
        Returns how many frames changed.
        """
        with self._lock:
            self._check_track(track_id)
            keys = self._layers[track_id][KEY]
            props = self._layers[track_id][PROP]
            changes = []
            for lab in labels:
                self._check_frame(lab.frame)
                if lab.frame in keys:
                    continue
                if lab.source not in _PROP_SOURCES:
                    raise InputError(f"frame {lab.frame}: a proposal cannot have source {lab.source.value}")
                changes.append(Change(track_id, lab.frame, PROP, props.get(lab.frame), lab))
            e = self._commit(op, reviewer, changes, run_id=run_id)
            return 0 if e is None else len(e.changes)

    def interpolate(self, track_id: int, start: int, stop: int | None = None, reviewer: str | None = None) -> int:
        """Linear (CVAT-style) INTERPOLATED proposals between keyframe ``start`` and the next.

        ``stop`` defaults to the next keyframe after ``start``; both ends need a box.
        Returns how many frames were filled.
        """
        with self._lock:
            self._check_track(track_id)
            a = self._resolved(track_id, start)
            if stop is None:
                nxt = [k for k in self.keyframes(track_id) if k > start]
                if not nxt:
                    raise InputError(f"track {track_id}: no keyframe after frame {start} to interpolate to")
                stop = nxt[0]
            self._check_frame(stop)
            b = self._resolved(track_id, stop)
            if a.box is None or b.box is None:
                raise InputError(f"track {track_id}: frames {start} and {stop} both need a box to interpolate")
            now = time.time()
            rev = reviewer or default_reviewer()
            labs = []
            for f in range(min(start, stop) + 1, max(start, stop)):
                t = (f - start) / (stop - start)
                labs.append(FrameLabel(f, lerp_box(a.box, b.box, t), source=BoxSource.INTERPOLATED, reviewer=rev, time=now))
            return self.set_proposals(track_id, labs, op="interpolate", reviewer=reviewer)

    # -- undo / redo --------------------------------------------------------------------------
    def undo(self, reviewer: str | None = None) -> bool:
        """Undo the newest edit (of ``reviewer`` if given). False when there is nothing to undo.

        Cells changed since by another edit keep that edit's value (last writer wins).
        """
        with self._lock:
            eid = self._find(self._undo, reviewer)
            if eid is None:
                return False
            # Journalled even when every cell was overwritten since (empty inverse): one undo
            # always consumes exactly one edit, never silently reaching further back.
            self._commit("undo", reviewer or self._by_id[eid].reviewer, self._inverse(self._by_id[eid]), target=eid, force=True)
            return True

    def redo(self, reviewer: str | None = None) -> bool:
        """Redo the newest undone edit (of ``reviewer`` if given). False when there is none."""
        with self._lock:
            eid = self._find(self._redo, reviewer)
            if eid is None:
                return False
            self._commit("redo", reviewer or self._by_id[eid].reviewer, self._inverse(self._by_id[eid]), target=eid, force=True)
            return True

    def _inverse(self, e: Edit) -> list[Change]:
        out = []
        for c in e.changes:
            cur = self._cell(c.track_id, c.frame, c.layer)
            if cur == c.after:
                out.append(Change(c.track_id, c.frame, c.layer, cur, c.before))
        return out

    def _find(self, stack: list[str], reviewer: str | None) -> str | None:
        for eid in reversed(stack):
            if reviewer is None or self._by_id[eid].reviewer == reviewer:
                return eid
        return None

    # -- notifications ------------------------------------------------------------------------
    def subscribe(self, callback: Subscriber) -> Callable[[], None]:
        """``callback(track_id, frames)`` after every change (frames empty: the track itself).

        Called from the editing thread, after the lock is released. Returns an unsubscribe.
        """
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock, contextlib.suppress(ValueError):
                self._subscribers.remove(callback)

        return unsubscribe

    def _notify(self, e: Edit) -> None:
        with self._lock:
            subs = list(self._subscribers)
        by_track: dict[int, set[int]] = {}
        for c in e.changes:
            s = by_track.setdefault(c.track_id, set())
            if c.frame >= 0:
                s.add(c.frame)
        for cb in subs:
            for track_id, frames in sorted(by_track.items()):
                try:
                    cb(track_id, tuple(sorted(frames)))
                except Exception:  # noqa: BLE001 - a broken listener must not break editing
                    log.exception("session subscriber failed")

    # -- saving -------------------------------------------------------------------------------
    def save(self) -> None:
        """Fold everything into ``annotations.mcap`` (atomic), then empty the journal.

        Crash-safe at every point: the new file records the last folded seq, so a journal that
        survives a crash after the rename is skipped up to that seq on the next open.
        """
        if self.read_only:
            raise StoreError(f"{self.root}: session is open read-only")
        with self._lock:
            folded = Folded(
                last_seq=self._seq,
                session={
                    "tracks": [{"id": t.track_id, "label": t.label} for t in self.tracks()],
                    "next_track_id": self._next_track_id,
                    "flags": self._flags,
                },
                cells=[(tid, layer, lab) for tid, layers in sorted(self._layers.items()) for layer in (KEY, PROP) for lab in layers[layer].values()],
                edits=[edit_to_record(e) for e in self._history],
            )
            resolved: dict[int, list[tuple[int, FrameLabel]]] = {}
            for tid in sorted(self._tracks):
                keys, props = self._layers[tid][KEY], self._layers[tid][PROP]
                for f in set(keys) | set(props):
                    resolved.setdefault(f, []).append((tid, keys.get(f) or props[f]))
            write_annotations(self.root / ANNOTATIONS_FILE, folded, fps=self.info.fps, frame_count=len(self), resolved=resolved)
            self._journal.truncate()
            self._folded_seq = self._seq

    # -- summary ------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counts for ``info`` and the UI: per track keyframes, proposed/corrected/... frames."""
        with self._lock:
            tracks = []
            n = len(self)
            for t in self.tracks():
                counts = {s.value: 0 for s in BoxSource}
                absent = 0
                for lab in self.labels(t.track_id):
                    counts[lab.source.value] += 1
                    if lab.state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
                        absent += 1
                reviewed = counts["corrected"] + counts["accepted"]
                tracks.append(
                    {
                        "track_id": t.track_id,
                        "label": t.label,
                        "keyframes": len(self._layers[t.track_id][KEY]),
                        "proposed": counts["proposal"],
                        "interpolated": counts["interpolated"],
                        "imported": counts["imported"],
                        "corrected": counts["corrected"],
                        "accepted": counts["accepted"],
                        "reviewed": reviewed,
                        "unlabelled": counts["none"],
                        "absent": absent,
                        "reviewed_fraction": reviewed / n if n else 0.0,
                    }
                )
            return {
                "frames": n,
                "tracks": tracks,
                "runs": len(self.runs()) if hasattr(self, "runs") else 0,
                "edits": len(self._history),
                "pending_edits": self.pending_edits,
                "last_seq": self._seq,
            }

    # -- internals ----------------------------------------------------------------------------
    def _check_track(self, track_id: int) -> None:
        if track_id not in self._tracks:
            have = ", ".join(str(t) for t in sorted(self._tracks)) or "none"
            raise InputError(f"{self.root}: no track {track_id!r} (tracks: {have})")

    def _check_frame(self, frame: int) -> None:
        if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame < len(self):
            raise InputError(f"{self.root}: frame {frame!r} out of range 0..{len(self) - 1}")

    def _resolved(self, track_id: int, frame: int) -> FrameLabel:
        layers = self._layers[track_id]
        return layers[KEY].get(frame) or layers[PROP].get(frame) or FrameLabel(frame, None)

    def _cell(self, track_id: int, frame: int, layer: str) -> FrameLabel | Track | None:
        if layer == TRACK:
            return self._tracks.get(track_id)
        return self._layers.get(track_id, {}).get(layer, {}).get(frame)

    def _reviewer_label(
        self,
        frame: int,
        box: Box | None,
        state: FrameState,
        source: BoxSource,
        reviewer: str | None,
        confidence: float | None = None,
        status: TrackStatus | None = None,
        run_id: str | None = None,
    ) -> FrameLabel:
        return FrameLabel(frame, box, state, source, reviewer or default_reviewer(), time.time(), confidence, status, run_id)

    def _key_change(self, track_id: int, frame: int, lab: FrameLabel) -> Change:
        return Change(track_id, frame, KEY, self._layers[track_id][KEY].get(frame), lab)

    def _track_change(self, track_id: int, label: str) -> Change:
        return Change(track_id, -1, TRACK, None, Track(track_id, label))

    def _import_changes(self, track_id: int, labels: Sequence[FrameLabel], reviewer: str, now: float) -> list[Change]:
        props = self._layers.get(track_id, {}).get(PROP, {})
        out = []
        for lab in labels:
            new = FrameLabel(
                lab.frame,
                lab.box,
                lab.state if lab.box is not None or lab.state is not FrameState.PRESENT else FrameState.ABSENT,
                BoxSource.IMPORTED,
                lab.reviewer or reviewer,
                lab.time if lab.time is not None else now,
            )
            out.append(Change(track_id, lab.frame, PROP, props.get(lab.frame), new))
        return out

    def _commit(
        self,
        op: str,
        reviewer: str | None,
        changes: Sequence[Change],
        target: str | None = None,
        run_id: str | None = None,
        force: bool = False,
    ) -> Edit | None:
        """Journal (fsync) then apply one edit; notify subscribers. None if nothing changed."""
        if self.read_only:
            raise StoreError(f"{self.root}: session is open read-only")
        if self._closed:
            raise StoreError(f"{self.root}: session is closed")
        with self._lock:
            real = tuple(c for c in changes if c.before != c.after)
            if not real and not force:
                return None
            e = Edit(uuid.uuid4().hex[:16], self._seq + 1, op, reviewer or default_reviewer(), time.time(), real, target, run_id)
            # Durable first: if the disk refuses, the state is unchanged and the error raised.
            self._journal.append(edit_to_record(e))
            self._seq = e.seq
            self._apply(e.changes)
            self._remember(e)
        self._notify(e)
        return e

    def _apply(self, changes: Iterable[Change]) -> None:
        for c in changes:
            if c.layer == TRACK:
                if c.after is None:
                    self._tracks.pop(c.track_id, None)
                else:
                    assert isinstance(c.after, Track)
                    self._tracks[c.track_id] = c.after
                    self._layers.setdefault(c.track_id, {KEY: {}, PROP: {}})
                    self._next_track_id = max(self._next_track_id, c.track_id + 1)
                continue
            cells = self._layers.setdefault(c.track_id, {KEY: {}, PROP: {}})[c.layer]
            if c.after is None:
                cells.pop(c.frame, None)
            else:
                assert isinstance(c.after, FrameLabel)
                cells[c.frame] = c.after

    def _remember(self, e: Edit) -> None:
        """Add to the history and keep the undo/redo stacks (rebuilt the same way on open)."""
        self._history.append(e)
        self._by_id[e.edit_id] = e
        if e.op == "undo":
            with contextlib.suppress(ValueError):
                self._undo.remove(e.target)  # type: ignore[arg-type]
            self._redo.append(e.edit_id)
        elif e.op == "redo":
            with contextlib.suppress(ValueError):
                self._redo.remove(e.target)  # type: ignore[arg-type]
            self._undo.append(e.edit_id)
        elif e.op == "import_gt":
            # The ingest's ground truth is not the reviewer's to undo; it is imported once.
            self._flags["gt_imported"] = True
        else:
            self._undo.append(e.edit_id)
            # A new edit ends the redo chain of its author (others keep theirs).
            self._redo = [r for r in self._redo if self._by_id[r].reviewer != e.reviewer]


def lerp_box(a: Box, b: Box, t: float) -> Box:
    """Linear interpolation of corners-and-size between two boxes, ``t`` in [0, 1]."""
    return Box(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.w + (b.w - a.w) * t, a.h + (b.h - a.h) * t)


def _lock_session(root: Path) -> int:
    """An exclusive advisory lock on ``SESSION/.lock`` (released by the OS if we die)."""
    path = root / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            other = os.read(fd, 64).decode(errors="replace").strip() or "?"
        except OSError:
            other = "?"
        os.close(fd)
        raise StoreError(f"{root}: session is open in another process (pid {other}); close it first or open read-only") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


_ = math  # used by the retrack/queue sections below
