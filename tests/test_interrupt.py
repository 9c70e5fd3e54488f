"""Interrupting long work: Ctrl-C (SIGINT) keeps what was done, SIGKILL keeps what was there.

Real ``drotrack-annotate`` processes on a 3000-frame synthetic video, their stderr a
pseudo-terminal so tqdm draws its bar as for a user. The signal lands mid-work whatever the
machine's speed: each command runs with ``DROTRACK_TEST_PAUSE_AFTER_FRAME`` (the package's one
test hook, :mod:`drotrack_annotate.testhooks`), so it stops after that many frames, says so on
stderr and waits; the test sends the signal once it reads that line (watching the bar instead
raced a loaded machine: the run could end before the signal). Over an existing output with
``--force``:

* ``track`` (file mode) on SIGINT writes the frames tracked so far (exactly the boxes an
  uninterrupted run gives for them) and exits 130; on SIGKILL the previous file is intact.
* ``track SESSION`` on SIGINT finishes the run file (cancelled) and stores its proposals in
  the session; ``ingest --force`` and ``export --force`` on SIGINT or SIGKILL leave the
  previous session / export intact and readable.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import pty
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import cv2
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.params import preset
from drotrack_annotate.session import Session
from drotrack_annotate.testhooks import ENV as PAUSE_ENV
from drotrack_annotate.testhooks import MARKER as PAUSE_MARKER
from drotrack_annotate.store.runs import read_run
from drotrack_annotate.tracker.run import track_sequence
from drotrack_annotate.types import BoxSource, TrackStatus
from drotrack_annotate.video import open_source
from tests.sessionkit import moving_square

CONSOLE = Path(sys.executable).with_name("drotrack-annotate")
N = 3000
BOX = "9,47,28,28"  # the square's box on frame 0, 1-based (moving_square: x=8, y=46, 28x28)
_BAR = re.compile(rb"(\d+)/(\d+) \[")


@pytest.fixture(scope="module")
def long_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3000-frame 160x120 MJPG AVI of the moving square (a 60-frame loop)."""
    p = tmp_path_factory.mktemp("long") / "long.avi"
    frames, _ = moving_square(60, width=160, height=120)
    vw = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
    for i in range(N):
        vw.write(frames[i % 60])
    vw.release()
    return p


