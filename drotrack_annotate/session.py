"""The annotation session: tracks, per-frame labels, keyframes, retrack, undo/redo, queue.

The model under the review UI, the CLI and export. A session is a folder (see
docs/ARCHITECTURE.md): ``frames.mcap`` (never rewritten), ``annotations.mcap`` (the folded
labels), ``journal.jsonl`` (edits since the last fold, fsynced) and ``runs/*.mcap``.

State, per track, in three layers; a frame's label is the first layer that has a cell:

* ``key``: what a reviewer said (CORRECTED box, ACCEPTED proposal, or an explicit state such as
  ABSENT). These are the keyframes; tracker output never overwrites them.
* ``imp``: IMPORTED ground truth (``ingest --gt``, ``import``): not keyframes (a reviewer
  accepts or corrects them) and not replaced by a retrack unless asked (``replace_imported``).
* ``prop``: tracker PROPOSAL and INTERPOLATED boxes. A retrack replaces these only.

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
import shutil
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError, SourceError, StoreError
from drotrack_annotate.params import DEFAULT_PRESET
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
from drotrack_annotate.review_queue import QueueItem, box_iou
from drotrack_annotate.store.runs import RunData, RunInfo
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo, TrackStatus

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


class Session:
    """An open annotation session. Thread-safe (one RLock around all state).

    Use :meth:`create` after ingest, :meth:`open` afterwards; :meth:`close` (or ``with``) saves.
    """

    def __init__(self, root: Path, frames: FrameStore, read_only: bool, autosave_s: float | None) -> None:
        self.root = root
        self.frames = frames
        self.read_only = read_only
        self._lock = _StateLock()
        self._save_lock = threading.Lock()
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
        #: Journal edits replayed on open (made after the last fold).
        self.replayed = 0
        self._autosave_s = autosave_s
        self._autosave_stop = threading.Event()
        self._autosave_thread: threading.Thread | None = None
        self._runs_cache: dict[str, Any] = {}
        self._run_infos: dict[str, Any] = {}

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
            s._import_ingest_gt()
            if not read_only:
                (root / "runs").mkdir(exist_ok=True)
                from drotrack_annotate.store.runs import recover_partial

                recover_partial(root)  # runs killed mid-way (kill -9, power cut)
                if not (root / ANNOTATIONS_FILE).exists():
                    s.save()
                s._start_autosave()
        except BaseException:
            s._release()
            raise
        return s

    def _load(self) -> None:
        # Journal first, fold second: a read-only open racing a writer's fold then still sees
        # a complete prefix of the edits (the fold has everything the journal lost).
        jr = read_journal(self._journal.path)
        ann = self.root / ANNOTATIONS_FILE
        if ann.exists():
            folded = read_annotations(ann)
            self.warnings.extend(folded.warnings)
            if not folded.complete and not self.read_only:
                # Damaged (an interrupted copy, a bad disk): keep the original bytes before the
                # next fold replaces it with what could be recovered.
                keep = self.root / f"annotations.damaged-{time.strftime('%Y%m%dT%H%M%S')}.mcap"
                shutil.copy2(ann, keep)
                self.warnings.append(f"{ann}: damaged; recovered what it held, original kept as {keep.name}")
                log.warning("%s", self.warnings[-1])
            self._folded_seq = self._seq = folded.last_seq
            sess = folded.session
            for t in sess.get("tracks", []):
                tr = Track(int(t["id"]), str(t["label"]))
                self._tracks[tr.track_id] = tr
                self._layers[tr.track_id] = _new_layers()
            self._next_track_id = int(sess.get("next_track_id", max(self._tracks, default=0) + 1))
            self._flags = dict(sess.get("flags", {}))
            for track_id, layer, lab in folded.cells:
                self._layers.setdefault(track_id, _new_layers())[layer][lab.frame] = lab
            for rec in folded.edits:
                self._remember(edit_from_record(rec))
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
            if self.read_only:
                # Show what the first writable open will import, without writing anything.
                self._apply(changes)
                self._flags["gt_imported"] = True
                return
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
            # Nothing new since the last fold: leave annotations.mcap and the journal as they
            # are (a command that failed, or only read, must not rewrite the user's files).
            if not self.read_only and (self.pending_edits or not (self.root / ANNOTATIONS_FILE).exists()):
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
            keys, imps, props = (self._layers[track_id][layer] for layer in LAYERS)
            return [keys.get(i) or imps.get(i) or props.get(i) or FrameLabel(i, None) for i in range(len(self))]

    def label(self, track_id: int, frame: int) -> FrameLabel:
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            return self._resolved(track_id, frame)

    def proposal(self, track_id: int, frame: int) -> FrameLabel | None:
        """The tracker's (or interpolation's) proposal, even under a keyframe or an imported
        label, or None."""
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

    def remove_track(self, track_id: int, reviewer: str | None = None) -> None:
        """Delete a track and all its labels in one undoable edit (its runs stay on disk)."""
        with self._lock:
            self._check_track(track_id)
            changes = [
                Change(track_id, f, layer, lab, None) for layer in LAYERS for f, lab in sorted(self._layers[track_id][layer].items())
            ]
            changes.append(Change(track_id, -1, TRACK, self._tracks[track_id], None))
            self._commit("remove_track", reviewer, changes)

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
        self,
        track_id: int,
        labels: Iterable[FrameLabel],
        op: str = "propose",
        reviewer: str | None = None,
        run_id: str | None = None,
        replace_imported: bool = False,
    ) -> int:
        """Replace proposals with ``labels`` (PROPOSAL/INTERPOLATED) in one undoable edit.

        Frames that are keyframes are skipped: tracker output never overwrites a reviewer.
        Imported labels stay in front of the new proposals unless ``replace_imported``
        (then they are dropped on those frames, undoably). Returns how many frames changed.
        """
        with self._lock:
            self._check_track(track_id)
            keys, imps, props = (self._layers[track_id][layer] for layer in LAYERS)
            changes = []
            for lab in labels:
                self._check_frame(lab.frame)
                if lab.frame in keys:
                    continue
                if lab.source not in _PROP_SOURCES:
                    raise InputError(f"frame {lab.frame}: a proposal cannot have source {lab.source.value}")
                changes.append(Change(track_id, lab.frame, PROP, props.get(lab.frame), lab))
                if replace_imported and lab.frame in imps:
                    changes.append(Change(track_id, lab.frame, IMP, imps[lab.frame], None))
            e = self._commit(op, reviewer, changes, run_id=run_id)
            return 0 if e is None else len(e.frames)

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

        Called from the editing thread once it has released the session lock (so a listener
        may hand work to other threads that read the session). Returns an unsubscribe.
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
        """Fold everything into ``annotations.mcap`` (atomic), then drop the folded journal lines.

        The file is written outside the state lock, so editing goes on during a fold; edits
        made meanwhile stay in the journal. Crash-safe at every point: the new file records
        the last folded seq, so journal lines that survive a crash are skipped up to that seq
        on the next open. Does nothing when nothing changed since the last fold.
        """
        if self.read_only:
            raise StoreError(f"{self.root}: session is open read-only")
        with self._save_lock:  # one fold at a time (autosave thread vs explicit save/close)
            with self._lock:
                seq = self._seq
                if seq == self._folded_seq and (self.root / ANNOTATIONS_FILE).exists():
                    return
                session = {
                    "tracks": [{"id": t.track_id, "label": t.label} for t in self.tracks()],
                    "next_track_id": self._next_track_id,
                    "flags": dict(self._flags),
                }
                layers = {tid: {layer: dict(cells) for layer, cells in ls.items()} for tid, ls in self._layers.items()}
                track_ids = sorted(self._tracks)
                history = list(self._history)
            # Everything below works on the snapshot; labels and edits are immutable.
            folded = Folded(
                last_seq=seq,
                session=session,
                cells=[(tid, layer, lab) for tid, ls in sorted(layers.items()) for layer in LAYERS for lab in ls[layer].values()],
                edits=[edit_to_record(e) for e in history],
            )
            resolved: dict[int, list[tuple[int, FrameLabel]]] = {}
            for tid in track_ids:
                ls = layers[tid]
                for f in sorted(set(ls[KEY]) | set(ls[IMP]) | set(ls[PROP])):
                    resolved.setdefault(f, []).append((tid, ls[KEY].get(f) or ls[IMP].get(f) or ls[PROP][f]))
            write_annotations(self.root / ANNOTATIONS_FILE, folded, fps=self.info.fps, frame_count=len(self), resolved=resolved)
            with self._lock:
                if self._seq == seq:
                    self._journal.truncate()
                else:
                    self._journal.rewrite([edit_to_record(e) for e in self._history if e.seq > seq])
                self._folded_seq = seq

    # -- tracking -----------------------------------------------------------------------------
    def retrack(
        self,
        track_id: int,
        from_frame: int,
        preset: str = DEFAULT_PRESET,
        direction: str = "forward",
        progress: Callable[[int, int], None] | None = None,
        cancel: threading.Event | None = None,
        on_proposal: Callable[[int, FrameLabel], None] | None = None,
        reviewer: str | None = None,
        params: Any = None,
        tracker_factory: Callable[[], Any] | None = None,
        replace_imported: bool = False,
    ) -> str:
        """Re-initialise DroTrack on ``from_frame``'s box and re-propose up to the keyframes.

        ``forward``: frames after ``from_frame`` up to (not including) the next keyframe, or
        the end. ``backward``: the frames before it back to the previous keyframe (the
        tracker runs on reversed frames). ``both``: both spans, and on each span a second pass
        from the keyframe at its far end, where there is one with a box; where two passes
        reach a frame they are blended (see :func:`blend_passes`), so with equal confidences
        this is linear interpolation between keyframes, corrected by the tracker.

        Only proposals change (tracker output never overwrites a keyframe; imported labels
        stay in front of the proposals unless ``replace_imported``); the whole retrack
        is one undoable edit. ``cancel`` (or Ctrl-C) stops it, keeping what was proposed:
        the run file is finished and the proposals so far are applied (then Ctrl-C is
        re-raised). Frames where the tracker reports LOST become proposals with state ABSENT,
        status LOST, no box and confidence <= 0.1. ``progress(done, total)`` after every
        frame; ``on_proposal(frame, label)`` as each frame is proposed (a two-pass frame
        is reported again when blended). Returns the run id (see :meth:`runs`).
        """
        from drotrack_annotate.store.frames import read_ahead
        from drotrack_annotate.store.runs import RunWriter, new_run_id
        from drotrack_annotate.tracker.engines import engine_params, make_engine

        if direction not in ("forward", "backward", "both"):
            raise InputError(f"direction must be forward, backward or both, got {direction!r}")
        if params is None:
            params = engine_params(preset)
        preset_name = getattr(params, "name", None) or preset
        rev = reviewer or default_reviewer()
        with self._lock:
            self._check_track(track_id)
            self._check_frame(from_frame)
            start = self._resolved(track_id, from_frame)
            if start.box is None or start.state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
                raise InputError(f"track {track_id} frame {from_frame}: no box to start tracking from (draw one)")
            keys = sorted(self._layers[track_id][KEY])
            passes = plan_passes(len(self), from_frame, start.box, keys, {k: self._layers[track_id][KEY][k].box for k in keys}, direction)
        if not passes:
            raise NothingToTrack(f"track {track_id}: nothing to track {direction} from frame {from_frame} (the neighbouring frames are keyframes or the clip ends)")
        run_id = new_run_id(track_id)
        covered = [f for p in passes for f in p.frames]
        span = (min(covered), max(covered)) if covered else (from_frame, from_frame)
        make = tracker_factory or (lambda: make_engine(preset_name, params=params))
        tracker = make()  # before the run file: missing model files leave no empty run behind
        writer = RunWriter(
            self.root,
            run_id,
            track_id=track_id,
            preset=preset_name,
            params=params.to_dict() if hasattr(params, "to_dict") else {},
            direction=direction,
            from_frame=from_frame,
            span=span,
            reviewer=rev,
            fps=self.info.fps,
            width=self.info.width,
            height=self.info.height,
        )
        total = len(covered)
        done = 0
        now = time.time()
        raw: list[dict[int, FrameLabel]] = [{} for _ in passes]
        finals: dict[int, FrameLabel] = {}
        fbious: dict[int, float] = {}
        interrupted: BaseException | None = None

        def finalise(frame: int, lab: FrameLabel, direction_: str, fb_iou: float | None = None, fb_amb: float | None = None) -> None:
            finals[frame] = lab
            writer.add_proposal(lab, direction_, fb_iou, fb_amb)
            if fb_iou is not None:
                fbious[frame] = fb_iou
            if on_proposal is not None:
                on_proposal(frame, lab)

        try:
            for pi, p in enumerate(passes):
                if cancel is not None and cancel.is_set():
                    break
                tracker.init(self.frames.frame(p.init_frame), p.init_box)
                frames_iter = read_ahead(((f, self.frames.frame(f)) for f in p.frames), 8)
                try:
                    for since, (f, img) in enumerate(frames_iter, start=1):
                        if cancel is not None and cancel.is_set():
                            break
                        res = tracker.update(img)
                        lab = result_label(f, res, self.info.width, self.info.height, rev, now, run_id)
                        raw[pi][f] = lab
                        d = res.diagnostics.to_dict() if getattr(res, "diagnostics", None) is not None else {}
                        d = {**d, "since_init": d.get("frame", since), "frame": f, "direction": p.direction, "init_frame": p.init_frame,
                             "status": lab.status.value if lab.status else None, "score": res.confidence,
                             "box": None if res.box is None else list(res.box.as_tuple())}
                        writer.add_diagnostics(f, d)
                        if p.partner is None:
                            finalise(f, lab, p.direction)
                        elif p.partner > pi:
                            # First of two passes over this span: provisional until the second.
                            if on_proposal is not None:
                                on_proposal(f, lab)
                        else:
                            other = raw[p.partner].get(f)
                            if other is None:
                                finalise(f, lab, p.direction)
                            else:
                                a_pass, b_pass = passes[p.partner], p
                                blended, iou = blend_passes(other, a_pass.init_frame, lab, b_pass.init_frame, f)
                                finalise(f, blended, "both", iou, pass_ambiguity(a_pass.init_frame, b_pass.init_frame, f))
                        done += 1
                        if progress is not None:
                            progress(done, total)
                finally:
                    frames_iter.close()  # type: ignore[attr-defined]
        except BaseException as e:  # Ctrl-C included: keep what was proposed, then re-raise
            interrupted = e
        finally:
            # Frames only the first of two passes reached keep its proposal.
            for pi, p in enumerate(passes):
                for f, lab in raw[pi].items():
                    if f not in finals:
                        finalise(f, lab, p.direction)
            writer.finish(cancelled=interrupted is not None or (cancel is not None and cancel.is_set()))
            self._runs_cache.pop(run_id, None)
            with self._lock:  # held through set_proposals: no keyframe slips in between
                if finals and track_id in self._layers:
                    # A keyframe a reviewer made while the run went on: frames the tracker
                    # reached only through it were tracked from the run's own box there.
                    finals = drop_beyond_new_keys(passes, raw, finals, set(self._layers[track_id][KEY]))
                if finals:
                    self.set_proposals(
                        track_id, [finals[f] for f in sorted(finals)], op="retrack", reviewer=rev, run_id=run_id, replace_imported=replace_imported
                    )
        if interrupted is not None:
            raise interrupted
        return run_id

    def runs(self, track_id: int | None = None) -> list["RunInfo"]:
        """Every tracking run of the session (oldest first), optionally of one track."""
        from drotrack_annotate.store.runs import list_runs

        out = list_runs(self.root, self._run_infos)
        return [r for r in out if track_id is None or r.track_id == track_id]

    def run_data(self, run_id: str) -> "RunData":
        """A run's proposals and diagnostics, loaded once per open (runs are small)."""
        from drotrack_annotate.store.runs import read_run, run_path

        with self._lock:
            data = self._runs_cache.get(run_id)
        if data is None:
            p = run_path(self.root, run_id)
            if not p.is_file():
                raise InputError(f"{self.root}: no run {run_id!r}")
            data = read_run(p)
            with self._lock:
                self._runs_cache[run_id] = data
        return data

    def diagnostics(self, track_id: int, frame: int, run_id: str | None = None) -> dict | None:
        """The tracker's per-stage figures for one frame (None when no run reached it).

        ``run_id`` None: the run that proposed the frame's current label (or its proposal
        under a keyframe), else the newest run of the track that reached it. A frame reached
        by two passes gives the first pass's dict with every pass under ``"passes"``.
        """
        with self._lock:
            self._check_track(track_id)
            self._check_frame(frame)
            if run_id is None:
                lab = self._resolved(track_id, frame)
                prop = self._layers[track_id][PROP].get(frame)
                run_id = lab.run_id or (prop.run_id if prop else None)
        candidates = [run_id] if run_id else [r.run_id for r in reversed(self.runs(track_id)) if r.span[0] <= frame <= r.span[1]]
        for rid in candidates:
            diags = self.run_data(rid).diagnostics.get(frame)
            if diags:
                out = dict(diags[0])
                out["run_id"] = rid
                if len(diags) > 1:
                    out["passes"] = [dict(d) for d in diags]
                return out
        return None

    def queue(self, track_id: int | None = None, n: int | None = 20) -> list[QueueItem]:
        """Frames most likely wrong first (all tracks when ``track_id`` is None); see
        :mod:`drotrack_annotate.review_queue`. Reviewed frames are never in it."""
        from drotrack_annotate.review_queue import diagnostic_signals, rank, score_frames

        with self._lock:
            ids = [track_id] if track_id is not None else sorted(self._tracks)
            for t in ids:
                self._check_track(t)
            per_track = {t: self.labels(t) for t in ids}
            props = {t: dict(self._layers[t][PROP]) for t in ids}
        items: list[QueueItem] = []
        for t, labs in per_track.items():
            extras: dict[int, dict[str, float]] = {}
            for lab in labs:
                under = props[t].get(lab.frame)
                if lab.source is BoxSource.IMPORTED and under is not None:
                    if lab.box is not None and under.box is not None and (under.confidence or 0.0) >= 0.5:
                        extras[lab.frame] = {"prop_iou": box_iou(lab.box, under.box), "prop_conf": float(under.confidence or 0.0)}
                    continue
                if lab.run_id is None or lab.is_keyframe:
                    continue
                try:
                    data = self.run_data(lab.run_id)
                except (InputError, StoreError):
                    continue
                ex: dict[str, float] = {}
                p = data.proposals.get(lab.frame, {})
                if isinstance(p.get("fb_iou"), (int, float)):
                    ex["fb_iou"] = float(p["fb_iou"])
                    ex["fb_amb"] = float(p.get("fb_ambiguity", 1.0))
                ex.update(diagnostic_signals(data.diagnostics.get(lab.frame, [])))
                extras[lab.frame] = ex
            items += score_frames(labs, extras, t)
        return rank(items, n)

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
                "runs": len(self.runs()),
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
        return layers[KEY].get(frame) or layers[IMP].get(frame) or layers[PROP].get(frame) or FrameLabel(frame, None)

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
        imps = self._layers.get(track_id, {}).get(IMP, {})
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
            out.append(Change(track_id, lab.frame, IMP, imps.get(lab.frame), new))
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
        # After the outermost lock holder lets go: a listener may wait on another thread that
        # reads the session (the UI does) without deadlocking.
        self._lock.defer(lambda: self._notify(e))
        return e

    def _apply(self, changes: Iterable[Change]) -> None:
        for c in changes:
            if c.layer == TRACK:
                if c.after is None:
                    self._tracks.pop(c.track_id, None)
                else:
                    assert isinstance(c.after, Track)
                    self._tracks[c.track_id] = c.after
                    self._layers.setdefault(c.track_id, _new_layers())
                    self._next_track_id = max(self._next_track_id, c.track_id + 1)
                continue
            cells = self._layers.setdefault(c.track_id, _new_layers())[c.layer]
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


