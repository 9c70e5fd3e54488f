"""End to end in a real headless Chromium: draw, track, step, correct, re-track, mark absent,
undo — checking the session on disk after each step and the pixels on screen."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameState
from drotrack_annotate.ui.app import ReviewApp
from drotrack_annotate.ui.layout import image_to_screen, letterbox
from conftest import CHROMIUM
from uikit import (
    JOB_WAIT_S,
    PAGE_READY_JS,
    UI_WAIT_MS,
    UI_WAIT_S,
    make_ui_session,
    open_page,
    wait_for,
    wait_page_ready,
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium"),
]
MAGENTA = np.array((255, 0, 255))  # corrected box, RGB


@pytest.fixture()
def served(tmp_path):  # per test: a rerun starts from a fresh server and session
    root = tmp_path / "b.session"
    seq = make_ui_session(root, n=40)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="carol").start()
    yield app, s, seq, root
    app.stop()
    s.close()


def on_disk(root: Path) -> Session:
    """The session as a second process would see it now: annotations + journal replayed."""
    return Session.open(root, read_only=True)


def to_page(app: ReviewApp, canvas: dict, x: float, y: float) -> tuple[float, float]:
    lb = letterbox(app.width, app.height, canvas["width"] / canvas["height"])
    u, v = image_to_screen(lb, x, y)
    return canvas["x"] + u * canvas["width"], canvas["y"] + v * canvas["height"]


def drag_box(page, app: ReviewApp, canvas: dict, box: Box) -> None:
    x0, y0 = to_page(app, canvas, box.x, box.y)
    x1, y1 = to_page(app, canvas, box.x2, box.y2)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=6)
    page.mouse.up()


def screen_rgb(page) -> np.ndarray:
    png = page.screenshot()
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def box_drawn_at(page, app, canvas, box: Box, colour=MAGENTA) -> bool:
    """The box's colour on its outline (drawn just outside the box), at the midpoints of its
    four sides (screen pixels)."""
    from drotrack_annotate.ui.render import outline_box

    img = screen_rgb(page)
    box = outline_box(box, 2)
    ok = 0
    for x, y in ((box.cx, box.y), (box.cx, box.y2), (box.x, box.cy), (box.x2, box.cy)):
        px, py = to_page(app, canvas, x, y)
        patch = img[int(py) - 2: int(py) + 3, int(px) - 2: int(px) + 3].reshape(-1, 3).astype(int)
        ok += int(np.abs(patch - colour).max(axis=1).min() < 70)
    return ok == 4


def test_review_end_to_end(browser, served):
    app, s, seq, root = served
    outside: list[str] = []
    page, view, canvas = open_page(browser, app, outside)

    # The frame itself, undistorted and where the letterbox puts it: compare the screen with
    # the frame (away from the top-left toast), resized by the same letterbox.
    lb = letterbox(app.width, app.height, canvas["width"] / canvas["height"])
    frame0 = cv2.cvtColor(seq.frame(0), cv2.COLOR_BGR2RGB)

    def frame_matches() -> bool:
        shot = screen_rgb(page)
        x0, y0 = to_page(app, canvas, 0, 0)
        x1, y1 = to_page(app, canvas, app.width, app.height)
        region = shot[int(y0):int(y1), int(x0):int(x1)]
        ref = cv2.resize(frame0, (region.shape[1], region.shape[0]), interpolation=cv2.INTER_AREA)
        h, w = region.shape[:2]
        part = (slice(h // 3, h), slice(w // 3, w))  # clear of the toast in the top-left
        return float(np.abs(region[part].astype(int) - ref[part].astype(int)).mean()) < 14

    wait_for(frame_matches, what="frame 0 on screen")
    assert lb.pad_w / lb.pad_h == pytest.approx(canvas["width"] / canvas["height"], abs=0.01)

    # 1. Drag the object's box on the first frame: a track with a corrected keyframe on disk.
    gt0 = seq.boxes[0]
    drag_box(page, app, canvas, gt0)
    wait_for(lambda: s.tracks() and s.keyframes(s.tracks()[0].track_id), what="the first box")
    tid = s.tracks()[0].track_id
    d = on_disk(root)
    lab = d.label(tid, 0)
    assert lab.source is BoxSource.CORRECTED and lab.reviewer == "carol"
    assert lab.box.as_tuple() == pytest.approx(gt0.as_tuple(), abs=1.0)
    d.close()
    wait_for(lambda: box_drawn_at(page, app, canvas, lab.box), what="the box drawn on screen")

    # 2. Track forward (button): proposals for every later frame, on disk.
    page.get_by_role("button", name="Track forward").click()
    wait_for(lambda: app.job() is not None and app.job().finished, timeout=JOB_WAIT_S, what="tracking")
    assert app.job().error is None
    d = on_disk(root)
    assert all(d.label(tid, f).source is BoxSource.PROPOSAL for f in range(1, 40))
    d.close()

    # 3. Step to frame 10 with the keyboard (ArrowRight hotkey) from the first frame.
    page.keyboard.press("Home")
    wait_for(lambda: view.frame == 0, what="Home")
    for _ in range(10):
        page.keyboard.press("ArrowRight")
    wait_for(lambda: view.frame == 10 and view.shown_key[0] == 10, what="frame 10 via ArrowRight")

    # 4. Correct frame 10 by dragging: a keyframe on disk.
    gt10 = seq.boxes[10]
    drag_box(page, app, canvas, gt10)
    wait_for(lambda: s.label(tid, 10).source is BoxSource.CORRECTED, what="the correction")
    d = on_disk(root)
    assert d.label(tid, 10).box.as_tuple() == pytest.approx(gt10.as_tuple(), abs=1.0)
    assert d.keyframes(tid) == [0, 10]
    d.close()
    wait_for(lambda: box_drawn_at(page, app, canvas, s.label(tid, 10).box), what="corrected box")

    # 5. Re-track from here (button): frames after 10 re-proposed by a new run, on disk.
    first_run = s.label(tid, 20).run_id
    page.get_by_role("button", name="Re-track from here").click()
    wait_for(lambda: app.job().from_frame == 10 and app.job().finished, timeout=JOB_WAIT_S, what="re-track")
    d = on_disk(root)
    assert d.label(tid, 20).run_id not in (None, first_run)
    assert d.label(tid, 5).run_id == first_run
    d.close()

    # 6. Jump to frame 12, mark it absent with its hotkey (X), then undo with Ctrl+Z.
    wait_for(lambda: view.frame == 10, what="back on the re-track's start frame")
    jump = page.get_by_label("Jump to frame")
    jump.fill("12")
    page.get_by_role("button", name="Go to frame").click()
    wait_for(lambda: view.frame == 12, what="frame 12")
    page.mouse.move(canvas["x"] + 20, canvas["y"] + canvas["height"] - 20)
    page.mouse.click(canvas["x"] + 20, canvas["y"] + canvas["height"] - 20)  # focus the canvas
    page.keyboard.press("X")
    wait_for(lambda: s.label(tid, 12).state is FrameState.ABSENT, what="absent")
    d = on_disk(root)
    assert d.label(tid, 12).state is FrameState.ABSENT and d.label(tid, 12).box is None
    d.close()
    page.keyboard.press("Control+Z")
    wait_for(lambda: s.label(tid, 12).state is FrameState.PRESENT, what="undo")
    d = on_disk(root)
    assert d.label(tid, 12).source is BoxSource.PROPOSAL and d.label(tid, 12).box is not None
    d.close()

    # Nothing ever left the machine.
    assert outside == []
    page.close()


def test_two_browsers_see_each_others_corrections(browser, served):
    app, s, seq, root = served
    outside: list[str] = []
    pa, va, ca = open_page(browser, app, outside)
    pb, vb, cb = open_page(browser, app, outside)
    try:
        if not s.tracks():
            s.add_track(reviewer="carol")
        tid = s.tracks()[0].track_id
        for v in (va, vb):
            v.track_id = tid
        pa.keyboard.press("End")
        wait_for(lambda: va.frame == 39, what="a on the last frame")
        assert vb.frame != 39  # each browser has its own current frame
        pb.keyboard.press("End")
        wait_for(lambda: vb.frame == 39, what="b on the last frame")
        new = Box(200, 100, 90, 70)
        drag_box(pa, app, ca, new)
        wait_for(lambda: s.label(tid, 39).source is BoxSource.CORRECTED, what="a's correction")
        got = s.label(tid, 39).box
        assert got.as_tuple() == pytest.approx(new.as_tuple(), abs=1.0)
        # b sees it on its screen (polled pixels, no sleeps).
        wait_for(lambda: box_drawn_at(pb, app, cb, got), what="b sees a's box")
    finally:
        pa.close()
        pb.close()
    assert outside == []


def test_each_tab_is_its_own_reviewer_and_a_reload_resumes_it(browser, tmp_path):
    """No --reviewer: two tabs are two reviewers (their own undo); a reload of a tab is the same
    reviewer on the same frame (the page keeps a per-tab id in sessionStorage)."""
    root = tmp_path / "t.session"
    make_ui_session(root, n=20)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0).start()
    outside: list[str] = []
    try:
        pa, va, _ca = open_page(browser, app, outside)
        pb, vb, _cb = open_page(browser, app, outside)
        assert va.reviewer != vb.reviewer and va.tab and vb.tab and va.tab != vb.tab
        assert va.reviewer.startswith(app.reviewer + "-")
        for _ in range(7):
            pa.keyboard.press("ArrowRight")
        wait_for(lambda: va.frame == 7, what="tab a on frame 7")
        who, tab = va.reviewer, va.tab
        before = {v.client.client_id for v in app.views()}
        pa.reload()
        pa.wait_for_selector("canvas", state="attached")
        va2 = wait_for(lambda: next((v for v in app.views() if v.client.client_id not in before), None),
                       what="the reloaded tab")
        assert va2.tab == tab and va2.reviewer == who
        wait_for(lambda: va2.shown_key is not None and va2.shown_key[0] == 7, what="back on frame 7")
        pa.close()
        pb.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_queue_leads_worst_first_with_q_and_shift_q(browser, tmp_path):
    """Q visits the queue by score (worst first), Shift+Q goes back; the panel says where in the
    queue the frame is and why; a fixed frame leaves the queue and Q goes on to the next."""
    root = tmp_path / "q.session"
    seq = make_ui_session(root, n=30)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    s.retrack(tid, 0, preset="angular", direction="forward")
    # A keyframe far from the proposals: the frames before it disagree with interpolation,
    # more the nearer they are (a queue with distinct scores on an easy synthetic clip).
    s.set_box(tid, 29, Box(5, 5, 40, 30), "carol")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        items = list(s.queue(tid, n=500))
        assert len(items) >= 3, items
        assert [q.score for q in items] == sorted((q.score for q in items), reverse=True)
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)  # focus the canvas
        page.keyboard.press("q")
        wait_for(lambda: view.frame == items[0].frame, what="Q to the worst entry")
        wait_for(lambda: view.w.queue.content.startswith(f"**Queue** 1 / {len(items)} · frame {items[0].frame}"),
                 what="the queue position in the panel")
        page.keyboard.press("q")
        wait_for(lambda: view.frame == items[1].frame, what="Q to the second worst")
        page.keyboard.press("Shift+Q")
        wait_for(lambda: view.frame == items[0].frame, what="Shift+Q back to the worst")
        # Fix it (accept with A): it leaves the queue, the panel follows, Q goes to the next.
        page.keyboard.press("a")
        wait_for(lambda: s.label(tid, items[0].frame).is_keyframe, what="accepted")
        after = list(s.queue(tid, n=500))
        assert items[0].frame not in [q.frame for q in after]
        wait_for(lambda: "entries, worst first" in view.w.queue.content, what="panel refreshed after the edit")
        page.keyboard.press("q")
        wait_for(lambda: view.frame == after[0].frame, what="Q to the worst remaining entry")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_x_then_p_or_o_brings_the_box_back_and_r_says_it_accepts(browser, tmp_path):
    root = tmp_path / "x.session"
    seq = make_ui_session(root, n=20)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    run = s.retrack(tid, 0, preset="angular", direction="forward")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        for _ in range(5):
            page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 5, what="frame 5")
        proposed = s.label(tid, 5).box
        wait_for(lambda: view.w.box["w"].value == pytest.approx(round(proposed.w, 2)), what="fields show the box")
        page.keyboard.press("x")
        wait_for(lambda: s.label(tid, 5).state is FrameState.ABSENT, what="X")
        wait_for(lambda: view.w.box["w"].value == 0.0, what="no stale box in the fields")
        page.keyboard.press("p")
        wait_for(lambda: s.label(tid, 5).box is not None, what="P brings the box back")
        lab = s.label(tid, 5)
        assert lab.state is FrameState.PRESENT and lab.box.as_tuple() == pytest.approx(proposed.as_tuple())
        page.keyboard.press("x")
        wait_for(lambda: s.label(tid, 5).state is FrameState.ABSENT, what="X again")
        page.keyboard.press("o")
        wait_for(lambda: s.label(tid, 5).state is FrameState.OCCLUDED, what="O")
        assert s.label(tid, 5).box.as_tuple() == pytest.approx(proposed.as_tuple())
        # R on an untouched proposal accepts it as the start box, and says so.
        page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 6, what="frame 6")
        page.keyboard.press("r")
        page.get_by_text("re-track's start box").first.wait_for(timeout=UI_WAIT_MS)
        wait_for(lambda: app.job() is not None and app.job().finished, timeout=JOB_WAIT_S, what="re-track")
        assert s.label(tid, 6).source is BoxSource.ACCEPTED and s.label(tid, 10).run_id != run
        # The reviewer field: the header names the new reviewer at once.
        view.w.reviewer.value = "dora"  # as typed: on_update runs as for the browser's message
        wait_for(lambda: "reviewer `dora`" in view.w.status.content, what="header follows the field")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_a_tab_says_when_it_is_disconnected_refuses_keys_and_reconnects_by_itself(browser, tmp_path):
    """Server stopped: a banner says so and a key is refused with a message (not sent into the
    void). Server restarted on the same port (same session, so the same token): the tab
    reconnects by itself, as the same reviewer, and keys work again."""
    root = tmp_path / "r.session"
    make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0).start()
    port = app.port
    outside: list[str] = []
    page, view, canvas = open_page(browser, app, outside)
    who = view.reviewer
    banner = page.locator("#drotrack-offline")
    try:
        app.stop()
        banner.wait_for(state="visible", timeout=UI_WAIT_MS)
        assert "Disconnected" in banner.inner_text()
        page.keyboard.press("ArrowRight")
        page.wait_for_function("document.getElementById('drotrack-offline').textContent.includes('was not sent')",
                               timeout=UI_WAIT_MS)
        # Restarted, with the tab's GUI held back on the server: the websocket is open, but
        # the page cannot act yet (viser binds the keys again only when it applies the
        # server's replay), so the banner stays and a key is refused, not lost.
        app = ReviewApp(s, port=port)
        held, release, build = threading.Event(), threading.Event(), app._build_gui

        def build_held(v):  # type: ignore[no-untyped-def]
            held.set()
            release.wait(UI_WAIT_S)
            build(v)

        app._build_gui = build_held  # type: ignore[method-assign]
        app.start()
        try:
            wait_for(held.is_set, what="the tab to reconnect")
            assert page.evaluate("window.__drotrackConnected()") and banner.is_visible()
            page.keyboard.press("End")
            page.wait_for_function("document.getElementById('drotrack-offline').textContent"
                                   ".includes('\u201cEnd\u201d was not sent')", timeout=UI_WAIT_MS)
        finally:
            release.set()
        # Back once the page has applied the GUI and shown the frame; the banner goes then.
        wait_page_ready(page)
        assert banner.is_hidden()
        # The tab's view now (newest first: a superseded connection may not be gone yet).
        mine = [v for v in app.views() if v.tab == view.tab]
        assert mine, [(v.tab, v.reviewer) for v in app.views()]
        view2 = max(mine, key=lambda v: v.client.client_id)
        assert view2.reviewer == who
        page.keyboard.press("ArrowRight")
        wait_for(lambda: view2.frame == 1, what="keys work again (and End never reached it)")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_i_interpolates_between_the_keyframes_around_the_frame_and_undo_takes_it_back(browser, tmp_path):
    root = tmp_path / "i.session"
    make_ui_session(root, n=20)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    a, b = Box(100, 80, 40, 30), Box(200, 130, 60, 50)
    s.set_box(tid, 2, a, "carol")
    s.set_box(tid, 12, b, "carol")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        for _ in range(7):
            page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 7, what="frame 7")
        page.keyboard.press("i")
        wait_for(lambda: s.label(tid, 7).source is BoxSource.INTERPOLATED, what="I")
        for f in range(3, 12):
            t = (f - 2) / 10
            want = (a.x + t * (b.x - a.x), a.y + t * (b.y - a.y), a.w + t * (b.w - a.w), a.h + t * (b.h - a.h))
            assert s.label(tid, f).box.as_tuple() == pytest.approx(want), f
        assert s.label(tid, 13).box is None and s.keyframes(tid) == [2, 12]
        page.keyboard.press("Control+Z")
        wait_for(lambda: s.label(tid, 7).box is None, what="undo takes it back")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_b_retracks_both_ways_between_the_keyframes_around_the_frame(browser, tmp_path):
    """B on a frame between keyframes 2 and 14: one run from keyframe 2 re-proposes 3..13
    (every frame there blended from the forward and the backward pass) and nothing else,
    keyframes untouched, the view back on the frame; after the last keyframe B is refused."""
    from drotrack_annotate.review_queue import box_iou

    root = tmp_path / "b.session"
    seq = make_ui_session(root, n=20)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 2, seq.boxes[2], "carol")
    s.set_box(tid, 14, seq.boxes[14], "carol")
    old_run = s.retrack(tid, 2, preset="angular", direction="forward")
    after_run = s.retrack(tid, 14, preset="angular", direction="forward")
    keys_before = {k: s.label(tid, k) for k in s.keyframes(tid)}
    app = ReviewApp(s, port=0, reviewer="carol", default_variant="angular").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        for _ in range(8):
            page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 8, what="frame 8")
        page.keyboard.press("b")
        page.get_by_text("frames 3–13 between keyframes 2 and 14").first.wait_for(timeout=UI_WAIT_MS)
        wait_for(lambda: app.job() is not None and app.job().finished, timeout=JOB_WAIT_S, what="the run")
        job = app.job()
        assert job.error is None and not job.cancel.is_set()
        info = next(r for r in s.runs(tid) if r.run_id == job.run_id)
        assert (info.direction, info.from_frame) == ("between", 2)
        props = s.run_data(job.run_id).proposals
        for f in range(3, 14):
            lab = s.label(tid, f)
            assert lab.source is BoxSource.PROPOSAL and lab.run_id == job.run_id != old_run, f
            assert props[f]["direction"] == "both", (f, props[f])  # both passes reached it
            assert box_iou(lab.box, seq.boxes[f]) >= 0.5, f
        assert s.keyframes(tid) == [2, 14]
        assert {k: s.label(tid, k) for k in s.keyframes(tid)} == keys_before
        assert s.label(tid, 15).run_id == after_run  # beyond keyframe 14: not this run's
        # Only the span the reviewer is on: the frames before keyframe 2 are not this run's.
        assert all(s.label(tid, f).run_id != job.run_id for f in (0, 1))
        wait_for(lambda: view.frame == 8, what="the view back on the frame B was pressed on")
        wait_for(lambda: f"run `{job.run_id}`" in view.w.track_info.content, what="the run's report")
        # After the last keyframe there is nothing to re-track towards: refused, said why.
        for _ in range(8):
            page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 16, what="frame 16")
        page.keyboard.press("b")
        page.get_by_text("no keyframe after frame 16").first.wait_for(timeout=UI_WAIT_MS)
        assert app.job() is job and len(s.runs(tid)) == 3
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_zoom_pan_follow_keys_and_drawing_while_zoomed(browser, tmp_path):
    """+ = - zoom about the view (the page turns them into viser hotkeys), 0 fits, Shift+arrows
    pan, F follows the box; a box dragged while zoomed lands on the image pixels under it."""
    from drotrack_annotate.ui.layout import image_to_screen as to_screen

    root = tmp_path / "z.session"
    seq = make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    s.retrack(tid, 0, preset="angular", direction="forward")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        page.keyboard.press("=")
        wait_for(lambda: view.zoom == pytest.approx(1.5), what="= zooms in")
        page.keyboard.press("+")
        wait_for(lambda: view.zoom == pytest.approx(2.25), what="+ zooms in")
        b0 = seq.boxes[0]
        assert view.centre == pytest.approx((b0.cx, b0.cy), abs=1.0)  # onto the box
        page.keyboard.press("-")
        wait_for(lambda: view.zoom == pytest.approx(1.5), what="- zooms out")
        page.keyboard.press("+")
        wait_for(lambda: view.shown_key[3].zoom == pytest.approx(2.25), what="zoomed picture shown")
        c0 = view.centre
        page.keyboard.press("Shift+ArrowRight")
        wait_for(lambda: view.centre[0] > c0[0] + 10, what="Shift+→ pans right")
        page.keyboard.press("Shift+ArrowDown")
        wait_for(lambda: view.centre[1] > c0[1] + 5, what="Shift+↓ pans down")
        # F follows the current box while stepping.
        page.keyboard.press("f")
        wait_for(lambda: view.follow and "follow" in view.w.status.content, what="F, said in the status line")
        for _ in range(3):
            page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 3 and view.shown_key[0] == 3, what="step while following")
        b1 = s.label(tid, 3).box
        win1 = view.shown_key[3]
        assert (win1.x0 + win1.w / 2, win1.y0 + win1.h / 2) == pytest.approx((b1.cx, b1.cy), abs=1.0)
        # Draw while zoomed: the box is where the zoomed picture showed it.
        win = view.shown_key[3]
        want = Box(win.x0 + win.w * 0.55, win.y0 + win.h * 0.5, win.w * 0.2, win.h * 0.25)  # clear of toasts
        (u0, v0), (u1, v1) = to_screen(win, want.x, want.y), to_screen(win, want.x2, want.y2)
        page.mouse.move(canvas["x"] + u0 * canvas["width"], canvas["y"] + v0 * canvas["height"])
        page.mouse.down()
        page.mouse.move(canvas["x"] + u1 * canvas["width"], canvas["y"] + v1 * canvas["height"], steps=6)
        page.mouse.up()
        wait_for(lambda: s.label(tid, 3).source is BoxSource.CORRECTED, what="the zoomed drag")
        assert s.label(tid, 3).box.as_tuple() == pytest.approx(want.as_tuple(), abs=0.5)
        # 0 fits the frame again.
        page.keyboard.press("0")
        wait_for(lambda: view.zoom == 1.0 and view.shown_key[3].zoom == 1.0, what="0 fits")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_the_mouse_wheel_zooms_at_the_cursor_and_keys_and_wheel_agree(browser, tmp_path):
    """viser sends no wheel events, but the page script catches the wheel over the frame and
    sends it with the cursor's place through the tab's hidden field: the image point under
    the cursor stays under it (zooming in and out, at any zoom), the wheel stops at the
    fitted frame, and keys and wheel go on from each other's zoom."""
    from drotrack_annotate.ui.layout import screen_to_image

    root = tmp_path / "w.session"
    seq = make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)

        def wheel_at(x: float, y: float, dy: float) -> tuple[float, float, tuple[float, float]]:
            """Wheel at page point (x, y): the cursor's (u, v) on the frame and the image point
            under it in the picture on screen before the wheel (the frame's image covers the canvas)."""
            r = canvas
            u, v = (x - r["x"]) / r["width"], (y - r["y"]) / r["height"]
            before = screen_to_image(view.shown_key[3], u, v)
            page.mouse.move(x, y)
            page.mouse.wheel(0, dy)
            return u, v, before

        def settled(z0: float, grew: bool) -> bool:
            z = view.zoom
            return ((z > z0 * 1.05) if grew else (z < z0 / 1.05)) and \
                view.shown_key[3].zoom == pytest.approx(z)

        # From the fitted view, at a point well away from the box and the middle.
        p0 = (150.0, 260.0)
        x, y = to_page(app, canvas, *p0)
        u, v, before = wheel_at(x, y, -300)
        assert before == pytest.approx(p0, abs=1.0)
        wait_for(lambda: settled(1.0, True), what="wheel up zooms in")
        assert screen_to_image(view.shown_key[3], u, v) == pytest.approx(before, abs=0.5)
        # Zoomed in, at another point, further in, then out again: the point stays put.
        for dy, grew in ((-400, True), (250, False)):
            z = view.zoom
            u, v, before = wheel_at(canvas["x"] + 0.7 * canvas["width"], canvas["y"] + 0.35 * canvas["height"], dy)
            wait_for(lambda: settled(z, grew), what=f"wheel {dy} zooms {'in' if grew else 'out'}")
            assert screen_to_image(view.shown_key[3], u, v) == pytest.approx(before, abs=0.5)
        # viser's camera never saw the wheel (the page script took it): no camera zoom echo.
        assert view.zoom == pytest.approx(view.shown_key[3].zoom)
        for _ in range(3):  # far past the fitted view: it stops there
            page.mouse.wheel(0, 3000)
        wait_for(lambda: view.zoom == 1.0 and view.shown_key[3].zoom == 1.0, what="wheel down fits")
        # Keys and wheel go on from each other.
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)  # keys to the canvas
        page.keyboard.press("=")
        wait_for(lambda: view.zoom == pytest.approx(1.5, rel=0.02), what="= zooms in")
        b0 = seq.boxes[0]
        assert view.centre == pytest.approx((b0.cx, b0.cy), abs=1.0)  # a key zooms onto the box
        wait_for(lambda: view.shown_key[3].zoom == pytest.approx(1.5, rel=0.02), what="= on screen")
        u, v, before = wheel_at(canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 2, -300)
        wait_for(lambda: settled(1.5, True), what="the wheel goes on from the key's zoom")
        assert screen_to_image(view.shown_key[3], u, v) == pytest.approx(before, abs=0.5)
        z = view.zoom
        page.keyboard.press("=")
        wait_for(lambda: view.zoom == pytest.approx(z * 1.5, rel=0.02), what="= goes on from the wheel's zoom")
        page.keyboard.press("0")
        wait_for(lambda: view.zoom == 1.0 and view.shown_key[3].zoom == 1.0, what="0 fits")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_a_key_right_after_a_project_session_switch_is_refused_until_its_frame_is_shown(browser, tmp_path):
    """``review PROJECT`` opening another session rebuilds each tab's GUI (viser unbinds the
    keys until it has applied the new one): with the new GUI held back on the server, the page
    is not ready and a key is refused with the message, not lost; once the new session's frame
    is shown the keys work, on the new session."""
    from drotrack_annotate import project as prj
    from drotrack_annotate.ui.project_panel import ProjectPanel
    from test_project_review import make_project

    root = tmp_path / "p"
    make_project(root)
    s = Session.open(prj.session_path(root, "A"), autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="dana")
    panel = ProjectPanel(app, root).attach()
    app.start()
    page = None
    held, release, build = threading.Event(), threading.Event(), app._build_gui

    def build_held(v):  # type: ignore[no-untyped-def]
        if panel.opened == 0 and Path(app.session.root).name == "B":  # the switch's rebuild
            held.set()
            release.wait(UI_WAIT_S)
        build(v)

    try:
        page, view, canvas = open_page(browser, app, [])
        app._build_gui = build_held  # type: ignore[method-assign]
        page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 1, what="a key before the switch works")
        try:
            panel.request(view, "B")
            wait_for(held.is_set, what="the switch to rebuild the tab's GUI")
            page.wait_for_function("!(" + PAGE_READY_JS + ")", timeout=UI_WAIT_MS)
            page.keyboard.press("End")
            page.wait_for_function("document.getElementById('drotrack-offline').textContent"
                                   ".includes('\u201cEnd\u201d was not sent')", timeout=UI_WAIT_MS)
        finally:
            release.set()
        wait_for(lambda: panel.opened == 1, what="B opened")
        wait_page_ready(page)
        assert page.locator("#drotrack-offline").is_hidden()
        assert view.frame == 0 and app.n == 20  # B, on its first frame: the End was not sent
        page.keyboard.press("End")
        wait_for(lambda: view.frame == 19 and view.shown_key[0] == 19, what="End works in B")
    finally:
        release.set()
        if page is not None:
            page.close()
        app.stop()
        panel.close()
        app.session.close()


