"""The viewport of a tab: zoom, pan, follow the box, the panel hidden.

A mixin of :class:`~drotrack_annotate.ui.app.ReviewApp` (it uses its session, views and
refresh). The screen<->image mapping itself is the pure :func:`~drotrack_annotate.ui.layout.view_window`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import FrameLabel

from drotrack_annotate.ui.layout import Letterbox, ViewWindow, view_window

if TYPE_CHECKING:
    from drotrack_annotate.ui.app import ClientView

FOLLOW_ZOOM = 3.0  # F at zoom 1 zooms to this (following the whole frame would show nothing)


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

    def zoom(self, view: ClientView, factor: float) -> None:
        """Zoom by ``factor`` about the middle of the view (0: fit the whole frame)."""
        win = self._current_window(view)
        with view.lock:
            if factor <= 0:
                view.zoom, view.centre = 1.0, None
            else:
                if view.centre is None or view.zoom == 1.0:
                    # From the fitted view: zoom onto the current box if there is one.
                    lab = self._label(view.track_id, view.frame)
                    view.centre = ((lab.box.cx, lab.box.cy) if lab.box is not None
                                   else (self.width / 2, self.height / 2))
                elif win is not None:
                    view.centre = (win.x0 + win.w / 2, win.y0 + win.h / 2)
                view.zoom = min(max(view.zoom * factor, 1.0), 16.0)
        self.refresh(view, force_panels=True)

    def pan(self, view: ClientView, dx: int, dy: int) -> None:
        """Move a zoomed view by a quarter of its size (stops following)."""
        win = self._current_window(view)
        with view.lock:
            if view.zoom == 1.0 or win is None:
                raise InputError("zoom in first (+ or =) to pan")
            cx, cy = win.x0 + win.w / 2, win.y0 + win.h / 2
            view.centre = (cx + dx * win.w / 4, cy + dy * win.h / 4)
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
        with view.lock:
            view.follow = not view.follow
            if view.follow and view.zoom == 1.0:
                view.zoom = FOLLOW_ZOOM
        # Said in the status line ("zoom 3x · follow"), not a toast over the frame being drawn on.
        self.refresh(view, force_panels=True)
