"""The review UI's parts on their own: the player's clock, when the panels follow a step, how
wide a frame is sent, the command table's wiring, the values a client sends; and, with a real
server and a scripted client, that a step sends the frame without the panels and the panels
follow from the ticker.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace

import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.session import Session
from drotrack_annotate.types import FrameState
from drotrack_annotate.ui.app import ReviewApp
from drotrack_annotate.ui.controls import COMMANDS, ControlPanel, parse_track
from drotrack_annotate.ui.display import PANEL_IDLE_S, PANEL_MAX_STALE_S, panels_due, send_width
from drotrack_annotate.ui.player import play_advance
from drotrack_annotate.ui.state import ClientView, int_in, run_id_of
from uikit import FakeClient, make_ui_session, token_query, wait_for


@contextmanager
def served(s: Session) -> Iterator[tuple[ReviewApp, ClientView]]:
    """A real review server on ``s`` with one connected client, once its first frame is shown;
    the client, server and session are closed after."""
    app = ReviewApp(s, port=0, reviewer="pat").start()
    c = FakeClient(app.port, query=token_query(app))
    try:
        yield app, wait_for(lambda: next((v for v in app.views() if v.shown_count), None), what="first frame")
    finally:
        c.close()
        app.stop()
        s.close()


# -- player --------------------------------------------------------------------------------
def test_playback_waits_for_the_next_frame_time():
    assert play_advance(10.0 + 0.02, 10.0, 30.0) == (0, 10.0)


def test_playback_steps_one_frame_on_time_and_keeps_the_clock_exact():
    n, last = play_advance(10.0 + 1 / 30 + 0.001, 10.0, 30.0)
    assert n == 1 and last == pytest.approx(10.0 + 1 / 30)


def test_late_playback_catches_up_by_whole_frames():
    n, last = play_advance(10.0 + 2.5 / 30, 10.0, 30.0)
    assert n == 2 and last == pytest.approx(10.0 + 2 / 30)


def test_playback_far_behind_restarts_its_clock_instead_of_racing():
    n, last = play_advance(12.0, 10.0, 30.0)
    assert n == 60 and last == 12.0


# -- the frame first, the panels when the reviewer pauses -------------------------------------
def test_no_panel_update_is_due_without_a_step():
    assert not panels_due(5.0, None, None)


def test_the_panels_follow_a_pause():
    due, late = 1.0 + PANEL_IDLE_S, 1.0 + PANEL_MAX_STALE_S
    assert not panels_due(1.0 + PANEL_IDLE_S / 2, due, late)
    assert panels_due(due, due, late)


def test_stepping_on_does_not_hold_the_panels_back_for_ever():
    # Every step pushes ``due`` on; ``late`` (set by the first step) still fires.
    late = 1.0 + PANEL_MAX_STALE_S
    now = late + 0.01
    assert panels_due(now, now + PANEL_IDLE_S, late)


@pytest.mark.parametrize("cap, canvas, want", [(None, 0, None), (None, 956, 956), (800, 956, 800),
                                               (2000, 956, 956), (640, 0, 640)])
def test_a_frame_is_sent_no_wider_than_the_canvas_or_the_cap(cap, canvas, want):
    assert send_width(cap, canvas) == want


# -- the command table ------------------------------------------------------------------------
class _Recorder:
    """Stands in for the app: every method call is recorded as (name, args)."""

    n = 50

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def __getattr__(self, name):
        return lambda *a: self.calls.append((name, a))


def test_every_command_has_one_key_and_does_what_its_label_says():
    keys = [(h.lower(), m) for _l, h, m, _k in COMMANDS]
    assert len(keys) == len(set(keys)), "two commands share a key"
    rec = _Recorder()
    view = SimpleNamespace(w=SimpleNamespace(play=SimpleNamespace(value=False)))
    actions = ControlPanel._actions(rec, view)
    assert set(actions) == {label for label, *_ in COMMANDS}
    want = {
        "Next frame": ("step", (view, 1)), "Previous frame": ("step", (view, -1)),
        "Last frame": ("goto", (view, 49)), "Mark absent": ("mark", (view, FrameState.ABSENT)),
        "Previous in review queue": ("next_in_queue", (view, -1)),
        "Nudge box up 10 px": ("nudge", (view, 0, -10)), "Pan left": ("pan", (view, -1, 0)),
        "Fit the frame": ("zoom", (view, 0.0)), "Cancel tracking": ("cancel_tracking", ()),
    }
    for label, call in want.items():
        rec.calls.clear()
        actions[label]()
        assert rec.calls == [call], label
    actions["Play / pause"]()
    assert view.w.play.value is True


@pytest.mark.parametrize("bad", ["", "object", "object -1", "object 1x", "none", "object 1234567890"])
def test_an_object_entry_that_is_not_one_is_refused(bad):
    with pytest.raises(InputError, match="unknown object"):
        parse_track(bad)


def test_object_entries_and_run_ids():
    assert parse_track("object 12") == 12
    assert run_id_of(SimpleNamespace(run_id="r-3")) == "r-3" and run_id_of("r-4") == "r-4"


@pytest.mark.parametrize("bad", [True, None, "3", math.nan, math.inf, -1, 11, 10.6])
def test_client_numbers_outside_the_range_or_not_numbers_are_refused(bad):
    with pytest.raises(InputError, match="frame"):
        int_in(bad, 0, 10, "frame")


def test_client_numbers_are_rounded_into_range():
    assert int_in(3.4, 0, 10, "frame") == 3 and int_in(10.4, 0, 10, "frame") == 10


def test_a_view_starts_fitted_on_frame_0_with_nothing_pending():
    v = ClientView(client=None, reviewer="r")
    assert (v.frame, v.zoom, v.panels_due, v.shown_key) == (0, 1.0, None, None)


# -- a real server: the step sends the frame, the ticker the panels -----------------------------
def test_a_step_sends_the_frame_and_the_panels_follow_from_the_ticker(tmp_path):
    root = tmp_path / "p.session"
    make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    with served(s) as (app, view):
        wait_for(lambda: view.panels_due is None, what="the first panels")
        calls: list[tuple[int, bool]] = []
        real = app._update_panels
        stepper = threading.get_ident()

        def spy(v, lab, diag, run_id):
            calls.append((lab.frame, threading.get_ident() == stepper))
            real(v, lab, diag, run_id)

        app._update_panels = spy
        sent = view.shown_count
        app.step(view, +1)
        # The frame went out in the step itself; its panels did not.
        assert view.shown_count == sent + 1 and view.shown_key[0] == 1
        assert (1, True) not in calls
        wait_for(lambda: (1, False) in calls, what="the ticker brings the panels up to date")
        wait_for(lambda: view.w.slider.value == 1 and "**Frame 1**" in view.w.status.content,
                 what="slider and status on the new frame")
        # A number typed into "Jump to frame" after a step survives the panels catching up.
        app.step(view, +1)
        assert view.w.jump.value == 2  # written with the step itself
        view.w.jump.value = 9  # as if typed
        wait_for(lambda: view.panels_due is None and "**Frame 2**" in view.w.status.content,
                 what="the panels caught up with the step")
        assert view.w.jump.value == 9
        # An action updates them at once (in the caller), not after a pause.
        calls.clear()
        app.new_track(view)
        assert (2, True) in calls


# -- the wheel, through the camera's orbit distance ----------------------------------------------
@pytest.mark.parametrize("d, want", [(5.0, 1.0), (2.5, 2.0), (6.0, 1.0), (5.0 / (1 + 1e-9), 1.0),
                                     (0.01, 16.0), (0.0, 1.0), (math.inf, 1.0)])
def test_the_cameras_distance_reads_as_a_zoom_from_fit_to_16x(d, want):
    from drotrack_annotate.ui.viewport import zoom_of_orbit

    assert zoom_of_orbit(5.0, d) == pytest.approx(want)


@pytest.mark.parametrize("zoom", [1.0, 1.5, 3.0, 16.0])
def test_a_keys_zoom_puts_the_camera_where_the_wheel_reads_the_same_zoom(zoom):
    from drotrack_annotate.ui.viewport import orbit_for_zoom, zoom_of_orbit

    assert zoom_of_orbit(5.2, orbit_for_zoom(5.2, zoom)) == pytest.approx(zoom)


def test_a_second_zoom_or_a_pan_before_the_first_zooms_picture_is_shown_keeps_the_box_in_view(tmp_path):
    """Under load a key can come before the picture of the previous one is on screen: zoom and
    pan go on from the view the reviewer asked for, not from the older picture still shown."""
    from drotrack_annotate.types import Box

    root = tmp_path / "z.session"
    make_ui_session(root, n=4)
    s = Session.open(root, autosave_s=None)
    tid = s.add_track(reviewer="pat")
    box = Box(100, 60, 40, 30)  # far from the frame's centre (320, 180)
    s.set_box(tid, 0, box, "pat")
    with served(s) as (app, view):
        fitted = view.shown_key
        app.zoom(view, 1.5)
        assert view.centre == (box.cx, box.cy)
        view.shown_key = fitted  # the 1.5x picture not on screen yet
        app.zoom(view, 1.5)
        assert view.zoom == pytest.approx(2.25) and view.centre == (box.cx, box.cy)
        zoomed = view.shown_key[3]
        view.shown_key = fitted
        app.pan(view, +1, 0)  # a quarter of the 2.25x view, from where it is
        assert view.centre == pytest.approx((box.cx + zoomed.w / 4, box.cy))


def test_the_panels_slider_write_never_navigates_or_deadlocks_when_the_frame_moved_meanwhile(tmp_path):
    """Another thread's goto can land between a refresh composing frame N and its panels
    writing the slider: the slider's on_update then saw the slider != view.frame and went back
    to N, re-entering refresh under its own render_lock (the review server hung)."""
    root = tmp_path / "d.session"
    make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    with served(s) as (app, view):
        # Another thread's goto lands while the panels write the slider (a callback that runs
        # first in the same write, as viser runs them in order, in the writer's thread).
        cbs = view.w.slider._impl.update_cb
        cbs.insert(0, lambda _ev: setattr(view, "frame", 9))
        with view.lock:
            view.frame = 4
        done = threading.Thread(target=lambda: app.refresh(view, force_panels=True), daemon=True)
        done.start()
        done.join(60)
        assert not done.is_alive(), "refresh deadlocked on its own render_lock"
        cbs.pop(0)
        assert view.frame == 9 and view.shown_key[0] == 4  # the panels' write did not navigate


# -- playback that skips rather than queues ----------------------------------------------------
def test_playback_renders_ahead_where_its_clock_will_be():
    from drotrack_annotate.ui.display import play_targets
    assert play_targets(10, 100, None, 30.0) == [11, 12, 13]  # unknown cost: the next frames
    assert play_targets(10, 100, 0.010, 30.0) == [11, 12, 13]  # fast: every frame
    # 100 ms a render at 30 fps: the clock is 3 frames on when it is done: render there.
    assert play_targets(10, 100, 0.100, 30.0) == [13, 14, 15]
    assert play_targets(98, 100, 0.100, 30.0) == [100]  # never past the last frame
    assert play_targets(100, 100, 0.01, 30.0) == [100]


def test_playback_draws_drafts_only_when_full_frames_take_too_long():
    from drotrack_annotate.ui.display import DRAFT_SHARE, use_draft
    assert not use_draft(None, 30.0)
    assert not use_draft(0.9 * DRAFT_SHARE / 30, 30.0)
    assert use_draft(1.1 * DRAFT_SHARE / 30, 30.0)
    assert not use_draft(1.1 * DRAFT_SHARE / 30, 10.0)  # the same machine keeps up at 10 fps
    # Two tabs playing on one worker: each render has half the time.
    assert use_draft(0.6 * DRAFT_SHARE / 30, 30.0, share=2.0)
    assert not use_draft(0.6 * DRAFT_SHARE / 30, 30.0, share=1.0)


# -- the page script's events (client-sent strings) ---------------------------------------------
@pytest.mark.parametrize("raw, want", [
    ("wheel 0.25 0.75 -300.0 7", ("wheel", 0.25, 0.75, -300.0)),
    ("wheel 0 1 1e9 8", ("wheel", 0.0, 1.0, 4000.0)),  # clipped
    ("hidden 1 9", ("hidden", True)),
    ("hidden 0 10", ("hidden", False)),
    ("wheel 1.5 0.5 10 1", None), ("wheel nan 0.5 10 1", None), ("wheel 0.5 0.5 inf 1", None),
    ("wheel 0.5 0.5 1", None), ("hidden yes 1", None), ("zoom 1 2 3 4", None), ("", None),
    (7, None), ("wheel " + "1" * 300, None), ("wheel a b c d", None),
])
def test_page_events_are_parsed_and_anything_else_is_ignored(raw, want):
    from drotrack_annotate.ui.viewport import parse_page_event
    assert parse_page_event(raw) == want


def test_playback_that_keeps_skipping_frames_is_told_apart_from_a_stray_skip():
    from drotrack_annotate.ui.display import DRAFT_SKIPPED, skipped_share
    avg = 0.0
    avg = skipped_share(avg, True)  # one frame skipped once (a hiccup)
    assert avg < DRAFT_SKIPPED
    for _ in range(5):
        avg = skipped_share(avg, False)
    for _ in range(2):  # every other frame skipped: the machine cannot keep up
        avg = skipped_share(avg, True)
        avg = skipped_share(avg, False)
    assert avg > DRAFT_SKIPPED
