"""``review PROJECT``: the session list in the UI, and moving between sessions in one server.

A two-session project (synthetic sessions of different frame sizes) served the way the
command serves it; a real headless Chromium labels in A, opens B from the panel, labels
there, opens A again; both sessions' edits are checked on disk, the locks released, and the
list checked to follow the edits.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from drotrack_annotate import project as prj
from drotrack_annotate.session import Session
from drotrack_annotate.types import BoxSource
from drotrack_annotate.ui.app import ReviewApp
from drotrack_annotate.ui.project_panel import ProjectPanel, panel_markdown, swap_session
from uikit import UI_WAIT_MS, FakeClient, make_ui_session, token_of, token_query, wait_for

CHROMIUM = Path("/usr/bin/chromium")


def make_project(root: Path) -> dict[str, object]:
    """Sessions A (640x360, 30 frames) and B (480x360, 20 frames) and their manifest."""
    seqs = {"A": make_ui_session(prj.session_path(root, "A"), n=30, width=640, height=360, seed=3),
            "B": make_ui_session(prj.session_path(root, "B"), n=20, width=480, height=360, seed=5)}
    entries = tuple(prj.Entry(k, f"synthetic {k}", "frames", len(s.boxes), False, prj.INGESTED) for k, s in seqs.items())
    prj.write_manifest(root, prj.Manifest("p", "synthetic", "2026-12-15T00:00:00Z", entries))
    return seqs


def on_disk(root: Path) -> Session:
    return Session.open(root, read_only=True, autosave_s=None)


def test_panel_markdown_marks_the_open_session_and_counts() -> None:
    rows = [prj.SessionRow("A", "ingested", 30, 1, 29, 3, 4), prj.SessionRow("B", "pending", None)]
    md = panel_markdown(rows, "A")
    assert "| ▶ | **A** | 30 | 3 (10 %) | 29 | 4 |" in md
    assert "|  | B | – | pending | – | – |" in md
    assert md.endswith("2 sessions · 3 of 30 frames reviewed")


def test_switching_keeps_edits_and_releases_the_lock(tmp_path: Path) -> None:
    """Without a browser: a scripted client, switching both ways, refusing what must be refused."""
    root = tmp_path / "p"
    seqs = make_project(root)
    s = Session.open(prj.session_path(root, "A"), autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="erin")
    panel = ProjectPanel(app, root).attach()
    app.start()
    client = None
    try:
        client = FakeClient(app.port, query=token_query(app))
        view = wait_for(lambda: next(iter(app.views()), None), what="the client")
        app.draw_box(view, seqs["A"].boxes[0])
        tid = s.tracks()[0].track_id
        # A second writer on B: the switch is refused and A stays open, unchanged.
        blocker = Session.open(prj.session_path(root, "B"), autosave_s=None)
        with pytest.raises(Exception, match="(?i)lock|open"):
            panel.switch("B")
        assert app.session is s and panel.current == "A"
        blocker.close()
        with pytest.raises(Exception, match="no session 'C'"):
            panel.switch("C")
        view.frame = 12
        panel.switch("B")
        assert panel.current == "B" and Path(app.session.root).name == "B"
        assert (app.width, app.height, app.n) == (480, 360, 20)
        assert view.frame == 0 and view.track_id is None and view.reviewer == "erin"
        # A was saved and closed: another process can lock it now, and finds the box.
        with Session.open(prj.session_path(root, "A"), autosave_s=None) as a:
            assert a.label(tid, 0).source is BoxSource.CORRECTED
        b = app.session
        app.draw_box(view, seqs["B"].boxes[0])
        panel.switch("A")
        assert b._closed and Path(app.session.root).name == "A" and app.session.tracks()
        assert view.track_id == tid
    finally:
        if client is not None:
            client.close()
        app.stop()
        panel.close()
        app.session.close()
    with on_disk(prj.session_path(root, "B")) as b:
        assert b.label(b.tracks()[0].track_id, 0).box.as_tuple() == pytest.approx(seqs["B"].boxes[0].as_tuple(), abs=1e-3)


def test_switch_refused_while_tracking(tmp_path: Path) -> None:
    root = tmp_path / "p"
    make_project(root)
    s = Session.open(prj.session_path(root, "A"), autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="erin")
    try:
        class Running:
            finished = False

        app._job = Running()  # the state a running tracker leaves (swap_session reads only this)
        with pytest.raises(Exception, match="tracking is running"):
            swap_session(app, None)
        assert app.session is s
    finally:
        s.close()


def test_review_project_command_serves_the_next_session_and_saves(tmp_path: Path) -> None:
    """The command as a user runs it: the listing, the project's own token, Ctrl-C saves."""
    from test_ui_cli import start

    root = tmp_path / "p"
    make_project(root)
    p, url, lines = start("review", str(root), "--port", "0", "--reviewer", "fay")
    try:
        assert any(ln.startswith(">   1. A: 0/30 reviewed, queue 0") for ln in lines), lines
        assert any("sessions/A (30 frames) as fay" in ln for ln in lines), lines
        # One token for the project (kept in it, 0600): the URL outlives switches and restarts.
        assert token_of(url) == (root / ".review-token").read_text().strip()
        assert (root / ".review-token").stat().st_mode & 0o777 == 0o600
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0 and "Traceback" not in err, err
    assert f"Saved {prj.session_path(root, 'A')}" in out
    Session.open(prj.session_path(root, "A")).close()  # the lock is released