def labelling_info(session_dir: Path | str) -> dict[str, Any]:
    """The labelling part of ``info``: tracks with their counts, runs, pending edits.

    Opens the session read-only (works while the review UI has it open).
    """
    with Session.open(session_dir, read_only=True, autosave_s=None) as s:
        summ = s.summary()
        runs = s.runs()
    tracks = {
        str(t["track_id"]): {k: (round(v, 4) if isinstance(v, float) else v) for k, v in t.items() if k != "track_id"}
        for t in summ["tracks"]
    }
    return {
        "tracks": tracks,
        "keyframes": sum(t["keyframes"] for t in summ["tracks"]),
        "proposed": sum(t["proposed"] for t in summ["tracks"]),
        "corrected": sum(t["corrected"] for t in summ["tracks"]),
        "reviewed": sum(t["reviewed"] for t in summ["tracks"]),
        "reviewed_fraction": round(
            sum(t["reviewed"] for t in summ["tracks"]) / (summ["frames"] * len(summ["tracks"])), 4
        ) if summ["tracks"] and summ["frames"] else 0.0,
        "runs": {
            r.run_id: {
                "track": r.track_id,
                "preset": r.preset,
                "direction": r.direction,
                "from_frame": r.from_frame,
                "span": f"{r.span[0]}-{r.span[1]}",
                "proposals": r.frames,
                "cancelled": r.cancelled,
                **({"recovered_messages": r.recovered} if r.recovered is not None else {}),
            }
            for r in runs
        },
        "edits": summ["edits"],
        "unsaved_edits": summ["pending_edits"],
    }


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



