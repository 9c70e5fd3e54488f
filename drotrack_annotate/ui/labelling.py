"""The labelling actions: draw, accept, mark a state, undo / redo, interpolate, nudge, the box
fields, save.

A mixin of :class:`~drotrack_annotate.ui.app.ReviewApp` (it uses its session, views, refresh
and notifications). Each action is one session edit (undoable), refused with an
:class:`~drotrack_annotate.errors.InputError` that the UI shows as a message.
"""

from __future__ import annotations

import contextlib
import math
from typing import TYPE_CHECKING

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box, FrameLabel, FrameState
from drotrack_annotate.ui.state import run_id_of
from drotrack_annotate.ui.tracking import keyframes_around

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView


class LabellingActions:
    """The edits a reviewer makes on the current frame (a ReviewApp part)."""

    def _require_track(self, view: ClientView) -> int:
        with view.lock:
            tid = view.track_id
        if tid is None:
            raise InputError("draw a box on the frame first: it starts the object")
        return tid

    def _refuse_while_live(self, tid: int, frame: int, what: str) -> None:
        """InputError when ``frame`` shows a run's live proposal: the session still holds the
        previous proposal there, so acting on it would commit a box the reviewer never saw."""
        job = self.job()
        if job is None or job.finished or job.track_id != tid or frame not in job.live:
            return
        if self.session.label(tid, frame).is_keyframe:
            return
        raise InputError(f"frame {frame} is being re-tracked: {what} it once tracking ends "
                         "(or cancel tracking), or draw the box to correct it now")

    def draw_box(self, view: ClientView, box: Box) -> None:
        """A box the reviewer drew on the current frame: starts a track, or corrects it."""
        box = box.validate_in_frame(self.width, self.height)
        with view.lock:
            tid, frame, who = view.track_id, view.frame, view.reviewer
        if tid is None:
            tid = int(self.session.add_track(label="object", reviewer=who))
            with view.lock:
                view.track_id = tid
                view.new_object = False
            self._refresh_track_options()
        self.session.set_box(tid, frame, box, who)
        self.refresh(view, force_panels=True)

    def new_track(self, view: ClientView) -> None:
        with view.lock:
            view.track_id = None
            view.new_object = True  # the next box starts another object
        self._notify(view, "New object", "Drag its box on the frame.")
        self.refresh(view, force_panels=True)

    def accept(self, view: ClientView) -> None:
        tid = self._require_track(view)
        with view.lock:
            frame, who = view.frame, view.reviewer
        self._refuse_while_live(tid, frame, "accept")
        lab = self.session.label(tid, frame)
        if lab.box is None and lab.state in (FrameState.PRESENT, FrameState.OCCLUDED):
            raise InputError(f"frame {frame} has no box to accept: draw one")
        self.session.accept(tid, frame, who)
        self.refresh(view, force_panels=True)

    def mark(self, view: ClientView, state: FrameState) -> None:
        tid = self._require_track(view)
        with view.lock:
            frame, who = view.frame, view.reviewer
        if state in (FrameState.PRESENT, FrameState.OCCLUDED):
            self._refuse_while_live(tid, frame, f"mark {state.value}")  # keeps the frame's box
            lab = self.session.label(tid, frame)
            if lab.box is None:
                # After X the frame has no box: bring back the one a run proposed here.
                box = self._proposed_box(lab, frame)
                if box is None:
                    raise InputError(f"frame {frame} has no box to show: draw it")
                self.session.set_box(tid, frame, box, who)
                self._notify(view, "Box restored", f"frame {frame}: the tracker's box, now reviewed")
                if state is FrameState.PRESENT:
                    self.refresh(view, force_panels=True)
                    return
        self.session.set_state(tid, frame, state, who)
        self.refresh(view, force_panels=True)

    def _proposed_box(self, lab: FrameLabel, frame: int) -> Box | None:
        """The box the label's run, else the newest run that has one, proposed for ``frame``."""
        runs = [lab.run_id] if lab.run_id else []
        with contextlib.suppress(Exception):
            runs += [run_id_of(r) for r in reversed(list(self.session.runs()))]
        for rid in runs:
            box = self._run_box(rid, frame)
            if box is not None:
                return box
        return None

    def undo(self, view: ClientView) -> None:
        if not self.session.undo(reviewer=view.reviewer):
            raise InputError("nothing to undo")
        self._show_undone(view, "undo")
        self.refresh(view, force_panels=True)

    def redo(self, view: ClientView) -> None:
        if not self.session.redo(reviewer=view.reviewer):
            raise InputError("nothing to redo")
        self._show_undone(view, "redo")
        self.refresh(view, force_panels=True)

    def _show_undone(self, view: ClientView, op: str) -> None:
        """Undo takes back the reviewer's newest edit wherever it is: go to its frame (when the
        view is not on one of them) and say what it was, so no edit is undone unseen."""
        with view.lock:
            who, cur = view.reviewer, view.frame
        hist = self.session.history()
        by_id = {e.edit_id: e for e in hist}
        mine = next((e for e in reversed(hist) if e.op == op and e.reviewer == who), None)
        target = by_id.get(mine.target) if mine is not None and mine.target else None
        if target is not None and target.op == "undo" and target.target in by_id:
            target = by_id[target.target]  # a redo: name the edit it brought back
        if mine is None or target is None:
            return
        frames = mine.frames or target.frames
        where = ("" if not frames else f" on frame {frames[0]}" if len(frames) == 1
                 else f" on frames {frames[0]}–{frames[-1]}")
        objs = ", ".join(str(t) for t in target.track_ids)
        self._notify(view, "Undone" if op == "undo" else "Redone",
                     f"{target.op.replace('_', ' ')}{where} (object {objs})")
        if frames and cur not in frames:
            self.goto(view, frames[0])

    def save(self, view: ClientView | None = None) -> None:
        self.session.save()
        if view is not None:
            self._notify(view, "Saved", str(getattr(self.session, "root", "session")))  # Session.root: its folder

    def apply_box_fields(self, view: ClientView) -> None:
        vals = []
        for k in ("x", "y", "w", "h"):
            v = view.w.box[k].value
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"box {k} must be a number, got {v!r}")
            vals.append(float(v))
        self.draw_box(view, Box(*vals))

    def interpolate(self, view: ClientView) -> None:
        """CVAT-style linear boxes between the keyframes around the current frame (proposals,
        so a re-track or a correction replaces them; one undoable edit)."""
        tid = self._require_track(view)
        with view.lock:
            cur, who = view.frame, view.reviewer
        a, b = keyframes_around(sorted(self.session.keyframes(tid)), cur)
        if a is None or b is None:
            raise InputError(f"frame {cur} is not between two keyframes: draw or accept a box on each side")
        job = self.job()
        if job is not None and not job.finished and job.track_id == tid:
            raise InputError(f"already tracking (frame {job.latest}); cancel it first")
        n = self.session.interpolate(tid, a, b, reviewer=who)
        self._notify(view, "Interpolated", f"frames {a + 1}–{b - 1} ({n} boxes) between keyframes {a} and {b}")
        self.refresh(view, force_panels=True)

    def nudge(self, view: ClientView, dx: float, dy: float) -> None:
        """Move the current frame's box by (dx, dy) image pixels: a correction (undoable)."""
        tid = self._require_track(view)
        with view.lock:
            frame = view.frame
        self._refuse_while_live(tid, frame, "nudge")
        box = self.session.label(tid, frame).box
        if box is None:
            raise InputError(f"frame {frame} has no box to move: draw one")
        x = min(max(box.x + dx, 0.0), self.width - box.w)
        y = min(max(box.y + dy, 0.0), self.height - box.h)
        self.draw_box(view, Box(x, y, box.w, box.h))