# -- a real browser ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip("needs /usr/bin/chromium")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                              args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        yield b
        b.close()


@pytest.mark.browser
def test_review_project_moves_between_sessions_in_the_browser(browser, tmp_path: Path) -> None:
    from test_ui_browser import drag_box, open_page

    root = tmp_path / "p"
    seqs = make_project(root)
    s = Session.open(prj.session_path(root, "A"), autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="dana")
    panel = ProjectPanel(app, root).attach()
    app.start()
    page = None
    try:
        page, view, canvas = open_page(browser, app, [])
        page.get_by_text("2 sessions · 0 of 50 frames reviewed").wait_for(timeout=UI_WAIT_MS)

        # Label in A: the object's box on frame 0 (a reviewed keyframe); the list follows.
        drag_box(page, app, canvas, seqs["A"].boxes[0])
        wait_for(lambda: s.tracks(), what="the box in A")
        page.get_by_text("2 sessions · 1 of 50 frames reviewed").wait_for(timeout=UI_WAIT_MS)
        tid_a = s.tracks()[0].track_id

        def choose(name: str) -> None:
            opened = panel.opened
            page.get_by_role("combobox", name="Session").click()
            page.get_by_role("option", name=name, exact=True).click()
            wait_for(lambda: panel.opened == opened + 1 and Path(app.session.root).name == name,
                     timeout=60, what=f"session {name} opened")
            # The tab shows the new session's frame 0 (the canvas keeps its size).
            wait_for(lambda: view.shown_key is not None and view.shown_key[2].image_w == app.width,
                     what=f"{name}'s frame on screen")

        # Switch to B: A is saved and its lock released; label B.
        choose("B")
        with Session.open(prj.session_path(root, "A"), autosave_s=None) as a:  # the lock is free
            assert a.label(tid_a, 0).source is BoxSource.CORRECTED
        page.locator("td strong").get_by_text("B", exact=True).wait_for(timeout=UI_WAIT_MS)  # marked open
        drag_box(page, app, canvas, seqs["B"].boxes[0])
        wait_for(lambda: app.session.tracks(), what="the box in B")
        page.get_by_text("2 sessions · 2 of 50 frames reviewed").wait_for(timeout=UI_WAIT_MS)
        tid_b = app.session.tracks()[0].track_id

        # And back to A: its box is there in the UI's session; B's is on disk.
        choose("A")
        assert app.session.label(tid_a, 0).source is BoxSource.CORRECTED and view.track_id == tid_a
        with Session.open(prj.session_path(root, "B"), autosave_s=None) as b:
            lab = b.label(tid_b, 0)
            assert lab.source is BoxSource.CORRECTED and lab.reviewer == "dana"
            assert lab.box.as_tuple() == pytest.approx(seqs["B"].boxes[0].as_tuple(), abs=1.5)
    finally:
        if page is not None:
            page.close()
        app.stop()
        panel.close()
        app.session.close()
    with on_disk(prj.session_path(root, "A")) as a:
        lab = a.label(tid_a, 0)
        assert lab.source is BoxSource.CORRECTED and lab.reviewer == "dana"
        assert lab.box.as_tuple() == pytest.approx(seqs["A"].boxes[0].as_tuple(), abs=1.5)
