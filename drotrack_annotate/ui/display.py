"""What a tab sees of the frame: the label, diagnostics and overlay composed into one render
key, the JPEG made once per key (cached for every tab with the same canvas), sent only when
the key changes, the next frame prefetched; and when the panels follow a step.

A part of :class:`~drotrack_annotate.ui.app.ReviewApp`. The drawing and encoding are
:mod:`~drotrack_annotate.ui.render`, the geometry :mod:`~drotrack_annotate.ui.layout`.
"""

from __future__ import annotations

import math
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState
from drotrack_annotate.ui import viser_compat
from drotrack_annotate.ui.diag import overlay_geometry
from drotrack_annotate.ui.layout import Letterbox, ViewWindow, draft_window, letterbox
from drotrack_annotate.ui.render import Overlay, render_draft, render_jpeg

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView

# Stepping shows the frame first; the panel (status, slider, box fields, queue, diagnostics,
# plot) follows once the reviewer pauses this long, or at least this often while they keep
# stepping. Each panel update is React work on the page's main thread, which the next
# frame's decode and texture upload wait for (bench_ui.py --breakdown measures it).
PANEL_IDLE_S = 0.25
PANEL_MAX_STALE_S = 0.6
#: Playback draws half-size frames (decoded at half size: a third of the cost) once a full
#: frame's render takes more than this share of the frame interval (a loaded machine).
DRAFT_SHARE = 0.5
#: Playback switches to drafts for the rest of the run once this share of its frames were
#: skipped (moving average): the machine as a whole (server and browser) cannot keep up, even
#: when one render alone fits the frame time.
DRAFT_SKIPPED = 0.25
#: Playback looks back this many frames from the clock's for one that is already rendered.
PLAY_LOOKBACK = 12
#: A tab's playback draws drafts while a reviewer has acted in another tab this recently: their
#: steps must not wait on this tab's frames (on the server, and in the browser they share).
OTHER_TAB_ACTIVE_S = 1.5
#: ...and shows at most this many frames a second (the clock keeps the video's speed).
YIELD_FPS = 12.0
#: Render workers (frames ahead for steps and playback). Decoding, drawing and encoding run in
#: OpenCV without the GIL, so two tabs playing use both cores of a small machine.
PREFETCH_WORKERS = 2
#: Frames rendered ahead of playback's clock per request (the first lands where the clock will
#: be when it is done: playback skips the frames the machine cannot render, never queues them).
PLAY_AHEAD = 3


def panels_due(now: float, due: float | None, late: float | None) -> bool:
    """Whether a deferred panel update (due at ``due`` after the last step, at the latest at
    ``late`` after the first) should go out at ``now``."""
    return due is not None and late is not None and (now >= due or now >= late)


def play_targets(pos: int, last: int, render_s: float | None, fps: float) -> list[int]:
    """The frames to render ahead of playback at frame ``pos``: the first is where the clock
    will be when one render (``render_s``, None: unknown) is done, then the next ones; never
    past ``last``. A slow machine thus shows every k-th frame on time instead of a backlog."""
    lead = max(1, math.ceil((render_s or 0.0) * fps))
    return sorted({min(pos + lead + i, last) for i in range(PLAY_AHEAD)} - {pos} or {last})


def skipped_share(avg: float, skipped: bool) -> float:
    """The moving average of skipped frames after one more frame shown (``skipped``: the
    frame shown was not the one after the previous)."""
    return 0.8 * avg + 0.2 * float(skipped)


def use_draft(full_render_s: float | None, fps: float, share: float = 1.0) -> bool:
    """Whether playback at ``fps`` draws half-size frames: the full ones take too long.
    ``share``: renders per frame time each render worker has to make (tabs playing / workers)."""
    return full_render_s is not None and full_render_s * share > DRAFT_SHARE / fps


def send_width(max_width: int | None, canvas_w: int) -> int | None:
    """The widest picture worth sending: the canvas's pixel width (the browser would only
    scale more pixels down, after they were encoded and sent), or the app's cap if smaller;
    None when neither is known."""
    caps = [c for c in (max_width, canvas_w) if c]
    return min(caps) if caps else None


