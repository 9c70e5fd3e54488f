"""Tracks and label layers of a session: reading labels, and the edits reviewers make."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from typing import Any

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo, TrackStatus
from drotrack_annotate.session_model import (
    KEY,
    IMP,
    PROP,
    LAYERS,
    TRACK,
    _PROP_SOURCES,
    _new_layers,
    default_reviewer,
    Track,
    Change,
    lerp_box,
)

log = logging.getLogger(__name__)


class LabelsMixin:
    """Tracks, the three label layers, and every labelling edit (see :class:`Session`)."""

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
                "edits": len(self._history) + len(self._lazy_history or ()),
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

