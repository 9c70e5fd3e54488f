"""The review app on a real viser server (port 0) and a real Session, driven from Python and
through a scripted websocket client (callbacks run on viser's thread pool as for a browser)."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameState
from drotrack_annotate.ui.app import (
    ReviewApp,
    is_loopback,
    preset_name,
    validate_reviewer,
    validate_token,
)
from drotrack_annotate.ui.diag import diagnostics_markdown, overlay_geometry
from drotrack_annotate.ui.layout import image_to_screen, letterbox
from uikit import JOB_WAIT_S, UI_WAIT_S, FakeClient, make_ui_session, token_query, wait_for


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ui") / "base.session"
    seq = make_ui_session(root, n=40)
    return root, seq


@pytest.fixture()
def session(seq_dir, tmp_path):
    import shutil

    root = tmp_path / "s.session"
    shutil.copytree(seq_dir[0], root)
    s = Session.open(root, autosave_s=None)
    yield s
    s.close()


@pytest.fixture()
def app(session):
    a = ReviewApp(session, port=0, reviewer="alice").start()
    yield a
    a.stop()


def browser_screen(lb, x, y, w=1280, h=720):
    """Where a browser reports a pointer over image pixel edge (x, y): viser's (px + 0.5) / W."""
    u, v = image_to_screen(lb, x, y)
    return ((u * w + 0.5) / w, (v * h + 0.5) / h)


def drag(client: FakeClient, app: ReviewApp, box: Box) -> None:
    lb = letterbox(app.width, app.height, client.width / client.height)
    client.rect(browser_screen(lb, box.x, box.y, client.width, client.height),
                browser_screen(lb, box.x2, box.y2, client.width, client.height))


def connect(app: ReviewApp, **kw) -> tuple[FakeClient, object]:
    before = {v.client.client_id for v in app.views()}
    kw.setdefault("query", token_query(app))
    c = FakeClient(app.port, **kw)
    view = wait_for(lambda: next((v for v in app.views() if v.client.client_id not in before
                                  and v.shown_count > 0), None), what="the client's first frame")
    return c, view


def journal_records(session: Session) -> list[dict]:
    path = Path(session.root) / "journal.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# -- pure helpers ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["", "a" * 65, "x\ny", "<script>", "../etc", None, 5])
def test_reviewer_names_are_validated(name):
    with pytest.raises(InputError, match="reviewer name"):
        validate_reviewer(name)


def test_reviewer_ok_and_tokens():
    assert validate_reviewer("  Ana María.b@lab ") == "Ana María.b@lab"
    assert validate_token("A" * 16) == "A" * 16
    for bad in ("short", "x" * 200, "has space" * 3, "tok/../en" * 3):
        with pytest.raises(InputError, match="token"):
            validate_token(bad)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    assert preset_name("fcm", True, True) == "fcm-norc-hs"
    with pytest.raises(InputError, match="variant"):
        preset_name("../../x", False)


def test_the_preset_list_offers_the_engines_that_can_run(monkeypatch, tmp_path):
    """NanoTrack's engines are offered only when its model files are found; the options that
    exist only for DroTrack's variants are refused for the others, not silently dropped."""
    from drotrack_annotate.ui.app import engine_choices

    monkeypatch.setenv("DROTRACK_NANOTRACK_DIR", str(tmp_path / "none"))
    monkeypatch.setenv("HOME", str(tmp_path))  # no models in the user data folder either
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    without = engine_choices()
    assert without[0] == "angular" and "nano" not in without and "hybrid" not in without
    assert {"full", "fcm", "paper-angular", "paper-full"} <= set(without)
    assert not any(p.endswith(("-hs", "-norc")) for p in without)
    models = Path(__file__).resolve().parents[2] / "shared" / "models" / "nanotrackv2"
    monkeypatch.setenv("DROTRACK_NANOTRACK_DIR", str(models))
    assert engine_choices()[-2:] == ["nano", "hybrid"]
    assert preset_name("hybrid", False) == "hybrid" and preset_name("paper-fcm", False) == "paper-fcm"
    with pytest.raises(InputError, match="Half size"):
        preset_name("nano", True)


