"""The server's life and its tabs: start (the access gate, viser's settings), the URL with the
token, stop (joining every thread that may be inside OpenCV), and each tab's connect,
reconnect (a reload resumes where the tab was, as the same reviewer) and disconnect.

A part of :class:`~drotrack_annotate.ui.app.ReviewApp` (it uses its session, views, ticker,
prefetcher and the panel builder ``_build_gui``).
"""

from __future__ import annotations

import contextlib
import io
import threading
import urllib.parse
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from drotrack_annotate.errors import InputError
from drotrack_annotate.ui import viser_compat
from drotrack_annotate.ui.access import (
    make_gate,
    new_token,
    policy_for,
    read_token,
    store_token,
    tab_id,
)
from drotrack_annotate.ui.state import ClientView, _TabMemory, validate_reviewer

if TYPE_CHECKING:
    from drotrack_annotate.ui.app import ReviewApp


class ServerLifecycle:
    """Start, stop, the URL, and the tabs coming and going (a ReviewApp part)."""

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

    # -- tabs ----------------------------------------------------------------------------------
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
        self._wheel_setup(view)
        with self._views_lock:
            self._views[client.client_id] = view

        @client.camera.on_update
        def _(cam: Any) -> None:
            aspect = float(cam.aspect) if cam.aspect else None
            if aspect != view.aspect:
                with view.lock:
                    view.aspect = aspect
                self._guard(view, lambda: self.refresh(view))
            self._guard(view, lambda: self._on_camera_zoom(view, cam))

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