def test_edit_in_place_drag_a_corner_or_an_edge_and_nudge_with_ctrl_arrows(browser, tmp_path):
    root = tmp_path / "e.session"
    make_ui_session(root, n=6)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    b = Box(200, 120, 80, 60)
    s.set_box(tid, 0, b, "carol")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)

        def drag(x0, y0, x1, y1):
            page.mouse.move(*to_page(app, canvas, x0, y0))
            page.mouse.down()
            page.mouse.move(*to_page(app, canvas, x1, y1), steps=6)
            page.mouse.up()

        # The bottom-right corner dragged out: the box grows from its top-left, not a new box.
        drag(b.x2, b.y2, 300, 200)
        wait_for(lambda: s.label(tid, 0).box.x2 > b.x2 + 10, what="corner resize")
        assert s.label(tid, 0).box.as_xyxy() == pytest.approx((200, 120, 300, 200), abs=1.0)
        # The left edge dragged left: only x moves.
        drag(200, 160, 170, 165)
        wait_for(lambda: s.label(tid, 0).box.x < 190, what="edge resize")
        assert s.label(tid, 0).box.as_xyxy() == pytest.approx((170, 120, 300, 200), abs=1.0)
        # Nudges: Ctrl+→ 1 px, Ctrl+Shift+↓ 10 px, each an undoable correction.
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        before = s.label(tid, 0).box
        page.keyboard.press("Control+ArrowRight")
        wait_for(lambda: s.label(tid, 0).box.x == pytest.approx(before.x + 1), what="Ctrl+→")
        page.keyboard.press("Control+Shift+ArrowDown")
        wait_for(lambda: s.label(tid, 0).box.y == pytest.approx(before.y + 10), what="Ctrl+Shift+↓")
        assert view.frame == 0  # nudging never steps the frame
        page.keyboard.press("Control+Z")
        wait_for(lambda: s.label(tid, 0).box.y == pytest.approx(before.y), what="undo the nudge")
        assert s.label(tid, 0).box.w == pytest.approx(before.w)
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_a_click_on_the_plot_seeks_and_the_marker_sits_at_the_frames_confidence(browser, tmp_path):
    root = tmp_path / "p.session"
    seq = make_ui_session(root, n=30)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    s.retrack(tid, 0, preset="angular", direction="forward")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        over = page.locator(".u-over").first
        over.wait_for(timeout=UI_WAIT_MS)
        over.scroll_into_view_if_needed()  # the plot sits below the buttons in the panel
        wait_for(lambda: (over.bounding_box() or {}).get("y", -1) >= 0, what="the plot in view")
        r = over.bounding_box()
        page.mouse.click(r["x"] + r["width"] * 20 / 29, r["y"] + r["height"] / 2)
        wait_for(lambda: view.frame == 20, what="the click on the plot to seek to frame 20")
        # The plot follows the seek with the other panels (once the reviewer pauses).
        marked = lambda: [i for i, v in enumerate(view.w.plot.data[-1]) if v >= 0]  # noqa: E731
        wait_for(lambda: marked() == [20], what="the plot's marker on frame 20")
        cur = view.w.plot.data[-1]
        conf = s.label(tid, 20).confidence
        assert cur[20] == pytest.approx(conf)
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_h_hides_the_panel_so_the_frame_takes_the_window_and_brings_it_back(browser, tmp_path):
    root = tmp_path / "h.session"
    make_ui_session(root, n=5)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        width = lambda: page.locator("canvas").first.bounding_box()["width"]  # noqa: E731
        w0 = width()
        page.keyboard.press("h")
        wait_for(lambda: width() > w0 + 100, what="the canvas widening")
        wait_for(lambda: abs(view.aspect - width() / page.locator("canvas").first.bounding_box()["height"]) < 0.01,
                 what="the frame re-letterboxed to the wider canvas")
        page.keyboard.press("h")
        wait_for(lambda: abs(width() - w0) < 2, what="the panel back")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


