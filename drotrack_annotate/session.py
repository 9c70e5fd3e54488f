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

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError, StoreError
from drotrack_annotate.params import DEFAULT_PRESET
from drotrack_annotate.store.annotations import DeferredEdits
from drotrack_annotate.store.frames import FrameStore
from drotrack_annotate.store.journal import JOURNAL_NAME, Journal
from drotrack_annotate.review_queue import QueueItem, box_iou
from drotrack_annotate.store.runs import RunData, RunInfo
from drotrack_annotate.types import BoxSource, FrameLabel, FrameState
# The parts Session is made of (one job each); their names stay importable from here.
from drotrack_annotate.session_history import HISTORY_CELLS, HistoryMixin, UndoBlocked  # noqa: F401
from drotrack_annotate.session_labels import LabelsMixin
from drotrack_annotate.session_model import (  # noqa: F401 - the public API lives here
    IMP,
    KEY,
    LAYERS,
    LOCK_FILE,
    PROP,
    TRACK,
    Change,
    Edit,
    NothingToTrack,
    Subscriber,
    Track,
    _StateLock,
    default_reviewer,
    edit_from_record,
    edit_to_record,
    lerp_box,
)
from drotrack_annotate.session_plan import (  # noqa: F401
    AGREE_IOU,
    LOST_CONFIDENCE,
    Pass,
    blend_passes,
    blend_span,
    drop_beyond_new_keys,
    pass_ambiguity,
    plan_passes,
    result_label,
)
from drotrack_annotate.session_store import StoreMixin, labelling_info  # noqa: F401

log = logging.getLogger(__name__)


class Session(StoreMixin, LabelsMixin, HistoryMixin):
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
        self._kept_cells = 0  # cells the history holds with values (bounded: session_history)
        self._compact_at = 0  # history before this index is compacted
        self._edit_json: dict[str, bytes] = {}  # edit id -> its record, encoded once
        self._fold_cache: dict[Any, Any] = {}  # cells and overlays encoded by earlier saves
        self._lazy_history: "list | DeferredEdits | None" = None  # a read-only open's fold history, not decoded yet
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
        reach a frame they are blended (see :func:`blend_span`), so with equal confidences
        this is linear interpolation between keyframes, corrected by the tracker.
        ``between``: only the span after ``from_frame``, the two ways of ``both`` (the UI's
        "re-track between keyframes": the span the reviewer is on, nothing before it).

        Only proposals change (tracker output never overwrites a keyframe; imported labels
        stay in front of the proposals unless ``replace_imported``); the whole retrack
        is one undoable edit. ``cancel`` (or Ctrl-C) stops it, keeping what was proposed:
        the run file is finished and the proposals so far are applied (then Ctrl-C is
        re-raised). Frames where the tracker reports LOST become proposals with state ABSENT,
        status LOST, no box and confidence <= 0.1. ``progress(done, total)`` after every
        frame; ``on_proposal(frame, label)`` as each frame is proposed (a two-pass frame
        is reported again when blended). Returns the run id (see :meth:`runs`).
        """
        from drotrack_annotate.store.runs import RunWriter, new_run_id
        from drotrack_annotate.tracker.engines import engine_params, make_engine
        from drotrack_annotate.video import decode_frames_ahead

        if direction not in ("forward", "backward", "both", "between"):
            raise InputError(f"direction must be forward, backward, both or between, got {direction!r}")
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
        # The session's frame rate (its video's, or ingest --fps; 30 for a folder) reaches the
        # engine: below rate.reference its frame-counted constants are rescaled (tracker/framerate.py).
        make = tracker_factory or (lambda: make_engine(preset_name, params=params, fps=self.info.fps))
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
                frames_iter = decode_frames_ahead(self.frames.frame, p.frames)  # the tracker's thread helps when it would wait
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
                        elif on_proposal is not None:  # one of two passes: provisional until both are blended
                            on_proposal(f, lab)
                        done += 1
                        if progress is not None:
                            progress(done, total)
                finally:
                    frames_iter.close()  # type: ignore[attr-defined]
        except BaseException as e:  # Ctrl-C included: keep what was proposed, then re-raise
            interrupted = e
        finally:
            for pi, p in enumerate(passes):  # a two-pass span is blended whole (its crossover)
                if p.partner is not None and p.partner < pi:
                    a_pass = passes[p.partner]
                    for f, (blended, iou) in blend_span(raw[p.partner], a_pass.init_frame, raw[pi], p.init_frame).items():
                        finalise(f, blended, "both", iou, pass_ambiguity(a_pass.init_frame, p.init_frame, f))
            # Frames only one of two passes reached keep its proposal.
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