def test_diagnostics_table_and_geometry_tolerate_odd_input():
    d = {"frame": 3, "flow": {"points": [[1, 2], [3, "x"], [float("nan"), 1]], "fb_error": 0.25},
         "fcm": {"search_area": [10, 20, 30, 40], "segment_box": [1, 1, 0, 5], "reason": "a|b\nc"}}
    corners, search, segment = overlay_geometry(d)
    assert corners == ((1.0, 2.0),)
    assert search == Box(10, 20, 30, 40)
    assert segment == ()  # zero-width segment box is ignored
    md = diagnostics_markdown(d, "run1")
    assert "| flow | fb_error | 0.25 |" in md and "a/b c" in md and "`run1`" in md
    assert overlay_geometry(None) == ((), None, ())
    assert "No tracker diagnostics" in diagnostics_markdown(None)


# -- the server --------------------------------------------------------------------------------
def test_client_gets_letterboxed_frame_and_draws_first_box(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app, width=1000, height=900)
    try:
        assert view.aspect == pytest.approx(1000 / 900)
        lb = view.shown_key[2]
        assert (lb.pad_w, lb.pad_h, lb.off_y) == (640, 576, 108)
        gt = seq.boxes[0]
        drag(c, app, gt)
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="the first box to start a track")
        tid = session.tracks()[0].track_id
        lab = session.label(tid, 0)
        assert lab.source is BoxSource.CORRECTED and lab.reviewer == "alice"
        assert lab.box.as_tuple() == pytest.approx(gt.as_tuple(), abs=0.05)
        assert view.track_id == tid
        # The journal has it on disk (fsynced before set_box returned).
        ops = [r.get("op") for r in journal_records(session)]
        assert "set_box" in ops
        # A click (no drag) is not a box, and the session is untouched.
        n_hist = len(session.history())
        c.rect((0.5, 0.5), (0.5, 0.5))
        c.rect((0.01, 0.01), (0.99, 0.05))  # inside the top bar only
        # Give the pool time to run both; nothing may have changed.
        wait_for(lambda: c.received > 0, what="messages")
        import time as _t

        _t.sleep(0.3)
        assert len(session.history()) == n_hist
    finally:
        c.close()


def test_slider_step_correct_mark_undo_redo(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app)
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        tid = session.tracks()[0].track_id
        view.w.slider.value = 7  # as if the slider moved: on_update -> goto
        assert view.frame == 7
        wait_for(lambda: view.shown_key[0] == 7, what="frame 7 shown")
        app.step(view, +1)
        assert view.frame == 8
        # The frame goes first; the slider follows once the stepping pauses (PANEL_IDLE_S).
        wait_for(lambda: view.w.slider.value == 8, what="the slider follows the step")
        drag(c, app, seq.boxes[8])
        wait_for(lambda: session.label(tid, 8).source is BoxSource.CORRECTED, what="correction")
        assert session.keyframes(tid) == [0, 8]
        app.mark(view, FrameState.ABSENT)
        assert session.label(tid, 8).state is FrameState.ABSENT
        app.undo(view)
        assert session.label(tid, 8).state is FrameState.PRESENT
        app.redo(view)
        assert session.label(tid, 8).state is FrameState.ABSENT
        app.undo(view)
        app.mark(view, FrameState.OCCLUDED)
        assert session.label(tid, 8).state is FrameState.OCCLUDED
        # The numeric fields show the current box; editing and applying corrects it.
        app.mark(view, FrameState.PRESENT)
        app.refresh(view, force_panels=True)
        assert view.w.box["x"].value == pytest.approx(seq.boxes[8].x, abs=0.05)
        view.w.box["w"].value = 50.0
        app.apply_box_fields(view)
        assert session.label(tid, 8).box.w == pytest.approx(50.0)
        # Keyframe navigation and first/last.
        app.keyframe_step(view, -1)
        assert view.frame == 0
        app.keyframe_step(view, +1)
        assert view.frame == 8
        with pytest.raises(InputError, match="no keyframe after"):
            app.keyframe_step(view, +1)
        # Everything was journalled with the reviewer's name.
        recs = journal_records(session)
        assert recs and all(r["rev"] == "alice" for r in recs)
    finally:
        c.close()


def test_undoing_the_first_box_removes_the_object_cleanly(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app)
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        while session.tracks():
            app.undo(view)
        app.refresh(view)
        assert view.track_id is None and view.shown_key[1].box is None
        with pytest.raises(InputError, match="nothing to undo"):
            app.undo(view)
        drag(c, app, seq.boxes[0])  # and drawing again starts a new object
        wait_for(lambda: session.tracks(), what="new track")
    finally:
        c.close()