def test_the_timeline_shows_states_and_a_click_on_it_seeks(browser, tmp_path):
    from drotrack_annotate.ui.timeline import COLOURS

    root = tmp_path / "t.session"
    seq = make_ui_session(root, n=30)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    s.set_box(tid, 0, seq.boxes[0], "carol")
    s.retrack(tid, 0, preset="angular", direction="forward")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside)
        strip = view.w.timeline.image
        assert strip.shape[1] == 600 and tuple(strip[-1, 0]) == COLOURS["corrected"]
        img = page.locator("img[src^='blob:']:not(#drotrack-frame)").first  # not the frame's own img
        img.wait_for(timeout=UI_WAIT_MS)
        img.scroll_into_view_if_needed()
        wait_for(lambda: (img.bounding_box() or {}).get("y", -1) >= 0, what="the strip in view")
        r = img.bounding_box()
        page.mouse.click(r["x"] + r["width"] * 15.5 / 30, r["y"] + r["height"] / 2)
        wait_for(lambda: view.frame in (15, 16), what="the click on the timeline to seek")
        # An edit shows on the strip (through the plot's throttle).
        app.goto(view, 20)
        app.accept(view)
        wait_for(lambda: tuple(view.w.timeline.image[-1, 20 * 20 + 5]) == COLOURS["accepted"],
                 what="the strip follows the edit")
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []


