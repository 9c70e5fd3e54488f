"""The viewport of a tab: zoom, pan, follow the box, the panel hidden, and a drag on the frame
turned into a box (drawn, or an existing box's edge or corner moved).

A mixin of :class:`~drotrack_annotate.ui.app.ReviewApp` (it uses its session, views and
refresh). The screen<->image mapping itself is the pure :func:`~drotrack_annotate.ui.layout.view_window`.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import FrameLabel

from drotrack_annotate.ui.layout import (
    Letterbox,
    ViewWindow,
    edit_from_drag,
    letterbox,
    rect_to_box,
    view_window,
    zoom_about,
)

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView

EDIT_TOL_PX = 8  # screen pixels: a drag starting this close to a box corner or edge resizes it
FOLLOW_ZOOM = 3.0  # F at zoom 1 zooms to this (following the whole frame would show nothing)
MAX_ZOOM = 16.0
WHEEL_EPS = 1e-3  # zoom changes smaller than this are the camera echoing our own move
#: The hidden text field of every tab that the page script sends its events through
#: (viser_compat.PAGE_SCRIPT finds it by this label).
PAGE_CHANNEL = "drotrack-page"
#: Wheel pixels (deltaY) per doubling of the zoom: a mouse notch (100 px) zooms 1.15x.
WHEEL_PX_PER_DOUBLING = 500.0
MAX_WHEEL_PX = 4000.0  # one message's wheel travel is clipped to this (a client-sent value)


def parse_page_event(value: object) -> tuple | None:
    """A page-script event, as sent through :data:`PAGE_CHANNEL`: ``("wheel", u, v, dy)``
    (the cursor in 0..1 of the frame, the wheel's deltaY in pixels) or ``("hidden", bool)``;
    None for anything else (a client-sent string: never trusted, never an error shown)."""
    if not isinstance(value, str) or len(value) > 200:
        return None
    parts = value.split()
    try:
        if len(parts) == 5 and parts[0] == "wheel":
            u, v, dy = (float(x) for x in parts[1:4])
            if all(math.isfinite(c) for c in (u, v, dy)) and 0 <= u <= 1 and 0 <= v <= 1:
                return ("wheel", u, v, min(max(dy, -MAX_WHEEL_PX), MAX_WHEEL_PX))
        elif len(parts) == 3 and parts[0] == "hidden" and parts[1] in ("0", "1"):
            return ("hidden", parts[1] == "1")
    except ValueError:
        return None
    return None


def zoom_of_orbit(orbit0: float, distance: float) -> float:
    """The zoom a camera at ``distance`` from its orbit centre means, when ``orbit0`` is the
    distance of the fitted view (zoom 1). viser reports no wheel events, but its camera
    dollies on the wheel and the app sees the camera: the wheel zooms through this."""
    if not (orbit0 > 0 and distance > 0) or not math.isfinite(orbit0 / distance):
        return 1.0
    z = orbit0 / distance
    return 1.0 if z < 1.0 + WHEEL_EPS else min(z, MAX_ZOOM)  # the fitted view is exactly 1


def orbit_for_zoom(orbit0: float, zoom: float) -> float:
    """The camera distance that :func:`zoom_of_orbit` reads as ``zoom``."""
    return orbit0 / min(max(zoom, 1.0), MAX_ZOOM)


class ViewportActions:
    """Zoom, pan, follow and the panel of one tab (a ReviewApp part)."""

    def _window(self, view: ClientView, lb: Letterbox, lab: FrameLabel | None) -> ViewWindow:
        with view.lock:
            zoom, centre, follow = view.zoom, view.centre, view.follow
        if follow and lab is not None and lab.box is not None:
            centre = (lab.box.cx, lab.box.cy)
        return view_window(lb, zoom, centre)

    def _current_window(self, view: ClientView) -> ViewWindow | None:
        key = view.shown_key
        return key[3] if key is not None and len(key) > 3 else None

    def zoom(self, view: ClientView, factor: float, from_wheel: bool = False,
             expect: float | None = None) -> None:
        """Zoom by ``factor`` about the middle of the view (0: fit the whole frame). A key's
        zoom re-bases the wheel on the camera where it is (so the wheel goes on from the new
        zoom), in the same step as it changes the zoom: a camera message in between would read
        the new zoom against the old base, as a wheel back to the old zoom. The wheel's came
        from the camera, read at zoom ``expect``: if a key changed it meanwhile, it is stale."""
        win = self._current_window(view)
        d = 0.0 if from_wheel else self._camera_distance(view)
        with view.lock:
            if from_wheel and expect is not None and view.zoom != expect:
                return  # a key zoomed (and re-based the wheel) since this camera message was read
            if factor <= 0:
                view.zoom, view.centre = 1.0, None
            else:
                if view.centre is None or view.zoom == 1.0:
                    # From the fitted view: zoom onto the current box if there is one.
                    lab = self._label(view.track_id, view.frame)
                    view.centre = ((lab.box.cx, lab.box.cy) if lab.box is not None
                                   else (self.width / 2, self.height / 2))
                elif win is not None and abs(win.zoom - view.zoom) < 1e-9:
                    # About the middle of the picture shown; one for an earlier zoom still on
                    # screen (a second key before its render, under load) says nothing of it.
                    view.centre = (win.x0 + win.w / 2, win.y0 + win.h / 2)
                view.zoom = min(max(view.zoom * factor, 1.0), MAX_ZOOM)
            if d > 0:
                view.orbit0 = d * view.zoom
        if from_wheel:
            self.refresh(view, defer_panels=True)  # a notch is several camera messages
        else:
            self.refresh(view, force_panels=True)

    # -- the mouse wheel, through the camera's orbit distance ---------------------------------
    def _orbit(self, cam: Any) -> float:
        return float(np.linalg.norm(np.asarray(cam.position, float) - np.asarray(cam.look_at, float)))

    def _wheel_setup(self, view: ClientView) -> None:
        """Read the tab's camera distance as its current zoom (1 on a new tab)."""
        self._rebase_wheel(view)

    def _rebase_wheel(self, view: ClientView) -> None:
        """Make the camera's distance, wherever it is now, read as the view's zoom (after a
        key, 0 or F changed the zoom). The server never moves the camera: a move of ours would
        come back as camera messages, and on a loaded machine an echo of an earlier move,
        arriving late, read as the wheel undoing the newer zoom. Only ratios of the camera's
        distance matter, so re-basing is enough for the wheel to go on from any zoom."""
        d = self._camera_distance(view)
        if not d > 0:
            return
        with view.lock:
            view.orbit0 = d * view.zoom

    def _camera_distance(self, view: ClientView) -> float:
        """The tab's camera distance from its orbit centre now (0 when unknown)."""
        cam = view.client.camera if view.client is not None else None
        d = self._orbit(cam) if cam is not None else 0.0
        return d if d > 0 else 0.0

    def _on_camera_zoom(self, view: ClientView, cam: Any) -> None:
        """A camera message: the wheel (a dolly of viser's camera) may have changed the zoom."""
        d = self._orbit(cam)
        with view.lock:
            view.camera_seen = time.monotonic()
            d0, zoom = view.orbit0, view.zoom
            if d0 is None or not d > 0:
                return
            raw = d0 / d
            if raw < 1.0 or raw > MAX_ZOOM:
                # Past the fitted view or MAX_ZOOM: the camera went on, the zoom stops; notches
                # beyond are not banked (the first notch back zooms at once).
                view.orbit0 = d * min(max(raw, 1.0), MAX_ZOOM)
        want = zoom_of_orbit(d0, d)
        if abs(want - zoom) > WHEEL_EPS * zoom:
            self.zoom(view, 0.0 if want == 1.0 else want / zoom, from_wheel=True, expect=zoom)

    def zoom_at(self, view: ClientView, u: float, v: float, factor: float) -> None:
        """Zoom by ``factor`` keeping the image point under screen point ``(u, v)`` of the
        picture on screen where it is (the wheel at the cursor). While following, the view
        stays on the box (only the zoom changes)."""
        win, key = self._current_window(view), view.shown_key
        if win is None or key is None or not isinstance(key[2], Letterbox):
            return
        d = self._camera_distance(view)
        with view.lock:
            z = min(max(view.zoom * factor, 1.0), MAX_ZOOM)
            if z <= 1.0 + WHEEL_EPS:
                view.zoom, view.centre = 1.0, None
            else:
                view.centre = zoom_about(win, u, v, z, key[2].pad_w)
                view.zoom = z
            if d > 0:
                view.orbit0 = d * view.zoom  # the camera fallback goes on from here too (see zoom)
        self.refresh(view, defer_panels=True)

    def _page_channel(self, view: ClientView) -> None:
        """The tab's hidden field for the page script's events (the wheel, its visibility)."""
        h = view.client.gui.add_text(PAGE_CHANNEL, "", visible=False)
        view.w.page = h

        @h.on_update
        def _(_ev: Any) -> None:
            ev = parse_page_event(h.value)
            if ev is None:
                return
            if ev[0] == "wheel":
                _, u, v, dy = ev
                self._guard(view, lambda: self.zoom_at(view, u, v, 2.0 ** (-dy / WHEEL_PX_PER_DOUBLING)))
            else:
                with view.lock:
                    was, view.page_hidden = view.page_hidden, ev[1]
                if was and not ev[1]:
                    self._guard(view, lambda: self.refresh(view, force_panels=True))

    def pan(self, view: ClientView, dx: int, dy: int) -> None:
        """Move a zoomed view by a quarter of its size (stops following)."""
        win = self._current_window(view)
        with view.lock:
            if view.zoom == 1.0 or win is None:
                raise InputError("zoom in first (+ or =) to pan")
            stale = win.zoom / view.zoom  # != 1: the picture shown is one for an earlier zoom
            if abs(stale - 1.0) < 1e-9 or view.centre is None:
                cx, cy = win.x0 + win.w / 2, win.y0 + win.h / 2
            else:
                cx, cy = view.centre
            view.centre = (cx + dx * win.w * stale / 4, cy + dy * win.h * stale / 4)
            view.follow = False
        self.refresh(view, force_panels=True)

    def toggle_panel(self, view: ClientView) -> None:
        """H: minimise this tab's panel (the frame takes the space) or bring it back. The
        canvas resizes, so the next camera message re-letterboxes the frame."""
        with view.lock:
            view.panel_hidden = not view.panel_hidden
            hidden = view.panel_hidden
        if view.client is not None:
            panel = view.client.gui.main_panel
            if hidden:
                panel.minimize()
            else:
                panel.expand()

    def toggle_follow(self, view: ClientView) -> None:
        d = self._camera_distance(view)
        with view.lock:
            view.follow = not view.follow
            if view.follow and view.zoom == 1.0:
                view.zoom = FOLLOW_ZOOM
            if d > 0:
                view.orbit0 = d * view.zoom  # with the zoom, as in zoom()
        # Said in the status line ("zoom 3x · follow"), not a toast over the frame being drawn on.
        self.refresh(view, force_panels=True)

    # -- drawing on the frame -----------------------------------------------------------------
    def _on_rect(self, ev: Any) -> None:
        """A rectangle dragged on a tab's frame (viser's ``SceneRectSelectEvent``)."""
        with self._views_lock:
            view = self._views.get(ev.client_id)
        if view is None:
            return

        def act() -> None:
            with view.lock:
                aspect = view.aspect
            # Map through the picture on screen (its zoom and centre), not a recomputed one.
            shown = self._current_window(view)
            lb = shown if shown is not None else letterbox(self.width, self.height, aspect, self.max_width)
            cam = view.client.camera if view.client is not None else None
            canvas = (int(cam.image_width), int(cam.image_height)) if cam is not None else None
            box = rect_to_box(lb, tuple(ev.screen_min), tuple(ev.screen_max), canvas_px=canvas)
            if box is None:
                return  # a click, or a drag in the letterbox bars: not a box, and no nagging
            job = self.job()
            with view.lock:
                moving = view.playing or (view.follow_tracking and job is not None and not job.finished)
                if moving:
                    # The event comes when the drag ends: the frames went by under it, so the
                    # box belongs to none of them. Hold the frame still for the next drag.
                    view.playing = False
                    view.follow_tracking = False
                frame = view.frame
            if moving:
                if view.w.play is not None and view.w.play.value:
                    view.w.play.value = False
                self.refresh(view, force_panels=True)
                raise InputError(f"the video moved while you drew: stopped on frame {frame}; drag the box again")
            # A drag that starts on the box's corner or edge resizes it (edit in place).
            cur = self._label(view.track_id, frame).box if view.track_id is not None else None
            if cur is not None and canvas is not None and canvas[0] > 0:
                w_img = shown.w if shown is not None else float(lb.pad_w)  # image px across the canvas
                edited = edit_from_drag(cur, box, EDIT_TOL_PX * w_img / canvas[0])
                if edited is not None:
                    box = edited.clipped(self.width, self.height)
            self.draw_box(view, box)

        self._guard(view, act)