def test_client_values_are_validated(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app)
    try:
        # A box with no track yet is refused with a message, not a crash.
        with pytest.raises(InputError, match="draw a box"):
            app.accept(view)
        view.w.box["x"].value = float("nan")
        with pytest.raises(InputError, match="box x"):
            app.apply_box_fields(view)
        for k, v in zip("xywh", (5000.0, 10.0, 20.0, 20.0)):
            view.w.box[k].value = v
        with pytest.raises(InputError, match="outside"):
            app.apply_box_fields(view)
        assert session.tracks() == []
        with pytest.raises(InputError, match="outside"):
            app.goto(view, 40)
        # A bad reviewer name is refused and the field reverts.
        view.w.reviewer.value = "bob<script>"
        assert view.reviewer == "alice" and view.w.reviewer.value == "alice"
        view.w.reviewer.value = "bob"
        assert view.reviewer == "bob"
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        assert session.label(session.tracks()[0].track_id, 0).reviewer == "bob"
        # An unknown run or object from a (tampered) client is refused.
        try:
            view.w.run.value = "../../etc/passwd"  # viser may refuse it itself; we must too
        except Exception:
            pass
        assert view.run_id is None
        try:
            view.w.track.value = "object 99"
        except Exception:
            pass
        assert view.track_id == session.tracks()[0].track_id
    finally:
        c.close()