# --------------------------------------------------------------------------------------------
# Retrack planning and blending (pure)
# --------------------------------------------------------------------------------------------
#: Confidence given to frames the tracker reports LOST (so they head the review queue).
LOST_CONFIDENCE = 0.1
#: Two passes agree when their boxes overlap at least this much; then they are averaged.
AGREE_IOU = 0.5


@dataclass(frozen=True, slots=True)
class Pass:
    """One tracker pass: init on ``init_frame``'s ``init_box``, then ``frames`` in order."""

    direction: str  # "forward" | "backward"
    init_frame: int
    init_box: Box
    frames: tuple[int, ...]
    partner: int | None = None  # index of the other pass over the same span, if any


def plan_passes(n: int, from_frame: int, box: Box, keys: Sequence[int], key_boxes: dict[int, Box | None], direction: str) -> list[Pass]:
    """The passes of a retrack (see :meth:`Session.retrack`); ``keys`` sorted keyframes."""
    nxt = next((k for k in keys if k > from_frame), None)
    prv = next((k for k in reversed(keys) if k < from_frame), None)
    after = tuple(range(from_frame + 1, nxt if nxt is not None else n))
    before = tuple(range(from_frame - 1, prv if prv is not None else -1, -1))
    out: list[Pass] = []
    if direction in ("forward", "both") and after:
        out.append(Pass("forward", from_frame, box, after))
        if direction == "both" and nxt is not None and key_boxes.get(nxt) is not None:
            out[-1] = Pass("forward", from_frame, box, after, partner=len(out))
            out.append(Pass("backward", nxt, key_boxes[nxt], tuple(reversed(after)), partner=len(out) - 1))  # type: ignore[arg-type]
    if direction in ("backward", "both") and before:
        out.append(Pass("backward", from_frame, box, before))
        if direction == "both" and prv is not None and key_boxes.get(prv) is not None:
            out[-1] = Pass("backward", from_frame, box, before, partner=len(out))
            out.append(Pass("forward", prv, key_boxes[prv], tuple(reversed(before)), partner=len(out) - 1))  # type: ignore[arg-type]
    return out


