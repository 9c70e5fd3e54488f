"""Every labelling hotkey, pressed in a real headless Chromium, changes the session as it says.

One real review server on a 40-frame synthetic session (exact ground truth), one browser tab.
Each test presses one key (or a pair) and waits for the session itself -- the library state the
key must change, read back, and where it matters the files on disk -- never for a delay. The
keys build on each other as a reviewer would use them: the first box, T, Esc, A, R, O/P/X,
Ctrl+Z/Ctrl+Y, PgUp/PgDn, C, S. (Q, the review queue, is tested with the queue's UI.)
"""

from __future__ import annotations

import hashlib
import shutil
import threading
from pathlib import Path

import pytest

from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameState
from drotrack_annotate.ui.app import ReviewApp
from drotrack_annotate.ui.layout import image_to_screen, letterbox
from conftest import CHROMIUM
from uikit import JOB_WAIT_S, UI_WAIT_MS, make_ui_session, open_page, wait_for

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium"),
]
N = 40
REVIEWER = "dana"


class UI:
    """The server, its session, and one connected tab with the object's first box drawn."""

    def __init__(self, browser, root: Path) -> None:  # type: ignore[no-untyped-def]
        self.root = root
        self.seq = make_ui_session(root, n=N)
        self.s = Session.open(root, autosave_s=None)
        self.app = ReviewApp(self.s, port=0, reviewer=REVIEWER).start()
        # The app's own URL (it carries whatever the server needs), once the tab can act.
        self.page, self.view, self.canvas = open_page(browser, self.app, [])

    @property
    def tid(self) -> int:
        return self.s.tracks()[0].track_id

    def to_page(self, x: float, y: float) -> tuple[float, float]:
        lb = letterbox(self.app.width, self.app.height, self.canvas["width"] / self.canvas["height"])
        u, v = image_to_screen(lb, x, y)
        return self.canvas["x"] + u * self.canvas["width"], self.canvas["y"] + v * self.canvas["height"]

    def drag(self, box: Box) -> None:
        x0, y0 = self.to_page(box.x, box.y)
        x1, y1 = self.to_page(box.x2, box.y2)
        self.page.mouse.move(x0, y0)
        self.page.mouse.down()
        self.page.mouse.move(x1, y1, steps=6)
        self.page.mouse.up()

    def press(self, key: str) -> None:
        """A key with the frame focused (a click in the letterbox bar draws nothing)."""
        x, y = self.canvas["x"] + 20, self.canvas["y"] + self.canvas["height"] - 20
        self.page.mouse.click(x, y)
        self.page.keyboard.press(key)

    def goto(self, frame: int) -> None:
        """By hotkeys only: Home, then → as often as needed."""
        self.press("Home")
        wait_for(lambda: self.view.frame == 0, what="Home")
        for _ in range(frame):
            self.page.keyboard.press("ArrowRight")
        wait_for(lambda: self.view.frame == frame, what=f"frame {frame}")

    def finished_job(self, from_frame: int):  # type: ignore[no-untyped-def]
        job = wait_for(lambda: (j := self.app.job()) is not None and j.from_frame == from_frame and j.finished and j,
                       timeout=JOB_WAIT_S, what=f"the tracking job from frame {from_frame} to end")
        assert job.error is None, job.error
        return job

    def run_info(self, run_id: str):  # type: ignore[no-untyped-def]
        return next(r for r in self.s.runs(self.tid) if r.run_id == run_id)

    def on_disk(self) -> Session:
        return Session.open(self.root, read_only=True, autosave_s=None)


@pytest.fixture(scope="module")
def ui(browser, tmp_path_factory):  # type: ignore[no-untyped-def]
    u = UI(browser, tmp_path_factory.mktemp("hotkeys") / "k.session")
    u.drag(u.seq.boxes[0])
    wait_for(lambda: u.s.tracks() and u.s.keyframes(u.s.tracks()[0].track_id) == [0], what="the first box")
    yield u
    u.page.close()
    u.app.stop()
    u.s.close()