def test_two_clients_see_each_others_edits(app, session, seq_dir):
    _, seq = seq_dir
    a, va = connect(app)
    b, vb = connect(app, width=800, height=800)
    try:
        assert va is not vb and va.shown_key[2] != vb.shown_key[2]  # own letterbox each
        drag(a, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        tid = session.tracks()[0].track_id
        # b had no object yet: it is given the one a started, and sees its box.
        wait_for(lambda: vb.track_id == tid and vb.w.track.value == f"object {tid}",
                 what="b on a's new object")
        wait_for(lambda: vb.shown_key[1].box is not None, what="b sees a's box")
        # "New object" on b: the next box b draws starts a second track.
        app.new_track(vb)
        drag(b, app, Box(300, 50, 40, 40))
        wait_for(lambda: len(session.tracks()) == 2 and vb.track_id == session.tracks()[1].track_id,
                 what="second object, shown on b")
        assert va.track_id == tid
        wait_for(lambda: len(vb.w.track.options) == 3, what="b's object list updated")
        vb.w.track.value = f"object {tid}"
        wait_for(lambda: vb.track_id == tid, what="b back on the first object")
        # b moves on alone: a's frame does not change.
        app.goto(vb, 5)
        assert va.frame == 0
        sent = va.shown_count
        # b corrects frame 0 after going back: a (on frame 0) re-renders with it.
        app.goto(vb, 0)
        vb_box = Box(seq.boxes[0].x + 4, seq.boxes[0].y + 2, 50, 40)
        drag(b, app, vb_box)
        wait_for(lambda: session.label(tid, 0).box.w == pytest.approx(50, abs=0.05), what="b's edit")
        wait_for(lambda: va.shown_count > sent and va.shown_key[1].box.w == pytest.approx(50, abs=0.05),
                 what="a sees b's correction")
    finally:
        a.close()
        b.close()


def test_a_camera_message_never_takes_back_a_keys_zoom(app):
    """A key's zoom re-bases the wheel (the camera's distance) in the same step: the tab's next
    camera message (viser sends them on clicks and resizes too) reads as that zoom, and one read
    before the key (handled after it) is dropped instead of zooming back. Under load in a real
    browser the second happened: + then = did nothing now and then."""
    c, view = connect(app)
    try:
        app.zoom(view, 1.5)
        assert view.zoom == pytest.approx(1.5)
        app.zoom(view, 1 / 1.5, from_wheel=True, expect=1.0)  # a camera message read at zoom 1
        assert view.zoom == pytest.approx(1.5)
        seen = view.camera_seen
        c.send(c.camera_message())  # the camera where it was: no wheel
        wait_for(lambda: view.camera_seen > seen, what="the camera message")
        assert view.zoom == pytest.approx(1.5)
    finally:
        c.close()


def test_playback_yields_to_a_reviewer_in_another_tab_and_draws_nothing_in_the_background(app):
    """While a reviewer acts in tab a, tab b's playback shows half-size drafts (a's steps must
    not wait on b's frames); a tab the page reports hidden is not drawn while it plays, and
    shows its frame when it is back."""
    a, va = connect(app)
    b, vb = connect(app)
    try:
        app._guard(va, lambda: app.step(va, 1))  # a reviewer's action, through the UI's guard
        assert va.last_input > 0 and va.frame == 1
        va.last_input = time.monotonic() + 3600  # ...and they keep acting (a loaded machine is not a clock)
        app.goto(vb, 20)
        vb.w.fps.value = 30
        vb.w.play.value = True
        n = vb.shown_count
        # The first frame may be the full one the step to 20 prefetched (a free cache hit).
        wait_for(lambda: vb.shown_count > n, timeout=JOB_WAIT_S, what="b plays")
        for _ in range(3):
            n = vb.shown_count
            wait_for(lambda: vb.shown_count > n, timeout=JOB_WAIT_S, what="b plays on")
            assert vb.shown_key[4] is True, vb.shown_key[2:]  # a draft
        vb.w.play.value = False
        wait_for(lambda: vb.shown_key[4] is False, what="the full frame once b stops")
        va.last_input = 0.0
        # Hidden: the clock runs, nothing is drawn; back: the frame it is on.
        app.goto(vb, 0)
        wait_for(lambda: vb.shown_key[0] == 0, what="b on frame 0")
        vb.w.page.value = "hidden 1 1"  # as the page script sends it
        assert vb.page_hidden
        sent = vb.shown_count
        vb.w.fps.value = 8
        vb.w.play.value = True
        wait_for(lambda: vb.frame >= 4, timeout=JOB_WAIT_S, what="b's clock to run while hidden")
        assert vb.shown_count == sent and vb.shown_key[0] == 0
        vb.w.page.value = "hidden 0 2"
        wait_for(lambda: vb.shown_count > sent and vb.shown_key[0] >= 4, what="b drawn when it is back")
        vb.w.play.value = False
    finally:
        a.close()
        b.close()


def test_playback_goes_forward_and_stops_at_the_end(app):
    """Playback steps forward frame by frame and unticks Play on the last frame. (Its speed is
    measured in benchmarks/bench_ui.py, not here: a loaded machine is not a clock.)"""
    c, view = connect(app)
    shown: list[int] = []
    real_send = app._send_background
    app._send_background = lambda v, jpg: (shown.append(v.frame), real_send(v, jpg))
    try:
        app.goto(view, 20)
        view.w.fps.value = 8  # slow enough that a loaded machine still shows several frames
        view.w.play.value = True
        wait_for(lambda: view.frame == 39 and not view.w.play.value, timeout=JOB_WAIT_S, what="playback to the end")
        assert shown and shown == sorted(shown) and shown[-1] == 39, shown
        assert len(set(shown)) >= 3, shown  # it played, it did not jump to the end
        wait_for(lambda: view.w.jump.value == 39, what="panels updated when playback stopped")
    finally:
        c.close()


def test_aspect_change_relayouts(app):
    c, view = connect(app)
    try:
        assert view.shown_key[2].pad_w == 640 and view.shown_key[2].pad_h == 360
        c.resize(720, 720)
        wait_for(lambda: view.shown_key[2].pad_h == 640, what="square letterbox")
    finally:
        c.close()


def test_rendered_frame_shows_box_where_drawn(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app)
    try:
        box = Box(100, 80, 120, 90)
        drag(c, app, box)
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        jpg = wait_for(lambda: app._jpegs.get_or_make(view.shown_key, lambda: b"")
                       if view.shown_key[1].box is not None else None, what="render")
        img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (360, 640, 3)
        magenta = np.array((255, 0, 255))
        # The outline sits just outside the box (2-3 px), never on its pixels.
        assert np.abs(img[78, 160].astype(int) - magenta).max() < 60  # above the top edge
        assert np.abs(img[125, 98].astype(int) - magenta).max() < 60  # left of the left edge
        assert np.abs(img[81, 160].astype(int) - magenta).max() > 100  # the box's top row: the frame
        assert np.abs(img[125, 160].astype(int) - magenta).max() > 100  # inside: the frame
    finally:
        c.close()


def test_token_gate(session):
    app = ReviewApp(session, port=0, reviewer="alice", token="T" * 20).start()
    try:
        assert "?websocket=" in app.url and "token%3D" + "T" * 20 in app.url
        bad = FakeClient(app.port)  # no token
        assert bad.closed.wait(UI_WAIT_S), "server must hang up on a client without the token"
        wrong = FakeClient(app.port, query="?token=" + "U" * 20)
        assert wrong.closed.wait(UI_WAIT_S)
        # Refused at the handshake (HTTP 403): no websocket, so not one viser message.
        assert bad.refused == 403 and wrong.refused == 403
        assert app.views() == [] and app.refusals.count == 2
        assert bad.received == 0 and wrong.received == 0
        good, view = connect(app, query="?token=" + "T" * 20)
        assert not good.closed.is_set() and view.shown_count > 0
        good.close()
    finally:
        app.stop()


def test_beyond_loopback_generates_a_token(session):
    app = ReviewApp(session, host="0.0.0.0", port=0, reviewer="alice")
    assert app.token is not None and len(app.token) >= 24
    assert validate_token(app.token)


def test_busy_port_is_an_error_unless_not_strict(session):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        with pytest.raises(InputError, match=f"port {port} .* already in use"):
            ReviewApp(session, port=port, strict_port=True).start()
        app = ReviewApp(session, port=port, strict_port=False).start()
        try:
            assert app.port != port
        finally:
            app.stop()
    finally:
        s.close()


def test_http_server_opens_no_client_path(app):
    import urllib.error
    import urllib.request

    for path in ("/../../etc/passwd", "/..%2f..%2fetc%2fpasswd", "/%2e%2e/%2e%2e/etc/hostname"):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"http://127.0.0.1:{app.port}{path}", timeout=UI_WAIT_S)
        assert e.value.code == 404


