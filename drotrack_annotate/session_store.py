"""Opening, journalling, folding and closing a session: its files and its writer lock."""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import SourceError, StoreError
from drotrack_annotate.store.annotations import ANNOTATIONS_FILE, Folded, read_annotations, write_annotations
from drotrack_annotate.fileio import atomic_write_under, mkdir_under, open_under, read_under, refuse_links, unlink_under
from drotrack_annotate.store.frames import FRAMES_FILE, FrameStore
from drotrack_annotate.store.runs import RUNS_DIR
from drotrack_annotate.store.journal import JOURNAL_NAME, read_journal
from drotrack_annotate.types import BoxSource, FrameLabel, FrameState
from drotrack_annotate.session_model import (
    KEY,
    IMP,
    PROP,
    LAYERS,
    LOCK_FILE,
    _new_layers,
    default_reviewer,
    Track,
    Change,
    Edit,
    edit_to_record,
    check_edit,
    edit_from_record,
    Subscriber,
)

log = logging.getLogger(__name__)


class StoreMixin:
    """Open/close, the journal (every edit durable first), the fold into annotations.mcap."""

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
        # Before anything is read or written: a received session may hold links to anywhere.
        refuse_links(root, SESSION_OWN_FILES)
        lock_fd = None if read_only else _lock_session(root)
        try:
            if not read_only:
                remove_leftovers(root)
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
                mkdir_under(root, RUNS_DIR)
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
            folded = read_annotations(ann, defer_history=self.read_only)
            self.warnings.extend(folded.warnings)
            if not folded.complete and not self.read_only:
                # Damaged (an interrupted copy, a bad disk): keep the original bytes before the
                # next fold replaces it with what could be recovered.
                keep = self.root / f"annotations.damaged-{time.strftime('%Y%m%dT%H%M%S')}.mcap"
                with atomic_write_under(self.root, keep.name) as fh:
                    fh.write(read_under(self.root, ANNOTATIONS_FILE))
                self.warnings.append(f"{ann}: damaged; recovered what it held, original kept as {keep.name}")
                log.warning("%s", self.warnings[-1])
            self._folded_seq = self._seq = folded.last_seq
            self._load_fold(ann, folded)
        for w in jr.warnings:
            log.warning("%s", w)
        self.warnings.extend(jr.warnings)
        replayed = 0
        last = None
        for line, rec in zip(jr.lines, jr.records):
            where = f"{self._journal.path}: line {line}"
            try:
                seq = int(rec["seq"])
                if last is not None and seq <= last:
                    raise StoreError(f"seq {seq} after seq {last} (repeated or backwards: a second writer, or an edited file)")
                last = seq
                if seq <= self._seq:
                    continue  # already folded (crash between the fold's rename and truncation)
                e = edit_from_record(rec)
                check_edit(e, len(self))
            except StoreError as err:
                # Never dropped silently, never replayed half-valid: the user decides.
                raise StoreError(
                    f"{where}: {err}; the session is refused rather than lose or misapply an edit. Keep a copy of "
                    "the journal, then fix or delete that line (later lines may depend on it) and open again"
                ) from None
            self._apply(e.changes)
            self._remember(e)
            self._seq = seq
            replayed += 1
        if replayed:
            log.info("%s: replayed %d journalled edits", self.root, replayed)
        self.replayed = replayed
        self._journal.repair(jr)
        self._journal.expect_size(jr.valid_bytes)

    def _load_fold(self, ann: Path, folded: Folded) -> None:
        """The state and history of ``annotations.mcap``. A record no writer of ours makes (an
        unknown layer, a frame out of range) is skipped with a warning naming how many."""
        try:
            sess = folded.session
            for t in sess.get("tracks", []):
                tr = Track(int(t["id"]), str(t["label"]))
                self._tracks[tr.track_id] = tr
                self._layers[tr.track_id] = _new_layers()
            self._next_track_id = int(sess.get("next_track_id", max(self._tracks, default=0) + 1))
            self._flags = dict(sess.get("flags", {}))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise StoreError(f"{ann}: bad session record ({type(e).__name__}: {e})") from None
        n = len(self)
        bad_cells = 0
        for track_id, layer, lab in folded.cells:
            if layer not in LAYERS or not 0 <= lab.frame < n:
                bad_cells += 1
                continue
            self._layers.setdefault(track_id, _new_layers())[layer][lab.frame] = lab
        if bad_cells:
            self.warnings.append(f"{ann}: skipped {bad_cells} label records that are out of range or of an unknown layer")
            log.warning("%s", self.warnings[-1])
        if self.read_only:
            # info, queue and export never need the history's values: decompressed and decoded
            # on first use only (a finished fold's count comes from its metadata meanwhile).
            self._lazy_history = folded.edits
        else:
            self._load_history(folded.edits)

    def _load_history(self, blobs: list) -> None:
        """Remember the fold's history (JSON lines); a bad record is skipped with a warning."""
        bad = 0
        for blob in blobs:
            try:
                rec = json.loads(blob) if isinstance(blob, (bytes, str)) else blob
                if not isinstance(rec, dict) or "seq" not in rec:
                    raise StoreError("not an edit record")
                e = edit_from_record(rec)
                check_edit(e, len(self))
            except (StoreError, ValueError, UnicodeDecodeError):
                bad += 1
                continue
            self._remember(e)
            if isinstance(blob, bytes) and self._by_id.get(e.edit_id) is e:
                self._edit_json[e.edit_id] = blob  # the next save writes the same bytes
        if bad:
            self.warnings.append(f"{self.root / ANNOTATIONS_FILE}: skipped {bad} history records that are damaged or out of range")
            log.warning("%s", self.warnings[-1])

    def _ensure_history(self) -> None:
        """Decode a read-only open's fold history now (it goes before the replayed journal)."""
        if self._lazy_history is None:
            return
        with self._lock:
            if self._lazy_history is None:
                return
            blobs, self._lazy_history = self._lazy_history, None
            replayed = self._history
            self._history, self._by_id, self._undo, self._redo = [], {}, [], []
            self._kept_cells = self._compact_at = 0
            self._load_history(blobs)
            for e in replayed:
                self._remember(e)

    def _edit_bytes(self, e: Edit) -> bytes:
        """``e``'s compact JSON record, encoded once per edit (saves re-use it)."""
        data = self._edit_json.get(e.edit_id)
        if data is None:
            data = json.dumps(edit_to_record(e), separators=(",", ":"), allow_nan=False).encode()
            self._edit_json[e.edit_id] = data
        return data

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

    # -- journal state ------------------------------------------------------------------------
    @property
    def last_seq(self) -> int:
        """The seq of the newest acknowledged edit."""
        return self._seq

    @property
    def pending_edits(self) -> int:
        """Edits in the journal not yet folded into ``annotations.mcap``."""
        return self._seq - self._folded_seq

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
                edits=[self._edit_bytes(e) for e in history],
            )
            # A frame's label is its first layer with a cell: key over imp over prop.
            resolved = {tid: {**layers[tid][PROP], **layers[tid][IMP], **layers[tid][KEY]} for tid in track_ids}
            write_annotations(self.root / ANNOTATIONS_FILE, folded, fps=self.info.fps, frame_count=len(self), resolved=resolved,
                              cache=self._fold_cache)
            with self._lock:
                if self._seq == seq:
                    self._journal.truncate()
                else:
                    self._journal.rewrite([edit_to_record(e) for e in self._history if e.seq > seq])
                self._folded_seq = seq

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



