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
import getpass
import io
import logging
import math
import re
import threading
import time
import urllib.parse
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser

from drotrack_annotate.params import DEFAULT_PRESET
from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState
from drotrack_annotate.ui import viser_compat
from drotrack_annotate.ui.access import (
    RefusalLog,
    is_loopback,
    make_gate,
    new_token,
    policy_for,
    read_token,
    store_token,
    tab_id,
    validate_token,
)
from drotrack_annotate.ui.diag import diagnostics_markdown, overlay_geometry
from drotrack_annotate.ui.layout import (
    Letterbox,
    edit_from_drag,
    letterbox,
    rect_to_box,
)
from drotrack_annotate.ui.render import LruCache, Overlay, render_jpeg
from drotrack_annotate.ui.review_panels import ReviewPanels
from drotrack_annotate.ui.labelling import LabellingActions
from drotrack_annotate.ui.tracking import TrackingActions, _Job
from drotrack_annotate.ui.viewport import ViewportActions

log = logging.getLogger(__name__)

#: The DroTrack variants that take the "half size" and "no relative correction" options.
VARIANTS = ("full", "angular", "fcm")


def engine_choices() -> list[str]:
    """The engines the Preset list offers: the presets that can run here (NanoTrack's only when
    its model files are found), default first, without the -hs / -norc spellings (checkboxes)."""
    from drotrack_annotate.tracker.engines import available_presets

    return [p for p in available_presets() if not p.endswith(("-hs", "-norc"))]
MAX_FPS = 120.0
TICK_S = 1 / 60  # ticker period when idle: edits from others, tracking display
PLAY_TICK_S = 1 / 120  # ticker period while a client plays (frame times within 8 ms)
TRACK_DISPLAY_HZ = 5.0  # how often a tracking client's view follows the newest proposal (the browser repaints cost CPU the tracker needs)
_NAME_RE = re.compile(r"^[\w.@+\- ]{1,64}$")

#: (label, hotkey, modifier, help) of every command; the help panel is built from this.
COMMANDS: tuple[tuple[str, str, str | None, str], ...] = (
    ("Next frame", "arrowright", None, "→"),
    ("Previous frame", "arrowleft", None, "←"),
    ("Play / pause", "space", None, "Space"),
    ("First frame", "home", None, "Home"),
    ("Last frame", "end", None, "End"),
    ("Track forward", "T", None, "T"),
    ("Cancel tracking", "escape", None, "Esc"),
    ("Accept frame", "A", None, "A"),
    ("Correct (redraw)", "C", None, "C"),
    ("Re-track from here", "R", None, "R"),
    ("Re-track both ways between keyframes", "B", None, "B"),
    ("Interpolate between keyframes", "I", None, "I"),
    ("Mark absent", "X", None, "X"),
    ("Mark occluded", "O", None, "O"),
    ("Mark present", "P", None, "P"),
    ("Undo", "Z", "cmd/ctrl", "Ctrl+Z"),
    ("Redo", "Y", "cmd/ctrl", "Ctrl+Y"),
    ("Next in review queue", "Q", None, "Q"),
    ("Previous in review queue", "Q", "shift", "Shift+Q"),
    ("Previous keyframe", "pageup", None, "PgUp"),
    ("Next keyframe", "pagedown", None, "PgDn"),
    ("Save", "S", None, "S"),
    # Viewport. viser binds no + - = keys: the page turns them into Alt+Shift+↑/↓.
    ("Zoom in", "arrowup", "alt+shift", "+ or ="),
    ("Zoom out", "arrowdown", "alt+shift", "-"),
    ("Fit the frame", "0", None, "0"),
    ("Hide / show the panel", "H", None, "H"),
    ("Follow the box", "F", None, "F"),
    ("Pan left", "arrowleft", "shift", "Shift+←"),
    ("Pan right", "arrowright", "shift", "Shift+→"),
    ("Pan up", "arrowup", "shift", "Shift+↑"),
    ("Pan down", "arrowdown", "shift", "Shift+↓"),
    # Edit in place: each nudge is an ordinary (undoable) correction.
    ("Nudge box left", "arrowleft", "cmd/ctrl", "Ctrl+← (Ctrl+Shift: 10 px)"),
    ("Nudge box right", "arrowright", "cmd/ctrl", "Ctrl+→"),
    ("Nudge box up", "arrowup", "cmd/ctrl", "Ctrl+↑"),
    ("Nudge box down", "arrowdown", "cmd/ctrl", "Ctrl+↓"),
    ("Nudge box left 10 px", "arrowleft", "cmd/ctrl+shift", "Ctrl+Shift+←"),
    ("Nudge box right 10 px", "arrowright", "cmd/ctrl+shift", "Ctrl+Shift+→"),
    ("Nudge box up 10 px", "arrowup", "cmd/ctrl+shift", "Ctrl+Shift+↑"),
    ("Nudge box down 10 px", "arrowdown", "cmd/ctrl+shift", "Ctrl+Shift+↓"),
)
EDIT_TOL_PX = 8  # screen pixels: a drag starting this close to a box corner or edge resizes it
ZOOM_STEP = 1.5