def test_share_link_can_never_be_requested(app):
    from viser import _messages

    assert app._server.request_share_url() is None
    c, _view = connect(app)
    try:
        c.send(_messages.ShareUrlRequest())
        import time as _t

        _t.sleep(0.3)
        assert app._server._share_tunnel is None
    finally:
        c.close()


def test_track_forward_shows_proposals_then_retrack_and_queue(app, session, seq_dir):
    from drotrack_annotate.metrics import boxes_to_array, iou

    _, seq = seq_dir
    c, view = connect(app)
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        tid = session.tracks()[0].track_id
        view.w.variant.value = "angular"
        view.w.half.value = True
        # Slow the proposals down (20 ms each) so the throttled display has time to show some.
        real_retrack, shown = session.retrack, []

        def slow_retrack(*a, on_proposal=None, **k):
            def slow(f, lab):
                import time as _t

                _t.sleep(0.02)
                on_proposal(f, lab)

            return real_retrack(*a, on_proposal=slow, **k)

        session.retrack = slow_retrack
        real_send = app._send_background
        app._send_background = lambda v, jpg: (shown.append(v.frame), real_send(v, jpg))
        app.track_forward(view)
        job = app.job()
        assert job.preset == "angular-hs"
        with pytest.raises(InputError, match="already tracking"):
            app.track_forward(view)
        wait_for(lambda: job.finished, timeout=JOB_WAIT_S, what="tracking to finish")
        assert job.error is None, job.error
        assert sorted(job.live) == list(range(1, 40))
        wait_for(lambda: view.frame == 0, what="the view back on the start frame")
        # Shown while proposed (several intermediate frames), not only at the end.
        assert len([f for f in shown if 0 < f < 39]) >= 3, shown
        session.retrack = real_retrack
        labs = session.labels(tid)
        assert all(lab.source is BoxSource.PROPOSAL and lab.run_id == job.run_id for lab in labs[1:])
        got = boxes_to_array([lab.box for lab in labs[:10]])
        assert float(np.nanmean(iou(got, boxes_to_array(seq.boxes[:10])))) > 0.5
        # Diagnostics of the run for the current frame, and the run in the dropdown.
        app.goto(view, 5)
        wait_for(lambda: "| flow |" in view.w.diag.content, what="diagnostics table")
        assert f"`{job.run_id}`" in view.w.diag.content
        # The corners the tracker follows are drawn when asked (off by default: they hide small
        # targets), on the object (full-resolution pixels).
        assert view.shown_key[1].corners == ()
        view.w.show_corners.value = True
        wait_for(lambda: view.shown_key[0] == 5 and view.shown_key[1].corners, what="corners")
        b = session.label(tid, 5).box
        near = [b.x - b.w <= x <= b.x2 + b.w and b.y - b.h <= y <= b.y2 + b.h
                for x, y in view.shown_key[1].corners]
        assert sum(near) >= len(near) / 2, (view.shown_key[1].corners, b)
        wait_for(lambda: job.run_id in view.w.run.options, what="run listed")
        # Accept a proposal as it is: a keyframe with the same box, by this reviewer.
        app.goto(view, 3)
        prop = session.label(tid, 3)
        app.accept(view)
        acc = session.label(tid, 3)
        assert acc.source is BoxSource.ACCEPTED and acc.box == prop.box and acc.reviewer == "alice"
        # Correct frame 20 by dragging and re-track from there.
        app.goto(view, 20)
        drag(c, app, seq.boxes[20])
        wait_for(lambda: session.label(tid, 20).source is BoxSource.CORRECTED, what="correction")
        app.retrack_here(view)
        job2 = app.job()
        assert job2 is not job and job2.from_frame == 20
        wait_for(lambda: job2.finished, timeout=JOB_WAIT_S, what="re-track")
        assert job2.error is None, job2.error
        assert sorted(job2.live) == list(range(21, 40))
        assert session.label(tid, 25).run_id == job2.run_id
        assert session.label(tid, 10).run_id == job.run_id  # before the keyframe: untouched
        # "Show run": the first run's box for frame 25 is drawn (dashed) over the new label.
        app.goto(view, 25)
        view.w.run.value = job.run_id
        assert view.run_id == job.run_id
        wait_for(lambda: view.shown_key[1].ghost is not None, what="the chosen run's box")
        first_run_box = app._run_box(job.run_id, 25)
        assert view.shown_key[1].ghost == first_run_box != session.label(tid, 25).box
        view.w.run.value = "latest"
        assert view.run_id is None
        # The plot marks the corrected keyframes; the queue moves the view.
        view.plot_sent = 0.0
        app._refresh_plot(view, 1e9)
        data = view.w.plot.data
        assert [i for i, v in enumerate(data[2]) if v == 1.0] == [0, 20]  # corrected
        assert [i for i, v in enumerate(data[3]) if v == 1.0] == [3]  # accepted
        before = view.frame
        app.next_in_queue(view)
        assert view.frame != before and not session.label(tid, view.frame).is_keyframe
        # Cancel: a third run stopped at once leaves a finished, cancelled job.
        app.goto(view, 0)
        app.track_forward(view)
        app.cancel_tracking()
        wait_for(lambda: app.job().finished, timeout=JOB_WAIT_S, what="cancel")
    finally:
        c.close()