def test_t_tracks_forward_and_the_proposals_appear(ui: UI) -> None:
    ui.press("T")
    job = ui.finished_job(0)
    info = ui.run_info(job.run_id)
    assert not info.cancelled and info.from_frame == 0 and info.frames == N - 1
    with ui.on_disk() as d:
        labs = d.labels(ui.tid)
        assert [lab.frame for lab in labs if lab.source is BoxSource.PROPOSAL] == list(range(1, N))
        assert all(lab.run_id == job.run_id for lab in labs[1:])
    # The proposals follow the synthetic target (exact ground truth): the run really tracked.
    assert box_iou(labs[1].box, ui.seq.boxes[1]) > 0.5


def test_esc_cancels_a_running_track(ui: UI, monkeypatch: pytest.MonkeyPatch) -> None:
    """The run is held on frame 12 until Esc has reached the job, so the test never races the
    tracker; with a Cancel that did nothing the run would go on to the last frame."""
    hold_at, reached, release = 12, threading.Event(), threading.Event()
    plain = ui.s.frames.frame
    tracking_threads = {"frame-read-ahead", "review-track"}

    def gated(i: int):  # type: ignore[no-untyped-def]
        if i == hold_at and threading.current_thread().name in tracking_threads and not release.is_set():
            reached.set()
            release.wait(JOB_WAIT_S)
        return plain(i)

    monkeypatch.setattr(ui.s.frames, "frame", gated)
    previous = ui.s.label(ui.tid, 30).run_id
    ui.goto(0)
    ui.press("T")
    wait_for(reached.is_set, timeout=JOB_WAIT_S, what="the run to reach frame 12")
    job = ui.app.job()
    assert not job.finished
    ui.page.keyboard.press("Escape")
    try:
        wait_for(job.cancel.is_set, what="Esc to cancel the job")
    finally:
        release.set()
    job = ui.finished_job(0)
    info = ui.run_info(job.run_id)
    assert info.cancelled
    assert 0 < info.frames < hold_at, "the run stopped where it was cancelled"
    assert ui.s.label(ui.tid, 30).run_id == previous, "frames it never reached keep the earlier run"
    assert ui.s.label(ui.tid, 1).run_id == job.run_id


def test_a_accepts_the_proposal(ui: UI) -> None:
    ui.goto(5)
    before = ui.s.label(ui.tid, 5)
    assert before.source is BoxSource.PROPOSAL
    ui.press("A")
    wait_for(lambda: ui.s.label(ui.tid, 5).source is BoxSource.ACCEPTED, what="A")
    with ui.on_disk() as d:
        lab = d.label(ui.tid, 5)
    assert lab.reviewer == REVIEWER and lab.box == before.box and 5 in ui.s.keyframes(ui.tid)


def test_r_retracks_from_the_current_keyframe(ui: UI) -> None:
    ui.goto(5)
    old = {f: ui.s.label(ui.tid, f).run_id for f in range(1, N)}
    ui.press("R")
    job = ui.finished_job(5)
    info = ui.run_info(job.run_id)
    assert info.from_frame == 5 and not info.cancelled
    assert all(ui.s.label(ui.tid, f).run_id == job.run_id for f in range(6, N)), "everything after 5 re-proposed"
    assert all(ui.s.label(ui.tid, f).run_id == old[f] for f in range(1, 5)), "nothing before 5 touched"
    assert ui.s.label(ui.tid, 5).source is BoxSource.ACCEPTED


@pytest.mark.parametrize(("key", "frame", "state"), [("O", 26, FrameState.OCCLUDED), ("X", 27, FrameState.ABSENT)])
def test_o_and_x_set_the_frame_state(ui: UI, key: str, frame: int, state: FrameState) -> None:
    ui.goto(frame)
    box = ui.s.label(ui.tid, frame).box
    ui.press(key)
    wait_for(lambda: ui.s.label(ui.tid, frame).state is state, what=key)
    with ui.on_disk() as d:
        lab = d.label(ui.tid, frame)
    assert lab.state is state and lab.reviewer == REVIEWER
    # Occluded keeps the box (the object is there, hidden); absent has none.
    assert lab.box == (box if state is FrameState.OCCLUDED else None)