def drop_beyond_new_keys(
    passes: Sequence[Pass], raw: Sequence[dict[int, FrameLabel]], finals: dict[int, FrameLabel], keys: set[int]
) -> dict[int, FrameLabel]:
    """``finals`` without the frames every pass reached only through a keyframe made during
    the run (``keys``: the keyframes now; a pass's frames held none when it was planned).
    A blended frame whose partner pass went through such a keyframe keeps its own pass's label."""
    valid: list[set[int]] = []
    for p in passes:
        ok: set[int] = set()
        for f in p.frames:
            if f in keys:
                break
            ok.add(f)
        valid.append(ok)
    out: dict[int, FrameLabel] = {}
    for f, lab in finals.items():
        ok_passes = [pi for pi, v in enumerate(valid) if f in v]
        if not ok_passes:
            continue
        if len(ok_passes) == 1 and passes[ok_passes[0]].partner is not None:
            own = raw[ok_passes[0]].get(f)
            if own is None:  # that pass never got here (cancelled): only the void one did
                continue
            lab = own
        out[f] = lab
    return out


def result_label(frame: int, res: Any, width: int, height: int, reviewer: str, now: float, run_id: str) -> FrameLabel:
    """A tracker FrameResult as a proposal. LOST (or no box) -> ABSENT, LOST, no box, low conf;
    a box that left the image -> OUT_OF_VIEW."""
    conf = float(res.confidence) if res.confidence is not None and math.isfinite(res.confidence) else 0.0
    status = TrackStatus(res.status)
    if status is TrackStatus.LOST or res.box is None:
        return FrameLabel(frame, None, FrameState.ABSENT, BoxSource.PROPOSAL, reviewer, now, min(conf, LOST_CONFIDENCE), TrackStatus.LOST, run_id)
    box = res.box.clipped(width, height)
    if box.is_empty():
        return FrameLabel(frame, None, FrameState.OUT_OF_VIEW, BoxSource.PROPOSAL, reviewer, now, min(conf, LOST_CONFIDENCE), status, run_id)
    return FrameLabel(frame, box, FrameState.PRESENT, BoxSource.PROPOSAL, reviewer, now, conf, status, run_id)