def test_accept_or_retrack_while_tracking_never_commits_a_box_not_shown(app, session, seq_dir):
    """While a run is in progress the view shows its live proposal; accepting (or re-tracking
    from) that frame must not silently commit the *previous* run's box instead, nor leave a
    keyframe behind when the re-track is then refused as 'already tracking'."""
    import threading

    _, seq = seq_dir
    c, view = connect(app)
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id),
                 what="track")
        tid = session.tracks()[0].track_id
        app.track_forward(view)
        wait_for(lambda: app.job().finished, timeout=JOB_WAIT_S, what="first run")
        assert app.job().error is None
        # A second run from frame 0, held after its 12th proposal so it is surely in progress.
        real_retrack, gate = session.retrack, threading.Event()

        def held_retrack(*a, on_proposal=None, **k):
            def held(f, lab):
                on_proposal(f, lab)
                if f >= 12:
                    gate.wait(30)

            return real_retrack(*a, on_proposal=held, **k)

        session.retrack = held_retrack
        job1 = app.job()
        app.track_forward(view)
        job2 = app.job()
        assert job2 is not job1
        wait_for(lambda: 10 in job2.live, timeout=JOB_WAIT_S, what="live proposal for frame 10")
        app.goto(view, 10)
        with pytest.raises(InputError):
            app.accept(view)
        with pytest.raises(InputError, match="already tracking"):
            app.retrack_here(view)
        assert 10 not in session.keyframes(tid)  # nothing committed by the refused actions
        gate.set()
        wait_for(lambda: job2.finished, timeout=JOB_WAIT_S, what="second run")
        session.retrack = real_retrack
        assert job2.error is None, job2.error
        assert session.label(tid, 10).run_id == job2.run_id
    finally:
        gate.set()
        c.close()