def labelling_info(session_dir: Path | str) -> dict[str, Any]:
    """The labelling part of ``info``: tracks with their counts, runs, pending edits.

    Opens the session read-only (works while the review UI has it open).
    """
    from drotrack_annotate.session import Session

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



#: Every file a writable session writes, besides frames.mcap (which it only reads): none may be
#: a symbolic link (checked on open, and every write opens them without following links).
SESSION_OWN_FILES = (LOCK_FILE, JOURNAL_NAME, f"{JOURNAL_NAME}.torn", f"{JOURNAL_NAME}.tmp", ANNOTATIONS_FILE, RUNS_DIR)


def remove_leftovers(root: Path) -> list[str]:
    """Delete the temporary files a killed save left (``.annotations.mcap.*.tmp``, the journal's
    ``.tmp``, a run recovery's ``.recover``): only our own names, links removed as links.
    Called under the writer lock, so no save of ours is writing them. Returns what went."""
    gone = []
    for rel in [p.name for p in root.glob(f".{ANNOTATIONS_FILE}.*.tmp")] + [f"{JOURNAL_NAME}.tmp"] + [
        f"{RUNS_DIR}/{p.name}" for p in (root / RUNS_DIR).glob(".*.mcap.recover")
    ]:
        if os.path.lexists(root / rel):
            unlink_under(root, rel)
            gone.append(rel)
    if gone:
        log.info("%s: removed %d temporary files left by an interrupted save", root, len(gone))
    return gone


def _lock_session(root: Path) -> int:
    """An exclusive lock on the session folder itself (released by the OS if we die).

    The lock is the kernel's ``flock`` on a descriptor of the folder, not on ``.lock``: a user
    who deletes ``.lock`` (as one would a stale lock file) cannot let a second writer in.
    ``.lock`` only tells the pid of the holder.
    """
    dfd = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(dfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(dfd)
        try:
            other = read_under(root, LOCK_FILE).decode(errors="replace").strip()[:32] or "?"
        except OSError:
            other = "?"
        raise StoreError(
            f"{root}: session is open in another process (pid {other}); close that process first (a review "
            "server: Ctrl-C), or open the session read-only (info, queue, export). The lock ends with that "
            "process, so deleting .lock does not release it"
        ) from None
    except OSError as e:
        os.close(dfd)
        raise StoreError(f"{root}: cannot lock the session folder for writing ({e.strerror})") from None
    except BaseException:
        os.close(dfd)
        raise
    try:
        fd = open_under(root, LOCK_FILE, os.O_RDWR | os.O_CREAT)
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        finally:
            os.close(fd)
    except BaseException:
        os.close(dfd)
        raise
    return dfd