def default_reviewer() -> str:
    """The OS user name, as a valid reviewer name (``reviewer`` when it cannot be read)."""
    try:
        name = getpass.getuser()
    except Exception:  # no passwd entry in a container, no env vars
        name = "reviewer"
    return name if _NAME_RE.match(name) else "reviewer"


def validate_reviewer(name: object) -> str:
    """A reviewer name as typed by a user: 1-64 letters, digits, spaces and ``.@+-_``."""
    if not isinstance(name, str) or not _NAME_RE.match(name.strip() or "!"):
        raise InputError(
            f"reviewer name {name!r}: use 1-64 letters, digits, spaces or . @ + - _"
        )
    return name.strip()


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


def _int_in(v: object, lo: int, hi: int, what: str) -> int:
    """A client-sent number as an int in [lo, hi], or InputError naming it."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{what} must be a number, got {v!r}")
    i = int(round(v))
    if not lo <= i <= hi:
        raise InputError(f"{what} {i} is outside {lo}..{hi}")
    return i


def _run_id(run: Any) -> str:
    return str(getattr(run, "run_id", run))


@dataclass
class _Widgets:
    """The handles of one client's GUI."""

    status: Any = None
    slider: Any = None
    play: Any = None
    fps: Any = None
    jump: Any = None
    progress: Any = None
    track_info: Any = None
    box: dict[str, Any] = field(default_factory=dict)
    variant: Any = None
    half: Any = None
    norc: Any = None
    show_corners: Any = None
    show_search: Any = None
    show_segment: Any = None
    run: Any = None
    track: Any = None
    reviewer: Any = None
    plot: Any = None
    timeline: Any = None
    diag: Any = None
    queue: Any = None


@dataclass
class ClientView:
    """One browser tab's state. ``lock`` guards the fields; ``render_lock`` orders sends."""

    client: Any  # viser.ClientHandle (None only in tests driving the app without a browser)
    reviewer: str
    tab: str | None = None  # the page's per-tab id (None: a client without the page script)
    frame: int = 0
    track_id: int | None = None
    run_id: str | None = None  # None: the label's own run (newest proposal)
    aspect: float | None = None
    playing: bool = False
    last_play_step: float = 0.0
    follow_tracking: bool = False
    new_object: bool = False  # "New object" pressed: the next box starts a track
    shown_key: tuple | None = None
    shown_count: int = 0  # backgrounds sent (tests and benchmarks read it)
    seen_change: int = -1  # the app's change count at this view's last refresh
    queue_pos: int = -1  # index (worst first) of the queue entry Q went to last
    zoom: float = 1.0  # 1: the whole frame fits the canvas
    centre: tuple[float, float] | None = None  # image point in the middle of a zoomed view
    follow: bool = False  # keep the current box in the middle while stepping, playing, tracking
    panel_hidden: bool = False  # H: the panel minimised to a strip, the frame takes the window
    plot_key: tuple | None = None
    plot_sent: float = 0.0
    panel_key: tuple | None = None
    w: _Widgets = field(default_factory=_Widgets)
    lock: threading.RLock = field(default_factory=threading.RLock)
    render_lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass(frozen=True)