def test_undo_of_an_edit_on_another_frame_shows_it(app, session, seq_dir):
    """Undo takes back the reviewer's newest edit wherever it is: the view moves to that frame
    and a toast says what was undone, so a correction 12 frames back is never lost unseen."""
    _, seq = seq_dir
    c, view = connect(app)
    toasts: list[tuple[str, str]] = []
    real_add = view.client.add_notification
    view.client.add_notification = lambda title, body, **k: (toasts.append((title, body)), real_add(title, body, **k))[1]
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id), what="track")
        tid = session.tracks()[0].track_id
        app.goto(view, 8)
        drag(c, app, seq.boxes[8])
        wait_for(lambda: session.label(tid, 8).source is BoxSource.CORRECTED, what="correction")
        app.goto(view, 20)
        app.undo(view)
        assert session.label(tid, 8).source is BoxSource.NONE
        assert view.frame == 8
        wait_for(lambda: view.w.slider.value == 8, what="the slider follows the undo's frame")
        assert any(t == "Undone" and "frame 8" in b for t, b in toasts), toasts
        app.goto(view, 30)
        app.redo(view)
        assert session.label(tid, 8).source is BoxSource.CORRECTED and view.frame == 8
        assert any(t == "Redone" and "frame 8" in b for t, b in toasts), toasts
        # Undo on the frame in view stays there.
        app.undo(view)
        assert view.frame == 8
    finally:
        c.close()


def test_a_box_drawn_while_the_video_moves_is_not_stored_on_another_frame(app, session, seq_dir):
    """The rect event arrives when the drag ends; during playback the frame under the pointer
    has changed meanwhile, so storing the box on the frame of that moment would put it on a
    frame the reviewer did not draw on. The drag stops playback instead and asks for another."""
    _, seq = seq_dir
    c, view = connect(app)
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id), what="track")
        tid = session.tracks()[0].track_id
        view.w.fps.value = 10
        view.w.play.value = True
        wait_for(lambda: view.frame >= 3, what="playback")
        drag(c, app, seq.boxes[5])
        # The app stops playback, then unticks Play: wait for what the reviewer sees.
        wait_for(lambda: not view.playing and not view.w.play.value, what="the drag to stop playback")
        assert session.keyframes(tid) == [0]  # nothing stored on whatever frame was passing
        stopped = view.frame
        drag(c, app, seq.boxes[stopped])  # now the frame holds still: the box is stored
        wait_for(lambda: stopped in session.keyframes(tid), what="the box on the stopped frame")
        assert view.frame == stopped
    finally:
        c.close()


def test_save_button_folds_and_names_the_session(app, session, seq_dir):
    _, seq = seq_dir
    c, view = connect(app)
    toasts: list[tuple[str, str]] = []
    real_add = view.client.add_notification
    view.client.add_notification = lambda title, body, **k: (toasts.append((title, body)), real_add(title, body, **k))[1]
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id), what="the box")
        app.save(view)
        assert session.pending_edits == 0 and (Path(session.root) / "journal.jsonl").stat().st_size == 0
        assert ("Saved", str(session.root)) in toasts, toasts
    finally:
        c.close()


def test_another_reviewers_retrack_of_my_frame_is_announced(app, session, seq_dir):
    _, seq = seq_dir
    a, va = connect(app)
    b, vb = connect(app)
    toasts: list[tuple[str, str]] = []
    real_add = vb.client.add_notification
    vb.client.add_notification = lambda title, body, **k: (toasts.append((title, body)), real_add(title, body, **k))[1]
    try:
        va.reviewer, vb.reviewer = "ana", "bob"
        drag(a, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id), what="track")
        tid = session.tracks()[0].track_id
        wait_for(lambda: vb.track_id == tid, what="b on the object")
        app.goto(vb, 12)
        app.track_forward(va)
        # b is told its box changed (wait for the toast itself: the run's end is reported
        # by the ticker after the job is marked finished) ...
        wait_for(lambda: any(t == "Frame re-tracked" and "ana re-tracked frames 1–39" in body
                             and "frame 12" in body for t, body in toasts), timeout=JOB_WAIT_S, what="the notice")
        assert vb.frame == 12  # ... and its frame is not moved
    finally:
        a.close()
        b.close()


