"""``review PROJECT``: the project's sessions in the review UI, and moving between them.

One review server shows one session at a time. The "Project" folder of every tab lists the
project's sessions (frames, reviewed and proposed frames, review-queue size, the open one
marked) and opens another one in the same server and the same tabs: the open session is
saved, closed and its lock released, then the chosen one is opened and every tab starts on
its first frame, with its reviewer name and window kept.

The open session's line follows its edits (a second after them, at most); the others are
read from disk (read-only) whenever a session is opened.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drotrack_annotate import project as prj
from drotrack_annotate.errors import InputError

#: How often the open session's line is brought up to date after edits (seconds).
REFRESH_S = 1.0
#: A ClientView's fields that belong to the browser tab, not to the session it shows.
_TAB_FIELDS = frozenset({"client", "reviewer", "tab", "aspect", "panel_hidden", "lock", "render_lock"})
#: A ReviewApp's attributes that belong to the server and its connections (or are waited on
#: by callbacks in flight), kept when another session replaces the open one.
_SERVER_ATTRS = frozenset({
    "host", "requested_port", "reviewer_given", "reviewer", "loopback", "token", "_store_token",
    "strict_port", "jpeg_quality", "max_width", "engines", "default_variant", "refusals", "_policy",
    "_tab_of_client", "_views", "_views_lock", "_busy", "_busy_cv", "_stop", "_server", "gui_hooks",
    # The change counter keeps counting across a switch: what is keyed on it (the plot, the
    # queue, the session list's follower) must never take the new session's first edits for
    # changes it has already seen in the old one.
    "_change_seq",
})


def panel_markdown(rows: list[prj.SessionRow], current: str) -> str:
    """The session table: frames, reviewed (and its share), proposed, queue; ▶ the open one."""
    lines = ["| | session | frames | reviewed | proposed | queue |", "|---|---|---|---|---|---|"]
    for r in rows:
        here = r.name == current
        name = f"**{r.name}**" if here else r.name
        if r.tracks is None:  # not ingested (pending, failed): nothing to review yet
            cells = [str(r.frames or "–"), r.status, "–", "–"]
        else:
            pct = f" ({100 * (r.reviewed or 0) / r.frames:.0f} %)" if r.frames else ""
            cells = [str(r.frames), f"{r.reviewed}{pct}", str(r.proposed), str(r.queue)]
        lines.append(f"| {'▶' if here else ''} | {name} | " + " | ".join(cells) + " |")
    done = sum(r.reviewed or 0 for r in rows)
    total = sum(r.frames or 0 for r in rows)
    lines.append(f"\n{len(rows)} sessions · {done} of {total} frames reviewed")
    return "\n".join(lines)


def swap_session(app: Any, session: Any) -> Any:
    """Show ``session`` in the running ``app`` instead of its own (returned, still open).

    The app is stopped but its server kept (no tracking may run), the old session saved
    (nothing lost if that fails: the old one stays), then the app's per-session state is
    replaced by that of a fresh app on ``session`` and every tab's GUI rebuilt on frame 0.
    """
    from drotrack_annotate.ui.app import ClientView, ReviewApp

    job = app.job()
    if job is not None and not job.finished:
        raise InputError("tracking is running: wait for it or cancel it (Esc), then open another session")
    old = app.session
    app.stop(keep_server=True)
    try:
        old.save()
        fresh = ReviewApp(session, host=app.host, port=app.requested_port,
                          reviewer=app.reviewer if app.reviewer_given else None,
                          token=app.token, no_token=app.token is None, strict_port=app.strict_port,
                          jpeg_quality=app.jpeg_quality, max_width=app.max_width,
                          default_variant=app.default_variant)
    except BaseException:
        _resume(app)
        raise
    for k, v in vars(fresh).items():
        if k not in _SERVER_ATTRS:
            setattr(app, k, v)
    with app._ver_lock:
        app._change_seq += 1  # another session is a change
    tracks = app._tracks()
    for view in app.views():
        blank = ClientView(client=view.client, reviewer=view.reviewer)
        with view.lock:
            for f in dataclasses.fields(ClientView):
                if f.name not in _TAB_FIELDS:
                    setattr(view, f.name, getattr(blank, f.name))
            view.track_id = tracks[0] if tracks else None
        if view.client is not None:
            view.client.gui.reset()
            app._build_gui(view)
    _resume(app)
    for view in app.views():
        app.refresh(view, force_panels=True)
    return old


def _resume(app: Any) -> None:
    """Restart what ``stop(keep_server=True)`` stopped (as ``ReviewApp.start`` does)."""
    app._stop.clear()
    app._unsubscribe = app.session.subscribe(app._on_session_change)
    app._ticker = threading.Thread(target=app._tick_loop, name="review-ticker", daemon=True)
    app._ticker.start()
    app._prefetcher = threading.Thread(target=app._prefetch_loop, name="review-prefetch", daemon=True)
    app._prefetcher.start()
    if app._server is not None:
        # A tab that connected while the app was stopped got no GUI: build it now.
        known = {v.client.client_id for v in app.views() if v.client is not None}
        for cid, client in app._server.get_clients().items():
            if cid not in known:
                app._on_connect(client)


@dataclasses.dataclass
class _Handles:
    table: Any
    pick: Any


class ProjectPanel:
    """The session list of ``project`` in every tab of ``app`` (serving one of its sessions).

    ``open_session(path)`` opens a session for editing (``Session.open``); ``on_open(path,
    session)`` is told each time another session is opened (the terminal says so).
    """

    def __init__(self, app: Any, project: Path | str, *, open_session: Callable[[Path], Any] | None = None,
                 on_open: Callable[[Path, Any], None] | None = None) -> None:
        self.app = app
        self.project = Path(project)
        self._open = open_session or _open_for_edit
        self._on_open = on_open
        self.current = Path(app.session.root).name
        self.rows: list[prj.SessionRow] = prj.session_rows(self.project)
        if self.current not in {r.name for r in self.rows}:
            raise InputError(f"{app.session.root}: not a session of the project {self.project}")
        self._handles: dict[int, _Handles] = {}
        self._lock = threading.Lock()  # rows, current, handles
        self._switching = threading.Lock()  # one switch at a time
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.opened = 0  # sessions opened from the panel (tests wait on it)

    # -- lifecycle ------------------------------------------------------------------------------
    def attach(self) -> "ProjectPanel":
        """Add the panel to every tab (before ``app.start()``) and follow the open session."""
        self.app.gui_hooks.append(self._build)
        self._thread = threading.Thread(target=self._follow, name="project-panel", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def markdown(self) -> str:
        with self._lock:
            return panel_markdown(self.rows, self.current)

    # -- the panel ------------------------------------------------------------------------------
    def _build(self, view: Any) -> None:
        gui = view.client.gui
        status = getattr(view.w, "status", None)
        order = getattr(status, "order", None)  # right under the status line
        with gui.add_folder("Project", order=None if order is None else order + 0.5):
            table = gui.add_markdown(self.markdown())
            with self._lock:
                names, current = [r.name for r in self.rows], self.current
            pick = gui.add_dropdown("Session", names, initial_value=current)
            b_next = gui.add_button("Next session to review")
        with self._lock:
            self._handles[int(view.client.client_id)] = _Handles(table, pick)

        @pick.on_update
        def _(_ev: Any) -> None:
            if pick.value != self.current:
                self.request(view, str(pick.value))

        b_next.on_click(lambda _ev: self.app._guard(view, lambda: self.request(view, self.next_name())))

    def next_name(self) -> str:
        """The next session to review after the open one (the queue's order, manifest order)."""
        with self._lock:
            others = [r for r in self.rows if r.name != self.current]
        if not others:
            raise InputError("the project has no other session")
        return prj.next_to_review(others).name

    def request(self, view: Any, name: str) -> None:
        """Open ``name`` on a thread of its own: the switch waits for the callbacks in flight
        (this one among them) to finish."""
        threading.Thread(target=self._switch_reporting, args=(view, name), name="project-switch", daemon=True).start()

    def _switch_reporting(self, view: Any, name: str) -> None:
        try:
            self.switch(name)
        except Exception as e:  # noqa: BLE001 - said on the tab that asked; the open session stays
            self.app._notify(view, "Session not opened", str(e), error=True)
            self._show_current()

    def switch(self, name: str) -> None:
        """Save and close the open session, open ``name`` in its place (in every tab)."""
        if name not in {r.name for r in self.rows}:
            raise InputError(f"no session {name!r} in the project")
        if not self._switching.acquire(blocking=False):
            raise InputError("another session is being opened")
        try:
            if name == self.current:
                return
            path = prj.session_path(self.project, name)
            new = self._open(path)
            old_name = self.current
            with self._lock:
                self.current = name  # the tabs' rebuilt panels mark it
            try:
                old = swap_session(self.app, new)
            except BaseException:
                with self._lock:
                    self.current = old_name
                new.close()
                raise
            old.close()  # saved by the swap already; releases its lock
            rows = prj.session_rows(self.project)
            with self._lock:
                self.rows = rows
            self.opened += 1
            self._show_current()
            who = f"{old_name} saved; {name} opened"
            for v in self.app.views():
                self.app._notify(v, "Session", who)
            if self._on_open is not None:
                self._on_open(path, new)
        finally:
            self._switching.release()

    # -- following the open session ---------------------------------------------------------------
    def _follow(self) -> None:
        seen = -1
        while not self._stop.wait(REFRESH_S):
            if not self._switching.acquire(blocking=False):
                continue  # the switch brings every line up to date itself
            try:
                change = self.app._change_count()
                if change == seen:
                    continue
                seen = change
                s = self.app.session
                with self._lock:
                    i = next(k for k, r in enumerate(self.rows) if r.name == self.current)
                    old = self.rows[i]
                row = prj.session_row(old.name, old.status, s, old.error)
                with self._lock:
                    self.rows[i] = row
                self._show_current(tables_only=True)
            except Exception:  # noqa: BLE001 - a missed refresh is retried on the next edit
                seen = -1
            finally:
                self._switching.release()

    def _show_current(self, tables_only: bool = False) -> None:
        text = self.markdown()
        with self._lock:
            live = {int(v.client.client_id) for v in self.app.views() if v.client is not None}
            for cid in [c for c in self._handles if c not in live]:
                del self._handles[cid]  # a closed tab
            handles = list(self._handles.values())
            current = self.current
        for h in handles:
            with contextlib.suppress(Exception):  # a tab closing meanwhile
                if h.table.content != text:
                    h.table.content = text
                if not tables_only and h.pick.value != current:
                    h.pick.value = current


def _open_for_edit(path: Path) -> Any:
    from drotrack_annotate.session import Session

    return Session.open(path)