class _TabMemory:
    """What a tab showed when it went away: a reload (same tab id) resumes there."""

    reviewer: str
    frame: int
    track_id: int | None


class ReviewApp(ViewportActions, LabellingActions, TrackingActions, ReviewPanels):
    """Serve ``session`` in the browser. ``start`` binds the port; ``stop`` releases it.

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
        self._jpegs: LruCache[tuple, bytes] = LruCache(96)
        self._diag_cache: LruCache[tuple, Any] = LruCache(256)
        self._job: _Job | None = None
        # One prefetch worker renders the frame a client will most likely ask for next; a new
        # request replaces the pending one.
        self._prefetch_cv = threading.Condition()
        self._prefetch_req: tuple[ClientView, int] | None = None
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

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> "ReviewApp":
        # viser prints its own banner (with a URL lacking the token): swallow it, we print ours.
        viser_compat.quiet_client_errors()
        gate = make_gate(lambda: self._policy, self.refusals)
        with contextlib.redirect_stdout(io.StringIO()):
            server = viser_compat.start_server(self.host, self.requested_port, gate)
        actual = server.get_port()
        if self.requested_port and actual != self.requested_port and self.strict_port:
            with contextlib.redirect_stdout(io.StringIO()):
                server.stop()
            raise InputError(
                f"port {self.requested_port} on {self.host} is already in use "
                f"(choose another with --port, or 0 for any free port)"
            )
        self._server = server
        if self._store_token and self.token is not None:
            try:
                store_token(Path(self.session.root), self.token)
            except BaseException:
                with contextlib.redirect_stdout(io.StringIO()):
                    server.stop()
                self._server = None
                raise
            self._store_token = False
        self._policy = policy_for(self.host, actual, self.token)
        viser_compat.make_sends_thread_safe(server)
        viser_compat.on_handshake(server, self._on_handshake)
        # Never a share link: hide the button AND refuse the request a client can still send.
        server.request_share_url = lambda *a, **k: None  # type: ignore[method-assign]
        server.gui.configure_theme(show_share_button=False, control_width="medium",
                                   dark_mode=True, brand_color=(255, 170, 0))
        # Docked, the panel takes its own column: it never hides part of the frame.
        server.gui.main_panel.dock_right()
        server.scene.set_up_direction("-y")
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.scene.on_rect_select()(self._on_rect)
        self._unsubscribe = self.session.subscribe(self._on_session_change)
        self._ticker = threading.Thread(target=self._tick_loop, name="review-ticker", daemon=True)
        self._ticker.start()
        self._prefetcher = threading.Thread(target=self._prefetch_loop, name="review-prefetch", daemon=True)
        self._prefetcher.start()
        return self

    @property
    def port(self) -> int:
        assert self._server is not None, "start() first"
        return self._server.get_port()

    @property
    def url(self) -> str:
        """The URL to open (with the token inside viser's websocket parameter when needed)."""
        host = self.host
        if host in ("0.0.0.0", "::", ""):
            import socket

            host = socket.gethostname()
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"
        base = f"http://{host}:{self.port}/"
        if self.token is None:
            return base
        ws = f"ws://{host}:{self.port}/?token={self.token}"
        return base + "?websocket=" + urllib.parse.quote(ws, safe="")

    def stop(self, keep_server: bool = False) -> None:
        """Cancel tracking, stop the server, unsubscribe, and join every thread that may be
        inside OpenCV (tracking, ticker, prefetch, callbacks in progress): an interpreter exiting
        under one aborts the process ("terminate called without an active exception") before
        the session is saved. Does not close the session."""
        self._stop.set()
        with self._prefetch_cv:
            self._prefetch_cv.notify_all()
        with self._job_lock:
            job = self._job
        if job is not None:
            job.cancel.set()
            if job.thread is not None:
                job.thread.join(timeout=30)
        if self._ticker is not None:
            self._ticker.join(timeout=10)  # under load a tick (render + encode) can take a while
        if self._prefetcher is not None:
            self._prefetcher.join(timeout=10)
        with self._busy_cv:  # callbacks started before the stop finish; new ones do nothing
            self._busy_cv.wait_for(lambda: self._busy == 0, timeout=20)
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        if self._server is not None and not keep_server:  # kept: another session replaces this one
            with contextlib.redirect_stdout(io.StringIO()):
                self._server.stop()
            self._server = None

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

    # -- per-client GUI ----------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._working() as live:
            if live:
                self._connect(client)

    def _connect(self, client: viser.ClientHandle) -> None:
        tab = self._tab_of_client.pop(int(client.client_id), None)
        mem = self._tabs.get(tab) if tab else None
        view = ClientView(client=client, reviewer=mem.reviewer if mem else self._tab_reviewer(tab), tab=tab)
        if mem is not None:
            # A reload of this tab (or its reconnect after a restart): back where it was.
            view.frame = min(max(mem.frame, 0), self.n - 1)
        view.aspect = float(client.camera.aspect) if client.camera.aspect else None
        tracks = self._tracks()
        view.track_id = mem.track_id if mem is not None and mem.track_id in tracks else (
            tracks[0] if tracks else None)
        # Build the whole GUI before the view is visible to the ticker and the other threads:
        # a half-built view has handles missing.
        self._build_gui(view)
        with self._views_lock:
            self._views[client.client_id] = view

        @client.camera.on_update
        def _(cam: Any) -> None:
            aspect = float(cam.aspect) if cam.aspect else None
            if aspect != view.aspect:
                with view.lock:
                    view.aspect = aspect
                self._guard(view, lambda: self.refresh(view))

        # A resize (the panel docking) may have come while the GUI was being built, before the
        # callback above existed: read the camera again now that any later change reaches it.
        aspect = float(client.camera.aspect) if client.camera.aspect else None
        with view.lock:
            view.aspect = aspect
        self.refresh(view, force_panels=True)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            view = self._views.pop(client.client_id, None)
        if view is not None and view.tab:
            self._remember_tab(view)

    def _remember_tab(self, view: ClientView) -> None:
        with view.lock:
            mem = _TabMemory(view.reviewer, view.frame, view.track_id)
        with self._views_lock:
            self._tabs.pop(view.tab, None)
            self._tabs[view.tab] = mem
            while len(self._tabs) > 512:  # bounded: a client can invent tab ids
                self._tabs.pop(next(iter(self._tabs)))

    def _on_handshake(self, client_id: int, path: str) -> None:
        tab = tab_id(path)
        if tab is not None:
            with self._views_lock:
                self._tab_of_client[client_id] = tab
                while len(self._tab_of_client) > 512:
                    self._tab_of_client.pop(next(iter(self._tab_of_client)))

    def _tab_reviewer(self, tab: str | None) -> str:
        """The reviewer name of a new tab: the user's, or the OS user tagged with the tab
        (stable for the tab's life, also across a restart of the server)."""
        if self.reviewer_given:
            return self.reviewer
        tag = f"{zlib.crc32(tab.encode()) & 0xFFFF:04x}" if tab else new_token()[:4].lower()
        return validate_reviewer(f"{self.reviewer[:59]}-{tag}")

    def _session_token(self, session: Any) -> str:
        """The session's stored token, else a new one (stored by ``start`` once the server is
        up, so a failed start changes no file; not stored for a read-only session, whose tabs
        then need the new URL after a restart)."""
        root = getattr(session, "root", None)
        if root is None:
            return new_token()
        token = read_token(Path(root))
        if token is None:
            token = new_token()
            self._store_token = not getattr(session, "read_only", False)
        return token

    def _tracks(self) -> list[int]:
        return [int(getattr(t, "track_id", t)) for t in self.session.tracks()]

    def _build_gui(self, view: ClientView) -> None:
        client = view.client
        gui = client.gui
        w = view.w
        w.status = gui.add_markdown(self._status_md(view))
        with gui.add_folder("Playback"):
            w.slider = gui.add_slider("Frame", min=0, max=max(0, self.n - 1), step=1, initial_value=0)
            with gui.add_folder("Navigate", expand_by_default=True):
                b_first = gui.add_button("|◀ First")
                b_prev = gui.add_button("◀ Prev")
                b_next = gui.add_button("Next ▶")
                b_last = gui.add_button("Last ▶|")
            w.play = gui.add_checkbox("Play", False)
            w.fps = gui.add_number("Playback fps", round(self.fps, 3), min=1, max=MAX_FPS, step=1)
            w.jump = gui.add_number("Jump to frame", 0, min=0, max=max(0, self.n - 1), step=1)
            b_go = gui.add_button("Go to frame")
        with gui.add_folder("Label"):
            b_track = gui.add_button("Track forward", color="orange")
            b_cancel = gui.add_button("Cancel tracking", color="red")
            w.progress = gui.add_progress_bar(0.0, visible=False)
            w.track_info = gui.add_markdown("")
            b_accept = gui.add_button("Accept frame", color="green")
            b_correct = gui.add_button("Correct (redraw)")
            b_retrack = gui.add_button("Re-track from here")
            b_both = gui.add_button("Re-track both ways between keyframes")
            b_interp = gui.add_button("Interpolate between keyframes")
            b_absent = gui.add_button("Mark absent")
            b_occl = gui.add_button("Mark occluded")
            b_present = gui.add_button("Mark present")
            b_undo = gui.add_button("Undo")
            b_redo = gui.add_button("Redo")
            b_save = gui.add_button("Save")
        with gui.add_folder("Review"):
            b_queue = gui.add_button("Next in review queue")
            b_pqueue = gui.add_button("Previous in review queue")
            b_pkey = gui.add_button("Previous keyframe")
            b_nkey = gui.add_button("Next keyframe")
            w.queue = gui.add_markdown("")
        with gui.add_folder("Box (pixels)", expand_by_default=False):
            for k in ("x", "y", "w", "h"):
                w.box[k] = gui.add_number(k, 0.0, step=0.5)
            b_apply = gui.add_button("Apply box")
        with gui.add_folder("Tracker and view", expand_by_default=False):
            w.variant = gui.add_dropdown("Preset", self.engines, initial_value=self.default_variant)
            w.half = gui.add_checkbox("Half size (faster)", False)
            w.norc = gui.add_checkbox("No relative correction", False)
            w.run = gui.add_dropdown("Show run", self._run_options(), initial_value="latest")
            w.track = gui.add_dropdown("Object", self._track_options(), initial_value=self._track_value(view))
            b_newtrack = gui.add_button("New object (draw its box)")
            # Off by default: the dots cover a small target (toggle to see what the tracker follows).
            w.show_corners = gui.add_checkbox("Show tracked corners", False)
            w.show_search = gui.add_checkbox("Show search area", False)
            w.show_segment = gui.add_checkbox("Show FCM segment", False)
            w.reviewer = gui.add_text("Reviewer", view.reviewer)
        w.timeline = gui.add_image(self._timeline(view.track_id), label="Timeline (click to seek)",
                                   format="png")
        w.plot = gui.add_uplot(
            *self._plot_args(view), title="confidence · keyframes · queue", aspect=2.2,
            scales={"x": {"time": False, "auto": True}, "y": {"auto": False, "range": (0.0, 1.2)}},
        )
        with gui.add_folder("Diagnostics", expand_by_default=False):
            w.diag = gui.add_markdown("")
        with gui.add_folder("Keyboard shortcuts", expand_by_default=False):
            gui.add_markdown(
                "Drag on the frame to draw a box (the first box starts the object; later boxes "
                "correct the current frame).\n\n| key | action |\n|---|---|\n"
                + "\n".join(f"| {k} | {lbl} |" for lbl, _h, _m, k in COMMANDS)
            )

        # -- wiring: every handler validates, calls the session, reports errors as toasts --
        def on(handle: Any, fn: Callable[[], None]) -> None:
            handle.on_click(lambda _ev: self._guard(view, fn))

        on(b_first, lambda: self.goto(view, 0))
        on(b_prev, lambda: self.step(view, -1))
        on(b_next, lambda: self.step(view, +1))
        on(b_last, lambda: self.goto(view, self.n - 1))
        on(b_go, lambda: self.goto(view, _int_in(w.jump.value, 0, self.n - 1, "frame")))
        on(b_track, lambda: self.track_forward(view))
        on(b_cancel, lambda: self.cancel_tracking())
        on(b_accept, lambda: self.accept(view))
        on(b_correct, lambda: self._notify(view, "Correct", "Drag the corrected box on the frame."))
        on(b_retrack, lambda: self.retrack_here(view))
        on(b_both, lambda: self.retrack_between(view))
        on(b_interp, lambda: self.interpolate(view))
        on(b_absent, lambda: self.mark(view, FrameState.ABSENT))
        on(b_occl, lambda: self.mark(view, FrameState.OCCLUDED))
        on(b_present, lambda: self.mark(view, FrameState.PRESENT))
        on(b_undo, lambda: self.undo(view))
        on(b_redo, lambda: self.redo(view))
        on(b_save, lambda: self.save(view))
        on(b_queue, lambda: self.next_in_queue(view))
        on(b_pqueue, lambda: self.next_in_queue(view, -1))
        on(b_pkey, lambda: self.keyframe_step(view, -1))
        on(b_nkey, lambda: self.keyframe_step(view, +1))
        on(b_apply, lambda: self.apply_box_fields(view))
        on(b_newtrack, lambda: self.new_track(view))

        @w.slider.on_update
        def _(_ev: Any) -> None:
            self._guard(view, lambda: self.goto(view, _int_in(w.slider.value, 0, self.n - 1, "frame")))

        @w.play.on_update
        def _(_ev: Any) -> None:
            with view.lock:
                view.playing = bool(w.play.value)
                view.last_play_step = time.monotonic()
            if not view.playing:
                self._guard(view, lambda: self.refresh(view, force_panels=True))

        @w.reviewer.on_update
        def _(_ev: Any) -> None:
            def set_name() -> None:
                try:
                    name = validate_reviewer(w.reviewer.value)
                except InputError:
                    w.reviewer.value = view.reviewer  # put the valid name back
                    raise
                with view.lock:
                    view.reviewer = name
                self.refresh(view, force_panels=True)  # the header names the new reviewer now

            self._guard(view, set_name)

        @w.run.on_update
        def _(_ev: Any) -> None:
            def set_run() -> None:
                value = w.run.value
                if value != "latest" and value not in {_run_id(r) for r in self.session.runs()}:
                    raise InputError(f"unknown run {value!r}")
                with view.lock:
                    view.run_id = None if value == "latest" else value
                self.refresh(view, force_panels=True)

            self._guard(view, set_run)

        @w.track.on_update
        def _(_ev: Any) -> None:
            def set_track() -> None:
                value = w.track.value
                tid = None if value == "none" else _int_in(_parse_track(value), 0, 10**9, "object")
                if tid is not None and tid not in self._tracks():
                    raise InputError(f"unknown object {value!r}")
                with view.lock:
                    view.track_id = tid
                self.refresh(view, force_panels=True)

            self._guard(view, set_track)

        for cb in (w.show_corners, w.show_search, w.show_segment):
            cb.on_update(lambda _ev: self._guard(view, lambda: self.refresh(view)))

        actions: dict[str, Callable[[], None]] = {
            "Next frame": lambda: self.step(view, +1),
            "Previous frame": lambda: self.step(view, -1),
            "Play / pause": lambda: setattr(w.play, "value", not w.play.value),
            "First frame": lambda: self.goto(view, 0),
            "Last frame": lambda: self.goto(view, self.n - 1),
            "Track forward": lambda: self.track_forward(view),
            "Cancel tracking": self.cancel_tracking,
            "Accept frame": lambda: self.accept(view),
            "Correct (redraw)": lambda: self._notify(view, "Correct", "Drag the corrected box on the frame."),
            "Re-track from here": lambda: self.retrack_here(view),
            "Re-track both ways between keyframes": lambda: self.retrack_between(view),
            "Interpolate between keyframes": lambda: self.interpolate(view),
            "Mark absent": lambda: self.mark(view, FrameState.ABSENT),
            "Mark occluded": lambda: self.mark(view, FrameState.OCCLUDED),
            "Mark present": lambda: self.mark(view, FrameState.PRESENT),
            "Undo": lambda: self.undo(view),
            "Redo": lambda: self.redo(view),
            "Next in review queue": lambda: self.next_in_queue(view),
            "Previous in review queue": lambda: self.next_in_queue(view, -1),
            "Previous keyframe": lambda: self.keyframe_step(view, -1),
            "Next keyframe": lambda: self.keyframe_step(view, +1),
            "Save": lambda: self.save(view),
            "Zoom in": lambda: self.zoom(view, ZOOM_STEP),
            "Zoom out": lambda: self.zoom(view, 1 / ZOOM_STEP),
            "Fit the frame": lambda: self.zoom(view, 0.0),
            "Hide / show the panel": lambda: self.toggle_panel(view),
            "Follow the box": lambda: self.toggle_follow(view),
            "Pan left": lambda: self.pan(view, -1, 0),
            "Pan right": lambda: self.pan(view, +1, 0),
            "Pan up": lambda: self.pan(view, 0, -1),
            "Pan down": lambda: self.pan(view, 0, +1),
            "Nudge box left": lambda: self.nudge(view, -1, 0),
            "Nudge box right": lambda: self.nudge(view, +1, 0),
            "Nudge box up": lambda: self.nudge(view, 0, -1),
            "Nudge box down": lambda: self.nudge(view, 0, +1),
            "Nudge box left 10 px": lambda: self.nudge(view, -10, 0),
            "Nudge box right 10 px": lambda: self.nudge(view, +10, 0),
            "Nudge box up 10 px": lambda: self.nudge(view, 0, -10),
            "Nudge box down 10 px": lambda: self.nudge(view, 0, +10),
        }
        for label, hotkey, modifier, _k in COMMANDS:
            cmd = gui.add_command(label, hotkey=hotkey, modifier=modifier)  # type: ignore[arg-type]
            fn = actions[label]
            cmd.on_trigger(lambda _ev, fn=fn: self._guard(view, fn))
        for hook in self.gui_hooks:
            hook(view)

    def _guard(self, view: ClientView, fn: Callable[[], None]) -> None:
        """Run a UI action; a user-facing error becomes a toast on that client, not a crash."""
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

    # -- actions (called from callbacks, hotkeys, or tests) ----------------------------------
    def goto(self, view: ClientView, frame: int) -> None:
        frame = _int_in(frame, 0, self.n - 1, "frame")
        with view.lock:
            if frame != view.frame:
                # The reviewer moved away: stop dragging their view along with the tracker.
                view.follow_tracking = False
            view.frame = frame
        if view.w.slider is not None and view.w.slider.value != frame:
            view.w.slider.value = frame  # its on_update sees the same frame: no loop
        self.refresh(view)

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

    # -- rendering ---------------------------------------------------------------------------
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
        # Never send more pixels than the canvas shows: the browser would only scale them
        # down, after we paid to encode and send them.
        cam = getattr(view.client, "camera", None)
        canvas_w = int(getattr(cam, "image_width", 0) or 0)
        caps = [c for c in (self.max_width, canvas_w) if c]
        cap = min(caps) if caps else None
        lb = letterbox(self.width, self.height, aspect, cap)
        win = self._window(view, lb, lab)
        return (frame, ov, lb, win), ov, (win if win.zoom > 1 else lb), lab, diag

    # -- viewport ----------------------------------------------------------------------------

    def _jpeg(self, key: tuple, ov: Overlay, lb: Letterbox) -> bytes:
        frame = key[0]
        return self._jpegs.get_or_make(
            key, lambda: render_jpeg(self._frame_bgr(frame), ov, lb, self.jpeg_quality)
        )

    def refresh(self, view: ClientView, force_panels: bool = False) -> bool:
        """Send the client its current frame if what it should see changed. True if sent."""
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
                view.panel_key = panel_key
                self._update_panels(view, lab, diag, run_id)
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

    def _send_background(self, view: ClientView, jpg: bytes) -> None:
        if view.client is None or self._stop.is_set():
            return
        # The JPEG is already encoded (and cached for every client at this aspect): send the
        # bytes as they are rather than let viser decode-free re-encode an array.
        viser_compat.send_jpeg(view.client, jpg)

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
        if w.jump is not None and w.jump.value != view.frame:
            w.jump.value = view.frame

    # -- plot --------------------------------------------------------------------------------

    def _run_options(self) -> tuple[str, ...]:
        with contextlib.suppress(Exception):
            return ("latest",) + tuple(_run_id(r) for r in self.session.runs())
        return ("latest",)

    def _track_options(self) -> tuple[str, ...]:
        return ("none",) + tuple(f"object {t}" for t in self._tracks())

    def _track_value(self, view: ClientView) -> str:
        return "none" if view.track_id is None else f"object {view.track_id}"

    def _refresh_track_options(self) -> None:
        opts = self._track_options()
        tracks = self._tracks()
        for v in self.views():
            with v.lock:
                if v.track_id is None and not v.new_object and tracks:
                    # Another reviewer started the first object: show it here too.
                    v.track_id = tracks[0]
            if v.w.track is not None and tuple(v.w.track.options) != opts:
                v.w.track.options = opts
                want = self._track_value(v)
                if v.w.track.value != want:
                    v.w.track.value = want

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
            if now - view.last_play_step >= 1.0 / fps:
                # Catch up by whole frames when late, so playback keeps the video's speed.
                n_steps = max(1, int((now - view.last_play_step) * fps))
                view.last_play_step += n_steps / fps
                if now - view.last_play_step > 0.5:
                    view.last_play_step = now
                nxt = view.frame + n_steps
                if nxt >= self.n:
                    nxt = self.n - 1
                    with view.lock:
                        view.playing = False
                self.goto(view, nxt)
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
        if view.seen_change != self._change_count():
            self.refresh(view)  # someone (another reviewer, a run ending) changed the session
            if not view.playing:
                self._show_queue(view)  # the queue changed with it
        self._refresh_plot(view, now)

    # -- drawing -----------------------------------------------------------------------------
    def _on_rect(self, ev: viser.SceneRectSelectEvent) -> None:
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


def _parse_track(value: str) -> int:
    m = re.fullmatch(r"object (\d{1,9})", value or "")
    if not m:
        raise InputError(f"unknown object {value!r}")
    return int(m.group(1))


__all__ = [
    "COMMANDS",
    "ClientView",
    "Letterbox",
    "ReviewApp",
    "default_reviewer",
    "is_loopback",
    "preset_name",
    "validate_reviewer",
    "validate_token",
]