#: The view whose panels this thread is updating inside ``refresh`` (see there).
IN_PANEL_UPDATE = threading.local()


class FrameDisplay:
    """Composing, rendering, sending and prefetching one tab's frame (a ReviewApp part)."""

    def _frame_bgr(self, i: int) -> np.ndarray:
        return self._frames.get_or_make(i, lambda: self.session.frames.frame(i))

    def _frame_half(self, i: int) -> np.ndarray:
        return self._frames_half.get_or_make(i, lambda: self.session.frames.frame(i, half=True))

    def _label(self, tid: int | None, frame: int) -> FrameLabel:
        if tid is None:
            return FrameLabel(frame=frame, box=None)
        lab = self.session.label(tid, frame)
        job = self.job()
        if job is not None and not job.finished and job.track_id == tid and not lab.is_keyframe:
            live = job.live.get(frame)
            if live is not None:
                return live
        return lab

    def _diagnostics(self, tid: int | None, frame: int, run_id: str | None) -> Any:
        get = getattr(self.session, "diagnostics", None)
        if tid is None or get is None:
            return None
        job = self.job()
        if job is not None and not job.finished and job.track_id == tid and frame in job.live:
            return None  # the run's file is still being written: its figures come at the end
        key = (tid, frame, run_id, self._version(frame))
        return self._diag_cache.get_or_make(key, lambda: get(tid, frame, run_id=run_id))

    def _overlay(self, view: ClientView, lab: FrameLabel, diag: Any) -> Overlay:
        w = view.w
        corners, search, segment = overlay_geometry(diag)
        on = lambda h, d: bool(h.value) if h is not None else d  # noqa: E731
        conf = lab.confidence
        who = lab.reviewer if lab.source.is_reviewed else None
        parts = [f"{lab.frame}/{self.n - 1}", lab.source.value]  # 0-based, like the slider, queue and track --from
        if lab.state is not FrameState.PRESENT:
            parts.append(lab.state.value.upper())
        if conf is not None and lab.source is BoxSource.PROPOSAL:
            parts.append(f"conf {conf:.2f}")
        if who:
            parts.append(f"by {who}")
        ghost = None
        if view.run_id is not None:
            ghost = self._run_box(view.run_id, lab.frame)
            parts.append("run box dashed white" if ghost is not None else "not in run")
        return Overlay(
            box=lab.box, source=lab.source, state=lab.state, confidence=conf, status=lab.status,
            corners=corners if on(w.show_corners, False) else (),
            search_area=search if on(w.show_search, False) else None,
            segment=segment if on(w.show_segment, False) else (),
            ghost=ghost,
            caption="  ".join(parts),
        )

    def _run_box(self, run_id: str, frame: int) -> Box | None:
        """The box a given run proposed for ``frame`` (to compare runs), None if it has none."""
        get = getattr(self.session, "run_data", None)
        if get is None:
            return None
        try:
            rec = get(run_id).proposals.get(frame) or {}
        except DroTrackError:
            return None
        b = rec.get("box")
        if isinstance(b, (list, tuple)) and len(b) == 4:
            try:
                return Box(*(float(v) for v in b))
            except (InputError, TypeError, ValueError):
                return None
        return None

    def _compose(self, view: ClientView, frame: int, draft: bool = False
                 ) -> tuple[tuple, Overlay, Letterbox | ViewWindow, FrameLabel, Any]:
        """What ``view`` should see on ``frame``: the render key and its parts. ``draft``:
        the half-size picture playback shows on a loaded machine (same view, fewer pixels)."""
        with view.lock:
            tid, run_id, aspect = view.track_id, view.run_id, view.aspect
        if tid is not None and tid not in self._tracks():
            # Its object was removed (an undo of the first box): fall back to another one.
            tracks = self._tracks()
            with view.lock:
                view.track_id = tid = tracks[0] if tracks else None
        lab = self._label(tid, frame)
        diag = self._diagnostics(tid, frame, run_id)
        ov = self._overlay(view, lab, diag)
        cam = getattr(view.client, "camera", None)
        lb = letterbox(self.width, self.height, aspect,
                       send_width(self.max_width, int(getattr(cam, "image_width", 0) or 0)))
        win = self._window(view, lb, lab)
        if draft:
            win = draft_window(win)
            return (frame, ov, lb, win, True), ov, win, lab, diag
        return (frame, ov, lb, win, False), ov, (win if win.zoom > 1 else lb), lab, diag

    def _jpeg(self, key: tuple, ov: Overlay, lb: Letterbox | ViewWindow) -> bytes:
        frame, draft = key[0], key[4]

        def make() -> bytes:
            t0 = time.perf_counter()
            if draft:
                assert isinstance(lb, ViewWindow)
                jpg = render_draft(self._frame_half(frame), ov, lb, self.jpeg_quality)
            else:
                jpg = render_jpeg(self._frame_bgr(frame), ov, lb, self.jpeg_quality)
            dt = time.perf_counter() - t0
            old = self._render_s.get(draft)
            self._render_s[draft] = dt if old is None else 0.7 * old + 0.3 * dt
            self._renders += 1
            return jpg

        return self._jpegs.get_or_make(key, make)

    def _ready_play_frame(self, view: ClientView, cur: int, pos: int) -> tuple | None:
        """The newest frame in ``(cur, pos]`` whose picture is already rendered (full or
        draft), with its compose result, or None: playback never waits for a render."""
        for f in range(pos, max(cur, pos - PLAY_LOOKBACK), -1):
            for draft in (False, True):
                got = self._compose(view, f, draft)
                if self._jpegs.peek(got[0]) is not None:
                    return (f, *got)
        return None

    def _yielding(self, view: ClientView) -> bool:
        """Whether a reviewer acted in another tab just now (``view``'s playback yields)."""
        now = time.monotonic()
        return any(v is not view and now - v.last_input < OTHER_TAB_ACTIVE_S for v in self.views())

    def _play_ahead(self, view: ClientView, fps: float) -> None:
        """Have the frames playback will reach next rendered in the background."""
        with view.lock:
            pos = view.play_pos
        views = self.views()
        yielding = self._yielding(view)
        share = max(1, sum(1 for v in views if v.playing)) / PREFETCH_WORKERS
        if view.play_skipped > DRAFT_SKIPPED:
            view.play_draft = True  # for the rest of this run: no flicker between the two
        draft = yielding or view.play_draft or use_draft(self._render_s.get(False), fps, share)
        render_s = self._render_s.get(draft)
        if yielding:
            render_s = max(render_s or 0.0, 1.0 / YIELD_FPS)
        targets = play_targets(pos, self.n - 1, render_s, fps)
        self._prefetch(view, targets, draft=draft, playing=True)

    def refresh(self, view: ClientView, force_panels: bool = False, defer_panels: bool = False,
                play: bool = False) -> bool:
        """Send the client its current frame if what it should see changed. True if sent.
        ``defer_panels`` (navigation): the panels follow when the reviewer pauses. ``play``:
        go to the newest frame up to playback's clock that is already rendered, if any."""
        with view.render_lock:
            with view.lock:
                frame, tid, run_id = view.frame, view.track_id, view.run_id
                pos = view.play_pos
                view.seen_change = self._change_count()
            if play:
                yielding = self._yielding(view)
                if yielding and time.monotonic() - view.play_shown_at < 1.0 / YIELD_FPS:
                    return False
                seen = (frame, pos, self._renders)
                if view.play_checked == seen:
                    return False  # nothing new rendered and the clock has not moved
                view.play_checked = seen
                ready = self._ready_play_frame(view, frame, pos)
                if ready is None:
                    return False
                frame, key, ov, lb, lab, diag = ready
                with view.lock:
                    if not view.playing:
                        return False  # stopped meanwhile: the stop shows its own frame
                    skipped = frame > view.frame + 1 and not yielding  # yielding skips on purpose
                    view.frame = frame
                view.play_shown_at = time.monotonic()
                view.play_skipped = skipped_share(view.play_skipped, skipped)
            else:
                key, ov, lb, lab, diag = self._compose(view, frame)
            sent = False
            # A tab in the background that plays is drawn when it is back (as video players do).
            if key != view.shown_key and not (view.page_hidden and view.playing):
                self._send_background(view, self._jpeg(key, ov, lb))
                view.shown_key = key
                view.shown_count += 1
                sent = True
            panel_key = (frame, lab, run_id, tid, self._version(frame))
            if sent or force_panels or panel_key != view.panel_key:
                if defer_panels and not force_panels:
                    now = time.monotonic()
                    with view.lock:
                        view.panels_due = now + PANEL_IDLE_S
                        if view.panels_late is None:
                            view.panels_late = now + PANEL_MAX_STALE_S
                else:
                    with view.lock:
                        view.panels_due = view.panels_late = None
                    view.panel_key = panel_key
                    # The panels' own slider write (the frame shown) must not navigate: its
                    # on_update runs here, under render_lock, and a goto would wait on it.
                    IN_PANEL_UPDATE.view = view
                    try:
                        self._update_panels(view, lab, diag, run_id)
                    finally:
                        IN_PANEL_UPDATE.view = None
        if sent and not play and not view.follow_tracking:
            # Stepping goes forward: have the next frame ready. (Not while following the
            # tracker: the next display is frames away, and the CPU is the tracker's.)
            self._prefetch(view, [frame + 1])
        return sent

    def _prefetch(self, view: ClientView, frames: list[int], draft: bool = False,
                  playing: bool = False) -> None:
        """Render ``frames`` for ``view`` in the background (replacing its earlier request):
        the next step, or playback's next frames, are then cache hits. A step's request is
        served before any tab's playback (the reviewer waits on it; playback skips)."""
        frames = [f for f in frames if 0 <= f < self.n]
        if not frames or self._stop.is_set():
            return
        with self._prefetch_cv:
            self._prefetch_req[id(view)] = (view, frames, draft, playing)
            self._prefetch_cv.notify()

    def _next_prefetch(self) -> tuple[ClientView, int, bool] | None:
        """The next render to do (under ``_prefetch_cv``): steps first, then playback, one
        frame per tab in turn."""
        reqs = self._prefetch_req
        for want_playing in (False, True):
            for k in list(reqs):
                view, frames, draft, playing = reqs[k]
                if playing != want_playing:
                    continue
                del reqs[k]
                if len(frames) > 1:
                    reqs[k] = (view, frames[1:], draft, playing)  # behind the other tabs' turns
                return view, frames[0], draft
        return None

    def _prefetch_loop(self) -> None:
        """The render workers (this thread and PREFETCH_WORKERS - 1 more, joined on stop)."""
        more = [threading.Thread(target=self._prefetch_work, name="review-prefetch", daemon=True)
                for _ in range(PREFETCH_WORKERS - 1)]
        for t in more:
            t.start()
        self._prefetch_work()
        for t in more:
            t.join(timeout=10)

    def _prefetch_work(self) -> None:
        while True:
            with self._prefetch_cv:
                self._prefetch_cv.wait_for(lambda: bool(self._prefetch_req) or self._stop.is_set())
                if self._stop.is_set():
                    return
                job = self._next_prefetch()
            if job is None:
                continue
            view, frame, draft = job
            try:
                key, ov, lb, _lab, _diag = self._compose(view, frame, draft)
                self._jpeg(key, ov, lb)
            except Exception:  # a prefetch is only a guess; the real step reports errors
                pass

    def _send_background(self, view: ClientView, jpg: bytes) -> None:
        if view.client is None or self._stop.is_set():
            return
        # The JPEG is already encoded (and cached for every client at this aspect): send the
        # bytes as they are rather than let viser decode-free re-encode an array.
        viser_compat.send_jpeg(view.client, jpg)