def test_cancel_before_the_first_frame_says_so(app, session, seq_dir):
    import threading

    _, seq = seq_dir
    c, view = connect(app)
    gate = threading.Event()
    try:
        drag(c, app, seq.boxes[0])
        wait_for(lambda: session.tracks() and session.keyframes(session.tracks()[0].track_id), what="track")
        real = session.retrack

        def held(*a, **k):
            gate.wait(30)
            return real(*a, **k)

        session.retrack = held
        app.track_forward(view)
        app.cancel_tracking()
        gate.set()
        wait_for(lambda: view.w.track_info.content == "Tracking cancelled before its first frame (from frame 0)",
                 timeout=JOB_WAIT_S, what="the cancel reported")
        session.retrack = real
    finally:
        gate.set()
        c.close()


def test_keyframes_around_a_frame():
    from drotrack_annotate.ui.tracking import keyframes_around

    assert keyframes_around([2, 14, 30], 8) == (2, 14)
    assert keyframes_around([2, 14, 30], 14) == (14, 30)  # on a keyframe: from it to the next
    assert keyframes_around([2, 14], 1) == (None, 2)
    assert keyframes_around([2, 14], 20) == (14, None)
    assert keyframes_around([], 5) == (None, None)


def test_retrack_between_refuses_without_a_boxed_keyframe_on_each_side_and_esc_cancels(app, session, seq_dir):
    """B needs a keyframe with a box before and after the frame (refused with why, nothing
    run); a run in progress shows its live proposals and Esc (cancel) stops it, keeping the
    keyframes and a cancelled run of direction between."""
    import threading

    _, seq = seq_dir
    c, view = connect(app)
    try:
        tid = session.add_track(label="object", reviewer="alice")
        session.set_box(tid, 5, seq.boxes[5], "alice")
        with view.lock:
            view.track_id = tid
        app.goto(view, 3)
        with pytest.raises(InputError, match="no keyframe before frame 3"):
            app.retrack_between(view)
        app.goto(view, 9)
        with pytest.raises(InputError, match="no keyframe after frame 9"):
            app.retrack_between(view)
        session.set_box(tid, 6, seq.boxes[6], "alice")
        app.goto(view, 5)
        with pytest.raises(InputError, match="keyframes 5 and 6 are neighbours"):
            app.retrack_between(view)
        session.set_state(tid, 30, FrameState.ABSENT, "alice")
        app.goto(view, 20)
        with pytest.raises(InputError, match="keyframe 30 has no box"):
            app.retrack_between(view)
        assert session.runs(tid) == [] and app.job() is None
        session.set_box(tid, 30, seq.boxes[30], "alice")
        keys = {k: session.label(tid, k) for k in session.keyframes(tid)}
        # Held after the 10th proposal so the run is surely in progress when cancelled.
        real_retrack, gate = session.retrack, threading.Event()

        def held_retrack(*a, on_proposal=None, **k):
            def held(f, lab):
                on_proposal(f, lab)
                if len(app.job().live) >= 10:
                    gate.wait(30)

            return real_retrack(*a, on_proposal=held, **k)

        session.retrack = held_retrack
        app.retrack_between(view)
        job = app.job()
        assert (job.direction, job.from_frame, job.span) == ("between", 6, (7, 29))
        wait_for(lambda: len(job.live) >= 10, timeout=JOB_WAIT_S, what="live proposals")
        live = next(f for f in job.live if 6 < f < 30)
        assert app._label(tid, live) == job.live[live]  # shown live, before the session applies it
        app.cancel_tracking()
        gate.set()
        wait_for(lambda: job.finished, timeout=JOB_WAIT_S, what="the cancelled run")
        session.retrack = real_retrack
        assert job.error is None, job.error
        info = next(r for r in session.runs(tid) if r.run_id == job.run_id)
        assert info.direction == "between" and info.cancelled
        assert {k: session.label(tid, k) for k in session.keyframes(tid)} == keys
        wait_for(lambda: "cancelled" in view.w.track_info.content, what="the cancel reported")
        wait_for(lambda: view.frame == 20, what="the view back on the frame")
    finally:
        gate.set()
        c.close()
