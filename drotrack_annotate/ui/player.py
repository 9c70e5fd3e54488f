"""The player: going to a frame (keys, slider, queue), playback at the chosen fps, the view
following a tracking run, and the ticker that drives them and brings every tab up to date
after edits from elsewhere.

A part of :class:`~drotrack_annotate.ui.app.ReviewApp`. How far playback advances on a tick
is the pure :func:`play_advance`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Any

from drotrack_annotate.errors import InputError
from drotrack_annotate.ui.display import panels_due
from drotrack_annotate.ui.state import int_in

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView
    from drotrack_annotate.ui.tracking import _Job

log = logging.getLogger("drotrack_annotate.ui.app")

MAX_FPS = 120.0
TICK_S = 1 / 60  # ticker period when idle: edits from others, tracking display
PLAY_TICK_S = 1 / 120  # ticker period while a client plays (frame times within 8 ms)
TRACK_DISPLAY_HZ = 5.0  # how often a tracking client's view follows the newest proposal (the browser repaints cost CPU the tracker needs)


def play_advance(now: float, last_step: float, fps: float) -> tuple[int, float]:
    """Playback on a tick at ``now`` (seconds), the last frame step at ``last_step``: how many
    frames to advance (0: not yet) and the new ``last_step``. Late ticks catch up by whole
    frames, so playback keeps the video's speed; more than 0.5 s behind (the machine was
    busy), it restarts the clock instead of racing to catch up."""
    if now - last_step < 1.0 / fps:
        return 0, last_step
    n = max(1, int((now - last_step) * fps))
    last = last_step + n / fps
    if now - last > 0.5:
        last = now
    return n, last


class Player:
    """Frame navigation, playback and the ticker (a ReviewApp part)."""

    def goto(self, view: ClientView, frame: int) -> None:
        frame = int_in(frame, 0, self.n - 1, "frame")
        with view.lock:
            if frame != view.frame:
                # The reviewer moved away: stop dragging their view along with the tracker.
                view.follow_tracking = False
            view.frame = view.play_pos = frame
        # The frame first; the slider and the other panels follow (see PANEL_IDLE_S). The jump
        # field now, so that a number typed after the step is not overwritten by them.
        if not view.playing:
            self._show_jump(view)
        self.refresh(view, defer_panels=True)

    def step(self, view: ClientView, delta: int) -> None:
        with view.lock:
            target = min(max(view.frame + delta, 0), self.n - 1)
        self.goto(view, target)

    def keyframe_step(self, view: ClientView, direction: int) -> None:
        tid = self._require_track(view)
        keys = list(self.session.keyframes(tid))
        with view.lock:
            cur = view.frame
        cands = [k for k in keys if (k > cur if direction > 0 else k < cur)]
        if not cands:
            raise InputError("no keyframe " + ("after" if direction > 0 else "before") + f" frame {cur}")
        self.goto(view, min(cands) if direction > 0 else max(cands))

    # -- the ticker: playback, tracking display, edits from others (the session autosaves) -----
    def _tick_loop(self) -> None:
        last_track_show = 0.0
        seen_tracks = -1
        last_error: list[Any] = ["", 0.0]
        period = TICK_S
        while not self._stop.wait(period):
            now = time.monotonic()
            # While playing, tick finely: a frame due at 33.3 ms must not wait for the 50 ms
            # tick (that would drop frames to keep the speed).
            period = PLAY_TICK_S if any(v.playing for v in self.views()) else TICK_S
            try:
                job = self.job()
                ntracks = len(self.session.tracks())
                if ntracks != seen_tracks:
                    seen_tracks = ntracks
                    self._refresh_track_options()
                show_job = job is not None and now - last_track_show >= 1.0 / TRACK_DISPLAY_HZ
                if show_job:
                    last_track_show = now
                for view in self.views():
                    self._tick_view(view, job, show_job, now)
                if job is not None and job.finished and not getattr(job, "_reported", False):
                    job._reported = True  # type: ignore[attr-defined]
                    self._finish_job(job)
            except Exception as e:  # never let the ticker die: the UI would freeze
                # ...and never flood the terminal either: one report per distinct error a minute.
                sig = f"{type(e).__name__}: {e}"
                if sig != last_error[0] or now - last_error[1] > 60:
                    last_error[:] = [sig, now]
                    log.exception("review UI ticker: %s", sig)

    def _tick_view(self, view: ClientView, job: _Job | None, show_job: bool, now: float) -> None:
        w = view.w
        if view.playing and w.fps is not None:
            fps = float(w.fps.value) if isinstance(w.fps.value, (int, float)) else self.fps
            fps = min(max(fps, 1.0), MAX_FPS) if math.isfinite(fps) else self.fps
            n_steps, view.last_play_step = play_advance(now, view.last_play_step, fps)
            with view.lock:
                if n_steps:
                    view.play_pos = min(view.play_pos + n_steps, self.n - 1)
                    view.follow_tracking = False
                hidden = view.page_hidden
                if hidden:
                    view.frame = view.play_pos  # a tab in the background is drawn when it is back
            if not hidden:
                # The clock moves on; the picture shown is the newest one rendered up to it
                # (the prefetch worker renders ahead, off this thread, so no tab's tick waits
                # on a render, and a slow machine skips frames rather than falling behind).
                self.refresh(view, defer_panels=True, play=True)
                self._play_ahead(view, fps)
            with view.lock:
                if view.frame >= self.n - 1:
                    view.playing = False
            if not view.playing and w.play is not None and w.play.value:
                w.play.value = False  # its on_update brings the panels up to date
        if show_job and job is not None:
            if w.progress is not None and not job.finished:
                w.progress.visible = True
                w.progress.value = 100.0 * job.done / job.total if job.total else 0.0
                if w.track_info is not None:
                    w.track_info.content = f"Tracking {job.preset}: {job.done}/{job.total or '?'}"
            if view.follow_tracking and job.latest is not None and view.frame != job.latest:
                with view.lock:
                    view.frame = job.latest
                if w.slider is not None:
                    w.slider.value = job.latest
                self.refresh(view)
        if panels_due(now, view.panels_due, view.panels_late):
            self._catch_up_panels(view)
        if view.seen_change != self._change_count():
            self.refresh(view)  # someone (another reviewer, a run ending) changed the session
            if not view.playing:
                self._show_queue(view)  # the queue changed with it
        self._refresh_plot(view, now)

    def _catch_up_panels(self, view: ClientView) -> None:
        """The deferred panel update of a navigation: slider, status, fields, queue, plot."""
        self.refresh(view, force_panels=True)
        view.plot_sent = 0.0  # the plot's marker follows now, not on the next 1 s tick
