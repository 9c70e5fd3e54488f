"""The review UI: a viser server showing one session to one or more reviewers in their browsers.

Every client gets its own GUI, current frame, letterboxed background and reviewer name; the
session (thread-safe, journalled) is the only shared state. Any edit anywhere reaches every
client through ``Session.subscribe``: the changed frames' versions are bumped and a 30 Hz
ticker re-renders what each client shows if its key changed. The same ticker drives playback
and throttles the display while tracking, so the tracker never waits on the browser.

Security (see :mod:`drotrack_annotate.ui.access`): the server binds loopback by default;
every request's Host, every websocket's Origin and its token are checked before viser sees
it. The token is required by default (also on loopback), kept in the session folder, and
carried in the printed URL inside viser's ``?websocket=`` parameter. viser's share-link
tunnel is disabled both in the UI and on the server.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.params import DEFAULT_PRESET
from drotrack_annotate.ui.access import RefusalLog, is_loopback, validate_token
from drotrack_annotate.ui.controls import COMMANDS, ControlPanel
from drotrack_annotate.ui.display import FrameDisplay
from drotrack_annotate.ui.labelling import LabellingActions
from drotrack_annotate.ui.layout import Letterbox
from drotrack_annotate.ui.player import Player
from drotrack_annotate.ui.render import LruCache
from drotrack_annotate.ui.review_panels import ReviewPanels
from drotrack_annotate.ui.server import ServerLifecycle
from drotrack_annotate.ui.state import (
    ClientView,
    _TabMemory,
    default_reviewer,
    validate_reviewer,
)
from drotrack_annotate.ui.tracking import VARIANTS, TrackingActions, _Job, engine_choices, preset_name
from drotrack_annotate.ui.viewport import ViewportActions


class ReviewApp(ServerLifecycle, ControlPanel, Player, FrameDisplay, ViewportActions, LabellingActions,
                TrackingActions, ReviewPanels):
    """Serve ``session`` in the browser. ``start`` binds the port; ``stop`` releases it.

    The screen's parts are its bases, one module each: the server and its tabs
    (:mod:`.server`), the panel and its keys (:mod:`.controls`), the player and ticker
    (:mod:`.player`), the frame shown (:mod:`.display`), the viewport and drawing
    (:mod:`.viewport`), the labelling actions (:mod:`.labelling`), the tracking job
    (:mod:`.tracking`) and the review panels (:mod:`.review_panels`). This class holds what
    they share: the session, the tabs' views, the change counters and the error guard.

    ``session`` follows the Session contract in docs/ARCHITECTURE.md. ``port`` 0 picks a free
    port; with ``strict_port`` a busy port is an error instead of viser's silent port+1.
    """

    def __init__(
        self,
        session: Any,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        reviewer: str | None = None,
        token: str | None = None,
        no_token: bool = False,
        strict_port: bool = True,
        jpeg_quality: int = 80,
        max_width: int | None = None,
        default_variant: str = DEFAULT_PRESET,
    ) -> None:
        if not 0 <= int(port) <= 65535:
            raise InputError(f"port {port} is outside 0..65535")
        self.session = session
        self.host = host
        self.requested_port = int(port)
        # A reviewer given by the user names every tab; otherwise each tab is its own reviewer
        # (the OS user name and a tag of the tab), so two tabs never share one undo history.
        self.reviewer_given = bool(reviewer)
        self.reviewer = validate_reviewer(reviewer) if reviewer else default_reviewer()
        self.loopback = is_loopback(host)
        if no_token and not self.loopback:
            raise InputError(f"--no-token is only allowed on loopback; {host} needs the access token")
        if no_token and token is not None:
            raise InputError("give either --token or --no-token, not both")
        self._store_token = False  # a new session token is written once the server is up
        if token is not None:
            token = validate_token(token)
        elif not no_token:
            token = self._session_token(session)
        self.token = token
        self.strict_port = strict_port
        self.jpeg_quality = int(jpeg_quality)
        self.max_width = max_width
        self.engines = engine_choices()
        self.default_variant = default_variant if default_variant in self.engines else self.engines[0]
        info = session.info
        self.width, self.height, self.n = int(info.width), int(info.height), len(session)
        self.fps = float(info.fps) if info.fps and info.fps > 0 else 25.0
        self.refusals = RefusalLog()  # requests refused by the access gate (bounded)
        self._policy: Any = None  # the AccessPolicy, once the port is known
        self._tab_of_client: dict[int, str] = {}  # client id -> the tab id its page sent
        self._tabs: dict[str, _TabMemory] = {}  # tab id -> what it showed (reloads resume there)

        self._views: dict[int, ClientView] = {}
        self._views_lock = threading.Lock()
        self._versions: dict[int, int] = {}
        self._global_version = 0
        self._change_seq = 0  # bumped on every session change (the plot's cache key)
        self._ver_lock = threading.Lock()
        self._frames: LruCache[int, np.ndarray] = LruCache(48)
        self._frames_half: LruCache[int, np.ndarray] = LruCache(16)  # playback's draft frames
        self._jpegs: LruCache[tuple, bytes] = LruCache(96)
        #: Seconds one render takes (moving average), full (False) and draft (True): playback
        #: renders ahead by that much and draws drafts when full frames take too long.
        self._render_s: dict[bool, float | None] = {False: None, True: None}
        self._renders = 0  # renders made so far (playback looks for a new frame only after one)
        self._diag_cache: LruCache[tuple, Any] = LruCache(256)
        self._job: _Job | None = None
        # One prefetch worker renders the frames each tab will most likely show next (the next
        # step; playback's next frames); a tab's new request replaces its pending one.
        self._prefetch_cv = threading.Condition()
        self._prefetch_req: dict[int, tuple[ClientView, list[int], bool, bool]] = {}
        self._prefetcher: threading.Thread | None = None
        # Callbacks in progress (viser's pool threads): stop() waits for them, so no thread is
        # inside OpenCV when the interpreter exits.
        self._busy = 0
        self._busy_cv = threading.Condition()
        self._plot_cache: tuple[tuple, tuple[np.ndarray, ...]] | None = None
        self._queue_cache: tuple[tuple, tuple[Any, ...]] | None = None
        self._timeline_cache: tuple[tuple, np.ndarray] | None = None
        self._job_lock = threading.Lock()
        self._stop = threading.Event()
        self._server: viser.ViserServer | None = None
        self._ticker: threading.Thread | None = None
        self._unsubscribe: Callable[[], None] | None = None
        #: Called with each client's view after its GUI is built (review PROJECT's session list).
        self.gui_hooks: list[Callable[[ClientView], None]] = []

    def _build_gui(self, view: ClientView) -> None:
        """One tab's panel, top to bottom: each line builds and wires one group of controls
        (a new panel is a method in its own module and one line here)."""
        self._panel_status(view)
        self._panel_playback(view)
        self._panel_label(view)
        self._panel_review(view)
        self._panel_box(view)
        self._panel_tracker(view)
        self._panel_timeline_and_plot(view)
        self._panel_diagnostics(view)
        self._panel_help(view)
        self._bind_keys(view)
        self._page_channel(view)  # the page script's wheel and visibility (ui/viewport.py)
        for hook in self.gui_hooks:  # e.g. review PROJECT's session list (ui/project_panel.py)
            hook(view)

    def views(self) -> list[ClientView]:
        with self._views_lock:
            return list(self._views.values())

    def view(self, client_id: int) -> ClientView:
        with self._views_lock:
            return self._views[client_id]

    def job(self) -> _Job | None:
        with self._job_lock:
            return self._job

    # -- session changes ---------------------------------------------------------------------
    def _on_session_change(self, track_id: int | None, frames: Any) -> None:
        # Called from whichever thread edited (a pool thread, the tracker thread, another
        # process's journal replay...): only bump versions here; the ticker re-renders.
        with self._ver_lock:
            if frames is None:
                self._global_version += 1
            else:
                for f in frames:
                    self._versions[int(f)] = self._versions.get(int(f), 0) + 1
            self._change_seq += 1

    def _version(self, frame: int) -> tuple[int, int]:
        with self._ver_lock:
            return (self._global_version, self._versions.get(frame, 0))

    def _change_count(self) -> int:
        with self._ver_lock:
            return self._change_seq

    def _tracks(self) -> list[int]:
        return [int(getattr(t, "track_id", t)) for t in self.session.tracks()]

    # -- every action runs through the guard ------------------------------------------------
    def _guard(self, view: ClientView, fn: Callable[[], None]) -> None:
        """Run a UI action; a user-facing error becomes a toast on that client, not a crash."""
        view.last_input = time.monotonic()  # playback elsewhere yields to this tab (display.py)
        with self._working() as live:
            if live:
                self._guard_inner(view, fn)

    def _guard_inner(self, view: ClientView, fn: Callable[[], None]) -> None:
        try:
            fn()
        except (DroTrackError, OSError) as e:
            # Bad input, a locked/read-only session, a full disk: say so on that client; the
            # session is unchanged (edits are journalled before they apply).
            self._notify(view, "Not done", str(e), error=True)
        except Exception as e:  # a bug must not kill the pool thread silently
            self._notify(view, "Error", f"{type(e).__name__}: {e}", error=True)
            raise

    def _notify(self, view: ClientView, title: str, body: str, error: bool = False) -> None:
        if view.client is None:
            return
        with self._views_lock:
            if self._views.get(view.client.client_id) is not view:
                return  # the tab was closed meanwhile
        with contextlib.suppress(Exception):
            view.client.add_notification(title, body, auto_close_seconds=4 if not error else 8,
                                         color="red" if error else None)

    @contextlib.contextmanager
    def _working(self) -> Any:
        """Count a callback in progress; yields False (do nothing) once the app is stopping."""
        with self._busy_cv:
            self._busy += 1
        try:
            yield not self._stop.is_set()
        finally:
            with self._busy_cv:
                self._busy -= 1
                self._busy_cv.notify_all()


__all__ = [
    "COMMANDS",
    "VARIANTS",
    "ClientView",
    "Letterbox",
    "ReviewApp",
    "default_reviewer",
    "engine_choices",
    "is_loopback",
    "preset_name",
    "validate_reviewer",
    "validate_token",
]