@pytest.mark.parametrize("overlay", [True, False])
def test_the_frame_is_an_image_over_the_hidden_webgl_canvas_and_each_step_replaces_it(browser, tmp_path, overlay):
    """The page script shows each frame JPEG as an <img> covering viser's canvas exactly (the
    canvas hidden: no software-WebGL readback per frame); a step shows the next frame, with
    the box where the picture says. Off (window.drotrackFrameOverlay = false), viser's own
    WebGL background shows the same. Fails if viser stops handing the page its JPEG."""
    root = tmp_path / "o.session"
    seq = make_ui_session(root, n=6)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(label="object", reviewer="carol")
    for f in (0, 1):
        s.set_box(tid, f, seq.boxes[f], "carol")
    app = ReviewApp(s, port=0, reviewer="carol").start()
    outside: list[str] = []
    try:
        page, view, canvas = open_page(browser, app, outside,
                                       None if overlay else "window.drotrackFrameOverlay = false;")
        frame_img = page.locator("#drotrack-frame")
        if overlay:
            # Attached before the first JPEG has decoded (no layout box yet): wait until shown.
            frame_img.wait_for(state="visible", timeout=UI_WAIT_MS)
            r = frame_img.bounding_box()
            assert (r["x"], r["y"], r["width"], r["height"]) == pytest.approx(
                (canvas["x"], canvas["y"], canvas["width"], canvas["height"]), abs=0.5)
            assert page.evaluate("[...document.querySelectorAll('canvas')].some("
                                 "c => c.style.visibility === 'hidden')")
        else:
            assert frame_img.count() == 0
        wait_for(lambda: box_drawn_at(page, app, canvas, seq.boxes[0]), what="frame 0's box")
        src0 = frame_img.get_attribute("src") if overlay else None
        page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
        page.keyboard.press("ArrowRight")
        wait_for(lambda: view.frame == 1, what="the step")
        wait_for(lambda: box_drawn_at(page, app, canvas, seq.boxes[1]), what="frame 1's box on screen")
        if overlay:
            assert frame_img.get_attribute("src") != src0
        page.close()
    finally:
        app.stop()
        s.close()
    assert outside == []