@pytest.fixture(scope="module")
def long_session(long_video: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The long video ingested once (tests work on copies)."""
    from drotrack_annotate.ingest import ingest

    root = tmp_path_factory.mktemp("long-session") / "long.session"
    ingest(long_video, root)
    return root


_running: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_paused_leftover():
    """A failed test must not leave a paused child waiting forever for its signal."""
    yield
    while _running:
        p = _running.pop()
        if p.poll() is None:
            p.kill()
            p.wait(timeout=60)


class Proc:
    """A console-script run whose stderr is a pty (so tqdm draws), read as it goes.

    ``pause_after``: the run stops after that many frames until it gets a signal.
    """

    def __init__(self, args: list[str], cwd: Path, pause_after: int | None = None) -> None:
        master, slave = pty.openpty()
        # A 0x0 terminal makes tqdm draw an empty bar: give it 200 columns like a real one.
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 200, 0, 0))
        env = {k: v for k, v in os.environ.items() if k != PAUSE_ENV}
        if pause_after is not None:
            env[PAUSE_ENV] = str(pause_after)
        # Ctrl-C as a user's terminal delivers it: a suite started in the background (`cmd &`
        # in a script, nohup, some CI runners) passes SIGINT on as *ignored*, and a child that
        # ignores it would just finish its work.
        self.p = subprocess.Popen([str(CONSOLE), *args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                  stderr=slave, cwd=cwd, env=env,
                                  preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        _running.append(self.p)
        os.close(slave)
        self.master = master
        self.err = b""

    def _pump(self, timeout: float) -> None:
        r, _, _ = select.select([self.master], [], [], timeout)
        if r:
            try:
                self.err += os.read(self.master, 65536)
            except OSError:  # EIO: the child closed its end
                time.sleep(timeout)

    def done_frames(self) -> int:
        m = _BAR.findall(self.err)
        return int(m[-1][0]) if m else 0

    def wait_paused(self, frames: int, timeout: float = 300.0) -> None:
        """Until the run says it paused after ``frames`` frames (the timeout only ends a hang)."""
        marker = f"{PAUSE_MARKER} {frames}\n".encode()
        end = time.monotonic() + timeout
        while marker not in self.err.replace(b"\r\n", b"\n"):
            assert self.p.poll() is None, f"exited before pausing ({self.p.returncode}): {self.err[-2000:]!r}"
            assert time.monotonic() < end, f"never paused after {frames} frames: {self.err[-2000:]!r}"
            self._pump(0.05)

    def signal_and_wait(self, sig: int) -> tuple[int, str, str]:
        self.p.send_signal(sig)
        out, _ = self.p.communicate(timeout=120)
        while True:
            r, _, _ = select.select([self.master], [], [], 0.1)
            if not r:
                break
            try:
                chunk = os.read(self.master, 65536)
            except OSError:
                break
            if not chunk:
                break
            self.err += chunk
        os.close(self.master)
        return self.p.returncode, out.decode(), self.err.decode(errors="replace")


def sha(p: Path) -> str:
    return hashlib.sha1(p.read_bytes()).hexdigest()


def tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): sha(p) for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".lock"}


# --------------------------------------------------------------------------------------------
def test_sigint_track_writes_the_frames_done(long_video: Path, tmp_path: Path) -> None:
    out = tmp_path / "boxes.txt"
    out.write_text("previous\n")
    pr = Proc(["track", str(long_video), "--box", BOX, "--preset", "angular", "-o", str(out), "--force"], tmp_path,
              pause_after=200)
    pr.wait_paused(200)
    assert out.read_text() == "previous\n", "nothing written before the end"
    rc, _out, err = pr.signal_and_wait(signal.SIGINT)
    assert rc == 130, err
    assert "Traceback" not in err
    assert "interrupted: wrote the 200 frames done of 3000" in err, err
    boxes = boxio.read_boxes(out)
    assert len(boxes) == 200
    # Exactly what an uninterrupted run gives for those frames (the tracker is deterministic).
    ref = []
    with open_source(long_video) as src:
        for i, res in track_sequence(src, boxio.parse_box(BOX), preset("angular"), 0):
            ref.append(res.box if res.status is not TrackStatus.LOST else None)
            if len(ref) == len(boxes):
                break
    assert [boxio.format_box(b) for b in boxes] == [boxio.format_box(b) for b in ref]


def test_sigkill_track_keeps_the_previous_output(long_video: Path, tmp_path: Path) -> None:
    out = tmp_path / "boxes.txt"
    out.write_text("1,2,3,4\n")
    pr = Proc(["track", str(long_video), "--box", BOX, "--preset", "angular", "-o", str(out), "--force"], tmp_path,
              pause_after=200)
    pr.wait_paused(200)
    rc, _, _ = pr.signal_and_wait(signal.SIGKILL)
    assert rc == -signal.SIGKILL
    assert out.read_text() == "1,2,3,4\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["boxes.txt"], "no temporary file left"


def test_sigint_track_session_keeps_the_proposals(long_session: Path, tmp_path: Path) -> None:
    root = tmp_path / "long.session"
    shutil.copytree(long_session, root)
    pr = Proc(["track", str(root), "--box", BOX, "--preset", "angular"], tmp_path, pause_after=200)
    pr.wait_paused(200)
    rc, _out, err = pr.signal_and_wait(signal.SIGINT)
    assert rc == 130, err
    assert "Traceback" not in err
    runs = sorted((root / "runs").glob("*.mcap"))
    assert len(runs) == 1 and not list((root / "runs").glob(".*.part")), "the run file is finished"
    run = read_run(runs[0])
    assert run.info.cancelled and run.info.complete
    assert len(run.proposals) == 200, "the frames tracked before Ctrl-C, not one more or less"
    # The proposals are in the session (saved: the session opens read-only with them).
    with Session.open(root, read_only=True, autosave_s=None) as s:
        assert s.pending_edits == 0, "Ctrl-C folded the journal into annotations.mcap"
        (t,) = s.tracks()
        labs = s.labels(t.track_id)
        assert labs[0].source is BoxSource.CORRECTED
        proposed = [lab.frame for lab in labs if lab.source is BoxSource.PROPOSAL]
        assert proposed == list(range(1, len(run.proposals) + 1))
        assert all(lab.run_id == run.info.run_id for lab in labs[1 : len(proposed) + 1])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_interrupted_ingest_force_keeps_the_previous_session(long_video: Path, tmp_path: Path, sig: int) -> None:
    from drotrack_annotate.ingest import ingest

    root = tmp_path / "s.session"
    small = tmp_path / "small"
    small.mkdir()
    frames, _ = moving_square(5)
    for i, f in enumerate(frames):
        cv2.imwrite(str(small / f"{i:03d}.jpg"), f)
    ingest(small, root)
    with Session.open(root, autosave_s=None) as s:  # a labelled session: its labels must survive
        t = s.add_track("boat", reviewer="ann")
        s.set_box(t, 2, boxio.parse_box("3,4,20,20"), reviewer="ann")
    before = tree(root)
    pr = Proc(["ingest", str(long_video), "-o", str(root), "--force", "--discard-labels"], tmp_path, pause_after=300)
    pr.wait_paused(300)  # mid-write: the new session is being built in a hidden sibling folder
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".s.session")], "the hidden build folder exists"
    rc, _out, err = pr.signal_and_wait(sig)
    assert rc == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    assert "Traceback" not in err
    assert tree(root) == before, "the previous session is untouched"
    with Session.open(root, read_only=True, autosave_s=None) as s:
        assert len(s) == 5 and s.label(1, 2).source is BoxSource.CORRECTED
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".s.session")]
    if sig == signal.SIGINT:
        assert leftovers == [], "Ctrl-C cleans its temporary folder up"
    else:
        assert len(leftovers) <= 1  # SIGKILL cannot clean up: one hidden .ingest- folder may stay


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_interrupted_export_force_keeps_the_previous_export(long_session: Path, tmp_path: Path, sig: int) -> None:
    from click.testing import CliRunner

    from drotrack_annotate.cli import main
    root = tmp_path / "long.session"
    shutil.copytree(long_session, root)
    with Session.open(root, autosave_s=None) as s:
        t = s.add_track("boat", reviewer="ann")
        s.set_box(t, 0, boxio.parse_box(BOX), reviewer="ann")
    out = tmp_path / "Seq"
    r = CliRunner().invoke(main, ["export", str(root), "-f", "otb", "-o", str(out), "--with-frames"])
    assert r.exit_code == 0, r.output
    before = tree(out)
    with Session.open(root, autosave_s=None) as s:  # the next export would differ
        s.set_box(1, 0, boxio.parse_box("20,40,30,30"), reviewer="ann")
    pr = Proc(["export", str(root), "-f", "otb", "-o", str(out), "--with-frames", "--force"], tmp_path, pause_after=300)
    pr.wait_paused(300)
    (staging,) = [p for p in out.iterdir() if p.name.startswith(".Seq.")]
    assert sum(1 for _ in staging.rglob("*.jpg")) == 300, "mid-write: 300 frames staged"
    rc, _out, err = pr.signal_and_wait(sig)
    assert rc == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    assert "Traceback" not in err
    visible = {k: v for k, v in tree(out).items() if not k.startswith(".")}
    assert visible == before, "the previous export is intact"
    assert len(boxio.read_boxes(out / "groundtruth_rect.txt")) == N
    hidden = [p.name for p in out.iterdir() if p.name.startswith(".")]
    if sig == signal.SIGINT:
        assert hidden == [], "Ctrl-C cleans its staging folder up"


def test_the_pause_hook_arms_only_on_a_positive_integer(monkeypatch: pytest.MonkeyPatch) -> None:
    """Outside the tests nothing pauses: unset, empty, garbage or 0 never block."""
    from drotrack_annotate import testhooks

    for value in (None, "", "0", "-3", "1e3", "yes", " 5"):
        if value is None:
            monkeypatch.delenv(PAUSE_ENV, raising=False)
        else:
            monkeypatch.setenv(PAUSE_ENV, value)
        for done in (0, 1, 3, 5, 1000):
            testhooks.pause_point(done)  # would block forever if armed
    monkeypatch.setenv(PAUSE_ENV, "5")
    assert testhooks._armed_frame() == 5


def test_the_pause_hook_wakes_when_another_thread_gets_the_signal(tmp_path: Path) -> None:
    """A process-directed Ctrl-C may land on any thread (ingest decodes frames on workers).

    Here a worker thread raises SIGINT at itself, the worst case the kernel can pick: the paused
    main thread must still wake and raise KeyboardInterrupt. (The hook once waited in sigwait()
    under a main-thread-only mask; a signal taken by a decode worker left it waiting forever, and
    ``ingest --force`` timed out in CI.)
    """
    script = tmp_path / "child.py"
    script.write_text(
        "import signal, sys, threading, time\n"
        "from drotrack_annotate import testhooks\n"
        "def worker():\n"
        "    time.sleep(0.5)\n"
        "    signal.raise_signal(signal.SIGINT)  # delivered to this thread, not the main one\n"
        "threading.Thread(target=worker, daemon=True).start()\n"
        "try:\n"
        "    testhooks.pause_point(3)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted')\n"
        "    sys.exit(7)\n"
        "print('not paused')\n")
    env = {**os.environ, PAUSE_ENV: "3"}
    p = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=60,
                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert p.returncode == 7 and p.stdout == "interrupted\n", (p.returncode, p.stdout, p.stderr)
    assert f"{PAUSE_MARKER} 3" in p.stderr
