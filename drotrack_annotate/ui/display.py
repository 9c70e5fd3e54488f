"""What a tab sees of the frame: the label, diagnostics and overlay composed into one render
key, the JPEG made once per key (cached for every tab with the same canvas), sent only when
the key changes, the next frame prefetched; and when the panels follow a step.

A part of :class:`~drotrack_annotate.ui.app.ReviewApp`. The drawing and encoding are
:mod:`~drotrack_annotate.ui.render`, the geometry :mod:`~drotrack_annotate.ui.layout`.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState
from drotrack_annotate.ui import viser_compat
from drotrack_annotate.ui.diag import overlay_geometry
from drotrack_annotate.ui.layout import Letterbox, letterbox
from drotrack_annotate.ui.render import Overlay, render_jpeg

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView

# Stepping shows the frame first; the panel (status, slider, box fields, queue, diagnostics,
# plot) follows once the reviewer pauses this long, or at least this often while they keep
# stepping. Each panel update is React work on the page's main thread, which the next
# frame's decode and texture upload wait for (bench_ui.py --breakdown measures it).
PANEL_IDLE_S = 0.25
PANEL_MAX_STALE_S = 0.6


def panels_due(now: float, due: float | None, late: float | None) -> bool:
    """Whether a deferred panel update (due at ``due`` after the last step, at the latest at
    ``late`` after the first) should go out at ``now``."""
    return due is not None and late is not None and (now >= due or now >= late)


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

    def _compose(self, view: ClientView, frame: int) -> tuple[tuple, Overlay, Letterbox, FrameLabel, Any]:
        """What ``view`` should see on ``frame``: the render key and its parts."""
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
        return (frame, ov, lb, win), ov, (win if win.zoom > 1 else lb), lab, diag

    def _jpeg(self, key: tuple, ov: Overlay, lb: Letterbox) -> bytes:
        frame = key[0]
        return self._jpegs.get_or_make(
            key, lambda: render_jpeg(self._frame_bgr(frame), ov, lb, self.jpeg_quality)
        )

    def refresh(self, view: ClientView, force_panels: bool = False, defer_panels: bool = False) -> bool:
        """Send the client its current frame if what it should see changed. True if sent.
        ``defer_panels`` (navigation): the panels follow when the reviewer pauses."""
        with view.render_lock:
            with view.lock:
                frame, tid, run_id = view.frame, view.track_id, view.run_id
                view.seen_change = self._change_count()
            key, ov, lb, lab, diag = self._compose(view, frame)
            sent = False
            if key != view.shown_key:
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
        if sent and not view.follow_tracking:
            # Stepping and playback go forward: have the next frame ready. (Not while following
            # the tracker: the next display is frames away, and the CPU is the tracker's.)
            self._prefetch(view, frame + 1)
        return sent

    def _prefetch(self, view: ClientView, frame: int) -> None:
        """Render the next frame in the background: the next step is then a cache hit."""
        if not 0 <= frame < self.n or self._stop.is_set():
            return
        with self._prefetch_cv:
            self._prefetch_req = (view, frame)
            self._prefetch_cv.notify()

    def _prefetch_loop(self) -> None:
        while True:
            with self._prefetch_cv:
                self._prefetch_cv.wait_for(lambda: self._prefetch_req is not None or self._stop.is_set())
                if self._stop.is_set():
                    return
                assert self._prefetch_req is not None
                view, frame = self._prefetch_req
                self._prefetch_req = None
            try:
                key, ov, lb, _lab, _diag = self._compose(view, frame)
                self._jpeg(key, ov, lb)
            except Exception:  # a prefetch is only a guess; the real step reports errors
                pass

    def _send_background(self, view: ClientView, jpg: bytes) -> None:
        if view.client is None or self._stop.is_set():
            return
        # The JPEG is already encoded (and cached for every client at this aspect): send the
        # bytes as they are rather than let viser decode-free re-encode an array.
        viser_compat.send_jpeg(view.client, jpg)
