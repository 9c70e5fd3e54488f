"""The review panels: the status line and the fields that follow the frame, the queue that
leads (Q / Shift+Q), the confidence plot, the timeline.

A mixin of :class:`~drotrack_annotate.ui.app.ReviewApp`; the strip itself is the pure
:func:`~drotrack_annotate.ui.timeline.timeline_strip`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.types import BoxSource, FrameLabel, FrameState
from drotrack_annotate.ui.diag import diagnostics_markdown
from drotrack_annotate.ui.timeline import timeline_strip

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView

QUEUE_N = 500  # queue entries the UI walks (worst first); the plot marks them too
PLOT_HZ = 1.0  # how often the whole-video plot is re-sent while things change
OFF = -1.0  # plot value for "no point": below the plot's fixed y range [0, 1.2]


class ReviewPanels:
    """The status, fields, queue, plot and timeline of one tab (a ReviewApp part)."""

    def _status_md(self, view: ClientView, lab: FrameLabel | None = None) -> str:
        with view.lock:
            frame, tid, who = view.frame, view.track_id, view.reviewer
        obj = "no object yet — drag a box on the frame" if tid is None else f"object {tid}"
        line = f"**Frame {frame}** (0–{self.n - 1}) · {obj} · reviewer `{who}`"
        if view.zoom > 1.0:
            line += f" · zoom {view.zoom:g}x" + (" · follow" if view.follow else "")
        if lab is not None and tid is not None:
            src = lab.source.value
            conf = f" · confidence {lab.confidence:.2f}" if lab.confidence is not None else ""
            by = f" by `{lab.reviewer}`" if lab.reviewer and lab.source.is_reviewed else ""
            line += f"\n\n{src}{by} · {lab.state.value}{conf}"
        return line

    def _update_panels(self, view: ClientView, lab: FrameLabel, diag: Any, run_id: str | None) -> None:
        w = view.w
        if w.status is None:
            return
        w.status.content = self._status_md(view, lab)
        if w.slider is not None and w.slider.value != view.frame:
            w.slider.value = view.frame  # its on_update sees the frame shown: nothing to do
        if view.playing:
            # Playback: only the status line per frame; the fields and the diagnostics table
            # are a dozen messages the browser would redraw 30 times a second for nothing.
            view.panel_key = None  # so they are brought up to date when playback stops
            return
        # The fields show this frame's box; on a frame without one they are zero (they never
        # show another frame's box; type a box there and Apply to draw it).
        values = lab.box.as_tuple() if lab.box is not None else (0.0, 0.0, 0.0, 0.0)
        for k, v in zip(("x", "y", "w", "h"), values):
            if k in w.box:  # absent while _build_gui is still adding a new client's widgets
                w.box[k].value = round(float(v), 2)
        if w.diag is not None:
            w.diag.content = diagnostics_markdown(diag, run_id or lab.run_id)
        self._show_queue(view)
        self._show_jump(view)

    def _show_jump(self, view: ClientView) -> None:
        """"Jump to frame" shows the current frame, written once per frame change: a later
        (deferred) panel update must not overwrite a number the reviewer is typing."""
        w = view.w
        if w.jump is not None and view.jump_frame != view.frame:
            view.jump_frame = view.frame
            if w.jump.value != view.frame:
                w.jump.value = view.frame

    def _queue(self, tid: int | None) -> tuple[Any, ...]:
        """The track's review queue, worst first, as the session ranks it; cached until the
        session changes (every edit and run refreshes it)."""
        if tid is None:
            return ()
        key = (tid, self._change_count())
        cached = self._queue_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        try:
            items = tuple(self.session.queue(tid, n=QUEUE_N))
        except DroTrackError:
            items = ()
        self._queue_cache = (key, items)
        return items

    def next_in_queue(self, view: ClientView, direction: int = +1) -> None:
        """Q: the next entry by score (worst first); Shift+Q: the previous one. The position is
        kept per tab: after fixing a frame (it leaves the queue) Q goes to the entry after it."""
        tid = self._require_track(view)
        items = self._queue(tid)
        if not items:
            raise InputError("the review queue is empty")
        with view.lock:
            cur, pos = view.frame, view.queue_pos
        on_entry = 0 <= pos < len(items) and int(items[pos].frame) == cur
        if direction > 0:
            nxt = pos + 1 if on_entry else max(pos, 0)
            if nxt >= len(items):
                self._notify(view, "Queue", f"end of the queue ({len(items)} entries): back to the worst")
                nxt = 0
        else:
            nxt = (pos - 1 if on_entry else pos) if pos >= 0 else -1
            if nxt < 0:
                raise InputError("already at the worst entry of the queue")
            nxt = min(nxt, len(items) - 1)
        with view.lock:
            view.queue_pos = nxt
        self.goto(view, int(items[nxt].frame))
        self._show_queue(view)

    def _queue_md(self, view: ClientView) -> str:
        with view.lock:
            tid, cur, pos = view.track_id, view.frame, view.queue_pos
        items = self._queue(tid)
        if not items:
            return "**Queue** empty"
        here = next((i for i, q in enumerate(items) if int(q.frame) == cur), None)
        if here is None:
            return f"**Queue** {len(items)} entries, worst first (Q / Shift+Q)"
        q = items[here]
        why = ", ".join(getattr(q, "reasons", ()) or ()) or "low confidence"
        return f"**Queue** {here + 1} / {len(items)} · frame {q.frame} · score {float(q.score):.2f} — {why}"

    def _show_queue(self, view: ClientView) -> None:
        if view.w.queue is not None:
            md = self._queue_md(view)
            if view.w.queue.content != md:
                view.w.queue.content = md

    def _plot_args(self, view: ClientView) -> tuple[tuple[np.ndarray, ...], tuple[dict, ...]]:
        """uPlot data over the whole video: confidence, corrected/accepted keyframes, queue,
        and the client's current frame. "No point" is OFF, below the fixed y range: viser
        sends typed arrays (no nulls) and uPlot cannot scale or draw NaN."""
        with view.lock:
            tid, frame = view.track_id, view.frame
        x, conf, corrected, accepted, absent, queued = self._plot_base(tid)
        current = np.full(self.n, OFF)
        # At the frame's real confidence (1 for a reviewed box); a frame without one sits on
        # the axis rather than pretending to be certain.
        current[frame] = conf[frame] if conf[frame] > OFF else 0.0
        pts = lambda c, s=6: {"show": True, "size": s, "fill": c, "stroke": c}  # noqa: E731
        series = (
            {"label": "frame"},
            {"label": "confidence", "stroke": "#ffaa00", "width": 1.5, "spanGaps": False},
            {"label": "corrected", "stroke": "#ff00ff", "width": 0, "points": pts("#ff00ff")},
            {"label": "accepted", "stroke": "#00dd00", "width": 0, "points": pts("#00dd00")},
            {"label": "absent", "stroke": "#888888", "width": 0, "points": pts("#888888", 4)},
            {"label": "queue", "stroke": "#ff3333", "width": 0, "points": pts("#ff3333")},
            {"label": "current", "stroke": "#ffffff", "width": 0, "points": pts("#ffffff", 9)},
        )
        return (x, conf, corrected, accepted, absent, queued, current), series

    def _plot_base(self, tid: int | None) -> tuple[np.ndarray, ...]:
        """The per-frame series of a track, cached until the session changes (the queue
        reads the runs' diagnostics: too slow to redo on every step)."""
        key = (tid, self._change_count())
        cached = self._plot_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        n = self.n
        x = np.arange(n, dtype=np.float64)
        conf = np.full(n, OFF)
        corrected = np.full(n, OFF)
        accepted = np.full(n, OFF)
        absent = np.full(n, OFF)
        queued = np.full(n, OFF)
        if tid is not None:
            for lab in self.session.labels(tid):
                f = int(lab.frame)
                if lab.confidence is not None and lab.source is BoxSource.PROPOSAL:
                    conf[f] = float(lab.confidence)
                elif lab.source.is_reviewed and lab.box is not None:
                    conf[f] = 1.0  # a reviewer vouches for it
                if lab.source is BoxSource.CORRECTED:
                    corrected[f] = 1.0
                elif lab.source is BoxSource.ACCEPTED:
                    accepted[f] = 1.0
                if lab.state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
                    absent[f] = 0.0
            for q in self._queue(tid):
                queued[int(q.frame)] = 0.05
        base = (x, conf, corrected, accepted, absent, queued)
        self._plot_cache = (key, base)
        return base

    def _timeline(self, tid: int | None) -> np.ndarray:
        """The track's timeline strip (cached until the session changes)."""
        key = (tid, self._change_count())
        cached = self._timeline_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        labels = self.session.labels(tid) if tid is not None else []
        img = timeline_strip(labels, self.n, (int(q.frame) for q in self._queue(tid)))
        self._timeline_cache = (key, img)
        return img

    def _refresh_plot(self, view: ClientView, now: float) -> None:
        if view.w.plot is None or view.panels_due is not None:
            return  # none while the reviewer steps: it follows with the other panels
        key = (view.frame, view.track_id, self._change_count())
        if key == view.plot_key or now - view.plot_sent < 1.0 / PLOT_HZ:
            return
        data, _series = self._plot_args(view)
        view.w.plot.data = data
        if view.w.timeline is not None and (view.plot_key is None or view.plot_key[1:] != key[1:]):
            view.w.timeline.image = self._timeline(view.track_id)  # it changes with the session only
        view.plot_key, view.plot_sent = key, now