def blend_passes(a: FrameLabel, a_anchor: int, b: FrameLabel, b_anchor: int, frame: int) -> tuple[FrameLabel, float | None]:
    """Combine two passes' proposals for ``frame`` (started at ``a_anchor`` / ``b_anchor``).

    Each pass is weighted by its closeness to its own anchor times its confidence. Boxes that
    agree (IoU >= 0.5) are averaged with those weights -- with equal confidences this is
    exactly linear interpolation between the anchors; boxes that disagree keep the
    better-weighted one, its confidence lowered (and UNCERTAIN) in proportion to how far from
    both anchors the frame is and how little the passes overlap.
    Returns the label and the two passes' IoU (None when either had no box).
    """
    da, db = abs(frame - a_anchor), abs(frame - b_anchor)
    wa, wb = (db / (da + db), da / (da + db)) if da + db > 0 else (0.5, 0.5)
    ca = a.confidence if a.confidence is not None else 0.5
    cb = b.confidence if b.confidence is not None else 0.5
    if a.box is None and b.box is None:
        return (a if wa * ca >= wb * cb else b), None
    if a.box is None or b.box is None:
        return (b if a.box is None else a), None
    iou = box_iou(a.box, b.box)
    sa, sb = wa * ca, wb * cb
    if iou >= AGREE_IOU:
        if sa + sb <= 0:
            sa, sb = wa, wb
        k = sb / (sa + sb)
        box = lerp_box(a.box, b.box, k)
        conf = (sa * ca + sb * cb) / (sa + sb) if sa + sb > 0 else min(ca, cb)
        worst = TrackStatus.TRACKING if a.status is b.status is TrackStatus.TRACKING else TrackStatus.UNCERTAIN
        base = a if sa >= sb else b
        return FrameLabel(frame, box, FrameState.PRESENT, BoxSource.PROPOSAL, base.reviewer, base.time, conf, worst, base.run_id), iou
    best = a if sa >= sb else b
    # Near an anchor its own pass is trustworthy whatever the far pass says; the disagreement
    # counts most half-way, where neither pass has the better claim.
    penalty = pass_ambiguity(a_anchor, b_anchor, frame) * (AGREE_IOU - iou)
    conf = (best.confidence if best.confidence is not None else 0.5) * (1.0 - penalty)
    status = TrackStatus.UNCERTAIN if penalty > 0.1 else best.status
    return FrameLabel(frame, best.box, best.state, BoxSource.PROPOSAL, best.reviewer, best.time, conf, status, best.run_id), iou


def pass_ambiguity(a_anchor: int, b_anchor: int, frame: int) -> float:
    """0 on either anchor, 1 half-way between: how little either pass's claim outweighs the other's."""
    da, db = abs(frame - a_anchor), abs(frame - b_anchor)
    return 2.0 * min(da, db) / (da + db) if da + db > 0 else 0.0

