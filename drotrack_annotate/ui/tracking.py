"""The tracking job: track forward, re-track from a frame or both ways between keyframes,
cancel, and the run's report.

A mixin of :class:`~drotrack_annotate.ui.app.ReviewApp`. One job per app (the tracker uses both
cores anyway); its live proposals are shown from here until the session applies the run.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import FrameLabel

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView


#: The DroTrack variants that take the "half size" and "no relative correction" options.
VARIANTS = ("full", "angular", "fcm")


def engine_choices() -> list[str]:
    """The engines the Preset list offers: the presets that can run here (NanoTrack's only when
    its model files are found), default first, without the -hs / -norc spellings (checkboxes)."""
    from drotrack_annotate.tracker.engines import available_presets

    return [p for p in available_presets() if not p.endswith(("-hs", "-norc"))]


def preset_name(variant: str, half: bool, norc: bool = False) -> str:
    """The preset name for a UI choice (``full-norc-hs`` style); the other engines (``paper-*``,
    ``nano``, ``hybrid``) take neither option."""
    from drotrack_annotate.tracker.engines import all_presets

    if variant not in VARIANTS:
        if variant in all_presets() and not variant.endswith(("-hs", "-norc")):
            if half or norc:
                raise InputError(f"'Half size' and 'No relative correction' apply to {', '.join(VARIANTS)}, not {variant}")
            return variant
        raise InputError(f"unknown tracker variant or engine {variant!r}; valid: {', '.join(engine_choices())}")
    return variant + ("-norc" if norc else "") + ("-hs" if half else "")


@dataclass
class _Job:
    """The tracking run in progress (one per app: the tracker uses both cores anyway)."""

    track_id: int
    from_frame: int
    preset: str
    owner: int | None  # client id that started it (its view follows the proposals)
    reviewer: str = ""  # who started it (named to the other reviewers when it changes their frame)
    cancel: threading.Event = field(default_factory=threading.Event)
    done: int = 0
    total: int = 0
    latest: int | None = None
    # The session applies a run's proposals when it ends; until then the UI shows them from
    # here, as on_proposal reports them.
    live: dict[int, FrameLabel] = field(default_factory=dict)
    finished: bool = False
    error: str | None = None
    run_id: str | None = None
    thread: threading.Thread | None = None
    direction: str = "forward"
    back_to: int | None = None  # the frame the owner's view returns to (None: from_frame)
    span: tuple[int, int] | None = None  # first and last frame the run re-proposes (both ways)


def keyframes_around(keys: list[int], frame: int) -> tuple[int | None, int | None]:
    """The keyframe at or before ``frame`` and the first one after it (None where there is
    none); on a keyframe, the span is from it to the next, as for interpolation."""
    before = [k for k in keys if k <= frame]
    after = [k for k in keys if k > frame]
    return (before[-1] if before else None, after[0] if after else None)


class TrackingActions:
    """Starting, following and reporting tracking runs (a ReviewApp part)."""

    def _preset(self, view: ClientView) -> str:
        w = view.w
        if w.variant is None:
            return preset_name(self.default_variant, False)
        return preset_name(str(w.variant.value), bool(w.half.value), bool(w.norc.value))

    def track_forward(self, view: ClientView) -> None:
        """Track from the last keyframe at or before the current frame, to the end."""
        tid = self._require_track(view)
        keys = [k for k in self.session.keyframes(tid)]
        with view.lock:
            cur = view.frame
        before = [k for k in keys if k <= cur]
        if not before:
            raise InputError(f"no keyframe at or before frame {cur}: draw or accept a box first")
        self._start_job(view, tid, max(before))

    def retrack_here(self, view: ClientView) -> None:
        """Re-track from the current frame; a proposal there is accepted first (the reviewer
        asked to start from this box, so it is reviewed)."""
        tid = self._require_track(view)
        with view.lock:
            cur, who = view.frame, view.reviewer
        job = self.job()
        if job is not None and not job.finished:
            # Before the accept below: a refused re-track must not leave a keyframe behind.
            raise InputError(f"already tracking (frame {job.latest}); cancel it first")
        lab = self.session.label(tid, cur)
        if not lab.is_keyframe:
            if lab.box is None:
                raise InputError(f"frame {cur} has no box: draw one, then re-track")
            self.session.accept(tid, cur, who)
            # Said, not silent: the re-track starts from this proposal, now a reviewed box.
            self._notify(view, "Accepted", f"frame {cur}'s proposal is the re-track's start box "
                         "(Ctrl+Z takes it back)")
        self._start_job(view, tid, cur)

    def retrack_between(self, view: ClientView) -> None:
        """Re-track both ways between the keyframes around the current frame: the session runs
        the tracker forward from the keyframe before and backward from the one after, and
        blends the two passes (``Session.retrack(direction="between")``: that span only;
        keyframes stay as they are)."""
        tid = self._require_track(view)
        with view.lock:
            cur = view.frame
        keys = sorted(self.session.keyframes(tid))
        a, b = keyframes_around(keys, cur)
        if a is None or b is None:
            side = "before" if a is None else "after"
            raise InputError(f"no keyframe {side} frame {cur}: re-tracking both ways needs a keyframe "
                             "on each side (draw or accept a box there, or use T / R)")
        if b == a + 1:
            raise InputError(f"keyframes {a} and {b} are neighbours: nothing between them to re-track")
        boxes = {k: self.session.label(tid, k).box for k in keys}
        for k in (a, b):
            if boxes[k] is None:
                raise InputError(f"keyframe {k} has no box (the object is marked not visible there): "
                                 "re-tracking both ways needs a box on each side; use T or R for one way")
        self._start_job(view, tid, a, direction="between", back_to=cur, span=(a + 1, b - 1))
        self._notify(view, "Re-tracking both ways",
                     f"frames {a + 1}–{b - 1} between keyframes {a} and {b}; Esc cancels")

    def cancel_tracking(self) -> None:
        job = self.job()
        if job is None or job.finished:
            raise InputError("no tracking in progress")
        job.cancel.set()

    def _start_job(self, view: ClientView, tid: int, from_frame: int, direction: str = "forward",
                   back_to: int | None = None, span: tuple[int, int] | None = None) -> None:
        preset = self._preset(view)
        with self._job_lock:
            if self._job is not None and not self._job.finished:
                raise InputError(f"already tracking (frame {self._job.latest}); cancel it first")
            owner = view.client.client_id if view.client is not None else None
            job = _Job(track_id=tid, from_frame=from_frame, preset=preset, owner=owner,
                       reviewer=view.reviewer, direction=direction, back_to=back_to, span=span)
            self._job = job
        with view.lock:
            view.follow_tracking = True
            reviewer = view.reviewer

        def progress(done: int, total: int) -> None:
            job.done, job.total = int(done), int(total)

        def on_proposal(frame: int, label: FrameLabel) -> None:
            job.live[int(frame)] = label
            job.latest = int(frame)

        def work() -> None:
            try:
                job.run_id = self.session.retrack(
                    tid, from_frame, preset=preset, direction=direction, progress=progress,
                    cancel=job.cancel, on_proposal=on_proposal, reviewer=reviewer,
                )
            except Exception as e:  # reported to the owner's UI; the server keeps running
                job.error = str(e) or type(e).__name__
            finally:
                job.finished = True

        job.thread = threading.Thread(target=work, name="review-track", daemon=True)
        job.thread.start()

    def _finish_job(self, job: _Job) -> None:
        opts = self._run_options()
        for v in self.views():
            if v.w.progress is not None:
                v.w.progress.visible = False
            if v.w.run is not None and tuple(v.w.run.options) != opts:
                v.w.run.options = opts
            with v.lock:
                follow, v.follow_tracking = v.follow_tracking, False
            if follow:
                # Back where the reviewer started, ready to step through the new proposals.
                self.goto(v, job.from_frame if job.back_to is None else job.back_to)
            is_owner = v.client is not None and v.client.client_id == job.owner
            if v.w.track_info is not None:
                if job.error:
                    v.w.track_info.content = f"Tracking failed: {job.error}"
                elif job.cancel.is_set():
                    v.w.track_info.content = (
                        f"Tracking cancelled at frame {job.latest}" if job.latest is not None
                        else f"Tracking cancelled before its first frame (from frame {job.from_frame})")
                elif job.span is not None:
                    v.w.track_info.content = (f"Re-tracked frames {job.span[0]}–{job.span[1]} {job.direction} "
                                              f"ways (run `{job.run_id}`)")
                else:
                    v.w.track_info.content = f"Tracked to frame {job.latest} (run `{job.run_id}`)"
            with v.lock:
                here, on_track = v.frame, v.track_id == job.track_id
            if not is_owner and on_track and here in job.live and not job.error:
                # Someone else's run changed the box on the frame this reviewer looks at: say so.
                span = f"{min(job.live)}–{max(job.live)}"
                self._notify(v, "Frame re-tracked", f"{job.reviewer} re-tracked frames {span}: "
                             f"frame {here}'s box changed")
            if is_owner:
                if job.error:
                    self._notify(v, "Tracking failed", job.error, error=True)
                else:
                    self._notify(v, "Tracking done" if not job.cancel.is_set() else "Tracking cancelled",
                                 f"{job.done} frames")
            v.plot_sent = 0.0  # the plot changed everywhere: let it through the throttle