def test_p_marks_an_occluded_frame_present_again(ui: UI) -> None:
    ui.goto(26)
    assert ui.s.label(ui.tid, 26).state is FrameState.OCCLUDED
    box = ui.s.label(ui.tid, 26).box
    ui.press("P")
    wait_for(lambda: ui.s.label(ui.tid, 26).state is FrameState.PRESENT, what="P")
    assert ui.s.label(ui.tid, 26).box == box


def test_ctrl_z_undoes_and_ctrl_y_redoes(ui: UI) -> None:
    ui.goto(28)
    proposal = ui.s.label(ui.tid, 28)
    ui.press("X")
    wait_for(lambda: ui.s.label(ui.tid, 28).state is FrameState.ABSENT, what="X")
    ui.press("Control+Z")
    wait_for(lambda: ui.s.label(ui.tid, 28).state is FrameState.PRESENT, what="Ctrl+Z")
    lab = ui.s.label(ui.tid, 28)
    assert lab.source is BoxSource.PROPOSAL and lab.box == proposal.box and lab.run_id == proposal.run_id
    ui.press("Control+Y")
    wait_for(lambda: ui.s.label(ui.tid, 28).state is FrameState.ABSENT, what="Ctrl+Y")
    with ui.on_disk() as d:
        assert d.label(ui.tid, 28).state is FrameState.ABSENT and d.label(ui.tid, 28).box is None


def test_pgdn_and_pgup_go_to_the_next_and_previous_keyframe(ui: UI) -> None:
    keys = ui.s.keyframes(ui.tid)
    assert len(keys) >= 3, keys  # 0, 5 and the frames marked above
    ui.goto(keys[1] + 1)
    expect = [k for k in keys if k > keys[1] + 1]
    for k in expect:
        ui.press("PageDown")
        wait_for(lambda k=k: ui.view.frame == k, what=f"PgDn to keyframe {k}")
    for k in reversed(keys[:-1]):
        ui.press("PageUp")
        wait_for(lambda k=k: ui.view.frame == k, what=f"PgUp to keyframe {k}")
    assert ui.view.frame == 0


def test_c_asks_for_the_corrected_box_and_changes_nothing(ui: UI) -> None:
    ui.goto(10)
    edits = len(ui.s.history())
    ui.press("C")
    ui.page.get_by_text("Drag the corrected box").first.wait_for(timeout=UI_WAIT_MS)
    assert len(ui.s.history()) == edits and ui.s.label(ui.tid, 10).source is BoxSource.PROPOSAL


def test_s_saves_into_annotations_mcap(ui: UI, tmp_path: Path) -> None:
    assert ui.s.pending_edits > 0  # the edits above are only in the journal so far
    ann = ui.root / "annotations.mcap"
    before = hashlib.sha1(ann.read_bytes()).hexdigest() if ann.exists() else None
    ui.press("S")
    wait_for(lambda: ui.s.pending_edits == 0, what="S")
    assert hashlib.sha1(ann.read_bytes()).hexdigest() != before
    # annotations.mcap alone (no journal beside it) holds every edit made with the keys.
    copy = tmp_path / "copy.session"
    copy.mkdir()
    for name in ("frames.mcap", "annotations.mcap"):
        shutil.copy2(ui.root / name, copy / name)
    with Session.open(copy, read_only=True, autosave_s=None) as d:
        assert d.label(ui.tid, 5).source is BoxSource.ACCEPTED
        assert d.label(ui.tid, 27).state is FrameState.ABSENT
        assert d.label(ui.tid, 28).state is FrameState.ABSENT
