"""Crash safety of the review server and the session files, concurrency, and the server's
security defaults.

* A correction made in the browser UI (a scripted viser websocket client, as a browser speaks
  it) and acknowledged (the UI re-rendered the frame) survives ``kill -9`` of the review
  server; the session reopens in a new server at once (the lock died with the process).
* Damaged session files: a truncated run file, a truncated ``annotations.mcap``, a run file
  left ``.part`` by a killed tracker and a torn journal line are read up to the damage, and
  the CLI says how many messages it recovered; a truncated ``frames.mcap`` is refused with
  one line naming the file.
* Two reviewers editing one session from two threads: every edit lands, each sees the
  other's, last writer wins per frame and the history keeps both.
* The server binds loopback by default, serves no file a client names, and beyond loopback
  warns and requires a token.
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from drotrack_annotate.cli import main
from drotrack_annotate.session import Session, UndoBlocked
from drotrack_annotate.store.annotations import ANNOTATIONS_FILE, EDITS_TOPIC, LABELS_TOPIC
from drotrack_annotate.store.runs import RUNS_DIR
from drotrack_annotate.store.salvage import scan
from drotrack_annotate.types import Box, BoxSource
from drotrack_annotate.ui.layout import image_to_screen, letterbox
from tests.sessionkit import make_session
from tests.uikit import UI_WAIT_S, FakeClient, make_ui_session, token_query, wait_for

CONSOLE = Path(sys.executable).with_name("drotrack-annotate")


# --------------------------------------------------------------------------------------------
# The review server, killed
# --------------------------------------------------------------------------------------------
class Server:
    """``drotrack-annotate review`` in a subprocess; ``url``/``port`` parsed from its output."""

    def __init__(self, session: Path, *extra: str) -> None:
        self.p = subprocess.Popen([str(CONSOLE), "review", str(session), "--port", "0", *extra],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        assert self.p.stdout is not None
        while True:
            line = self.p.stdout.readline()
            assert line, f"server exited: {self.p.wait()} {self.p.stderr.read() if self.p.stderr else ''}"
            self.lines.append(line)
            if line.startswith("Open "):
                self.url = line.split(" ", 1)[1].strip()
                break
        self.port = int(re.search(r":(\d+)/", self.url).group(1))  # type: ignore[union-attr]

    def stop(self, sig: int) -> tuple[int, str, str]:
        self.p.send_signal(sig)
        out, err = self.p.communicate(timeout=120)  # a hang, not a speed: the stop joins and saves
        return self.p.returncode, "".join(self.lines) + out, err


def listen_addresses(port: int) -> set[str]:
    """Local addresses with a listening TCP socket on ``port`` (from /proc/net/tcp{,6})."""
    out = set()
    for name in ("tcp", "tcp6"):
        try:
            rows = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, _remote, state = row.split()[1:4]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":  # 0A: LISTEN
                if name == "tcp":
                    out.add(".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0)))
                else:
                    out.add("::" if int(addr, 16) == 0 else addr)
    return out


def http_get(port: int, path: str) -> tuple[int, bytes]:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=UI_WAIT_S)
    try:
        c.putrequest("GET", path, skip_host=False, skip_accept_encoding=True)
        c.endheaders()
        r = c.getresponse()
        return r.status, r.read()
    finally:
        c.close()


def drag(client: FakeClient, width: int, height: int, box: Box) -> None:
    """A rect-select over ``box`` as a browser of the client's size reports it."""
    lb = letterbox(width, height, client.width / client.height)

    def screen(x: float, y: float) -> tuple[float, float]:
        u, v = image_to_screen(lb, x, y)
        return ((u * client.width + 0.5) / client.width, (v * client.height + 0.5) / client.height)

    client.rect(screen(box.x, box.y), screen(box.x2, box.y2))


def journal_ops(root: Path) -> list[dict]:
    p = root / "journal.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


def test_ui_correction_survives_kill_9_of_the_review_server(tmp_path: Path) -> None:
    root = tmp_path / "s.session"
    seq = make_ui_session(root, n=20)
    srv = Server(root, "--reviewer", "alice")
    try:
        # Security defaults, checked on the live server: loopback only ...
        assert listen_addresses(srv.port) == {"127.0.0.1"}, listen_addresses(srv.port)
        # ... and no path a client sends is ever opened on the server.
        for path in ("/../../../../etc/passwd", "/%2e%2e/%2e%2e/%2e%2e/etc/passwd", "/..%2f..%2f..%2fetc%2fpasswd",
                     "/?path=/etc/passwd", "//etc/passwd", f"/{root}/journal.jsonl"):
            _status, body = http_get(srv.port, path)
            assert b"root:" not in body and b'"op"' not in body, path
        c = FakeClient(srv.port, query=token_query(srv.url))  # the token is required by default
        try:
            # A drag before the server has built this client's view is ignored (as a browser's
            # would be): drag once the view is there, i.e. once its first frame has come.
            wait_for(lambda: c.frames, what="the client's first frame")
            box = Box(seq.boxes[0].x + 3, seq.boxes[0].y + 2, 61, 47)
            frames = c.frames
            drag(c, 640, 360, box)
            wait_for(lambda: any(r["op"] == "set_box" for r in journal_ops(root)), what="the edit journalled")
            # Acknowledged: the UI re-rendered the frame (with the box) after the journal line.
            wait_for(lambda: c.frames > frames, what="the UI's acknowledgement")
        finally:
            c.close()
        os.kill(srv.p.pid, signal.SIGKILL)
        srv.p.wait(timeout=30)
    finally:
        if srv.p.poll() is None:
            srv.p.kill()
            srv.p.wait()
    assert srv.p.returncode == -signal.SIGKILL
    assert (root / ".lock").exists()  # the killed process could not clean anything up
    # A new server opens the session at once (the kernel dropped the dead process's lock) --
    # beyond loopback this time: a warning, and clients need the token.
    srv2 = Server(root, "--host", "0.0.0.0", "--reviewer", "bob")
    try:
        token = re.search(r"token%3D([A-Za-z0-9_\-]+)", srv2.url)
        assert token and len(token.group(1)) >= 24, srv2.url
        stranger = FakeClient(srv2.port)
        assert stranger.closed.wait(UI_WAIT_S), "a client without the token is refused"
        friend = FakeClient(srv2.port, query="?token=" + token.group(1))
        wait_for(lambda: friend.received > 0, what="the token holder gets the UI")
        friend.close()
    finally:
        rc, out, err = srv2.stop(signal.SIGTERM)  # a service manager's stop: a clean save
    assert rc == 0, err
    assert "warning: listening on 0.0.0.0" in err and "Traceback" not in err
    assert "Saved" in out
    with Session.open(root, read_only=True, autosave_s=None) as s:
        (t,) = s.tracks()
        lab = s.label(t.track_id, 0)
        assert lab.source is BoxSource.CORRECTED and lab.reviewer == "alice"
        assert lab.box is not None and lab.box.as_tuple() == pytest.approx(box.as_tuple(), abs=0.05)
        assert [e.reviewer for e in s.history() if e.op == "set_box"] == ["alice"]
        assert s.pending_edits == 0, "the clean stop folded the journal"


# --------------------------------------------------------------------------------------------
# Damaged session files, read through the CLI
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60-frame session with one track, 3 keyframes and one tracking run; saved."""
    root, boxes = make_session(tmp_path_factory.mktemp("tracked") / "s.session", n=60)
    with Session.open(root, autosave_s=None) as s:
        t = s.add_track("boat", reviewer="ann")
        s.set_box(t, 0, boxes[0], reviewer="ann")
        s.retrack(t, 0, preset="angular")
        s.set_box(t, 30, boxes[30], reviewer="ann")
        s.accept(t, 40, reviewer="ann")
    return root


@pytest.fixture()
def copy(tracked: Path, tmp_path: Path) -> Path:
    root = tmp_path / "s.session"
    shutil.copytree(tracked, root)
    return root


def info_json(root: Path, caplog: pytest.LogCaptureFixture | None = None) -> tuple[dict, str]:
    """``info --json`` through CliRunner: the dict and the warnings the tool logged.

    (pytest captures log records itself, so the warnings are read from ``caplog``; the
    subprocess test below shows a user sees them on stderr.)
    """
    if caplog is not None:
        caplog.clear()
    r = CliRunner().invoke(main, ["info", str(root), "--json"])
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    return json.loads(r.stdout), "\n".join(rec.getMessage() for rec in caplog.records) if caplog else ""


def test_truncated_run_file_is_read_up_to_the_damage(copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    (run,) = sorted((copy / RUNS_DIR).glob("*.mcap"))
    full = scan(run)
    want, _ = info_json(copy)
    run.write_bytes(run.read_bytes()[: int(run.stat().st_size * 0.6)])
    got = scan(run)
    assert 0 < got.recovered < full.recovered and not got.complete
    d, err = info_json(copy, caplog)
    (r,) = d["labelling"]["runs"].values()
    assert r["recovered_messages"] == got.recovered  # says how many it recovered
    assert "damaged" in err and f"recovered {got.recovered} complete messages" in err
    # A user running the console script sees that line on stderr, and no traceback.
    p = subprocess.run([str(CONSOLE), "info", str(copy)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert f"recovered {got.recovered} complete messages" in p.stderr
    assert f"recovered_messages: {got.recovered}" in p.stdout
    # The labels (annotations.mcap) are not in the run file: nothing of them is lost.
    assert d["labelling"]["tracks"] == want["labelling"]["tracks"]
    assert d["labelling"]["keyframes"] == 3 and d["labelling"]["proposed"] == 60 - 3
    # The queue still works off the partial diagnostics.
    q = CliRunner().invoke(main, ["queue", str(copy), "--json"])
    assert q.exit_code == 0, q.output


def test_truncated_annotations_recover_every_complete_message(copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    ann = copy / ANNOTATIONS_FILE
    damaged = ann.read_bytes()[: int(ann.stat().st_size * 0.5)]
    ann.write_bytes(damaged)
    left = scan(ann)  # what survived whole (a zstd chunk torn anywhere is lost entirely)
    d, err = info_json(copy, caplog)
    m = re.search(r"recovered (\d+) of (\d+) labels and (\d+) of (\d+) history entries", err)
    assert m, err
    labels, edits = (int(m.group(1)), int(m.group(2))), (int(m.group(3)), int(m.group(4)))
    # Labels come in blocks of frames, edits in runs (JSON arrays): count what the messages hold.
    assert labels[0] == sum(len(rec["labels"]) for rec in left.json_on(LABELS_TOPIC))
    assert edits[0] == sum(len(json.loads(m.data)) for m in left.on(EDITS_TOPIC))
    assert labels[1] == 62 and edits[1] == 5
    assert labels[0] + edits[0] < labels[1] + edits[1]  # something was lost, and it says what
    # A writable open keeps the damaged original before any fold replaces it.
    with Session.open(copy, autosave_s=None) as s:
        assert any("original kept as" in w for w in s.warnings)
        s.set_box(1, 5, Box(3, 3, 20, 20), reviewer="ann")
    (kept,) = copy.glob("annotations.damaged-*.mcap")
    assert kept.read_bytes() == damaged
    with Session.open(copy, read_only=True, autosave_s=None) as s:
        assert s.label(1, 5).box == Box(3, 3, 20, 20) and not s.warnings  # the new fold is whole


def test_killed_run_part_file_is_recovered_on_open(copy: Path) -> None:
    (run,) = sorted((copy / RUNS_DIR).glob("*.mcap"))
    run_id = run.stem
    part = run.with_name(f".{run_id}.mcap.part")
    part.write_bytes(run.read_bytes()[: int(run.stat().st_size * 0.6)])  # as a killed tracker leaves it
    run.unlink()
    expect = scan(part).recovered
    with Session.open(copy, autosave_s=None):  # a writable open (review, track) recovers it
        pass
    assert not part.exists() and run.exists()
    d, _err = info_json(copy)
    r = d["labelling"]["runs"][run_id]
    assert r["cancelled"] is True and r["recovered_messages"] == expect > 0


def test_torn_journal_line_keeps_every_acknowledged_edit(copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    with Session.open(copy, autosave_s=None) as s:
        s.set_box(1, 50, Box(5, 5, 20, 20), reviewer="ann")
        # Leave the session as a crash would: journal not folded (skip close's save).
        s._release()
    with open(copy / "journal.jsonl", "ab") as fh:
        fh.write(b'{"v":1,"seq":99,"op":"set_b')  # a write torn by the crash, never acknowledged
    d, err = info_json(copy, caplog)
    assert "torn last line" in err
    assert d["labelling"]["unsaved_edits"] == 1 and d["labelling"]["keyframes"] == 4
    with Session.open(copy, autosave_s=None) as s:
        assert s.label(1, 50).box == Box(5, 5, 20, 20)
        s.set_box(1, 51, Box(6, 6, 20, 20), reviewer="ann")  # appends cleanly after the cut
    with Session.open(copy, read_only=True, autosave_s=None) as s:
        assert s.keyframes(1) == [0, 30, 40, 50, 51]
    assert (copy / "journal.jsonl.torn").read_bytes().startswith(b'{"v":1,"seq":99')


# --------------------------------------------------------------------------------------------
# Two reviewers at once
# --------------------------------------------------------------------------------------------
def test_two_reviewers_at_once_lose_nothing(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s.session", n=20)
    s = Session.open(root, autosave_s=0.01)  # folds run concurrently with the edits
    t = s.add_track("boat", reviewer="ann")
    seen: dict[str, list[int]] = {"ann": [], "bob": []}
    # Each reviewer's UI listens for changes; it must hear about the other's edits.
    for who in seen:
        s.subscribe(lambda tid, frames, who=who: seen[who].extend(frames))
    n_each = 60
    start = threading.Barrier(2)

    def work(who: str, dx: int) -> None:
        start.wait()
        for k in range(n_each):
            s.set_box(t, k % 10, Box(dx + k, 10, 20, 20), reviewer=who)  # frames 0..9: both edit them

    threads = [threading.Thread(target=work, args=("ann", 0)), threading.Thread(target=work, args=("bob", 100))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    edits = [e for e in s.history() if e.op == "set_box"]
    assert len(edits) == 2 * n_each  # no edit lost
    assert [e.seq for e in s.history()] == list(range(1, len(s.history()) + 1))
    for f in range(10):
        mine = [e for e in edits if e.frames == (f,)]
        assert {e.reviewer for e in mine} == {"ann", "bob"}  # the history keeps both
        assert s.label(t, f) == mine[-1].changes[0].after  # last writer wins
        assert s.label(t, f).reviewer == mine[-1].reviewer
    assert sorted(set(seen["ann"])) == sorted(set(seen["bob"])) == list(range(10))
    assert len(seen["ann"]) == len(seen["bob"]) == 2 * n_each  # everyone heard every edit
    # Undo is per reviewer: ann's undo takes back ann's newest edit, never bob's.
    ann_last = [e for e in edits if e.reviewer == "ann"][-1]
    f = ann_last.frames[0]
    label_before = s.label(t, f)
    if label_before.reviewer == "bob":  # bob wrote the frame after ann: her undo is refused, his box stays
        with pytest.raises(UndoBlocked, match="bob changed it since"):
            s.undo(reviewer="ann")
        assert s.label(t, f) == label_before
    else:
        assert s.undo(reviewer="ann")
        undo = s.history()[-1]
        assert undo.op == "undo" and undo.reviewer == "ann" and undo.target == ann_last.edit_id
        assert s.label(t, f) == ann_last.changes[0].before
    state = [s.label(t, i) for i in range(10)]
    n_hist = len(s.history())
    s.close()
    with Session.open(root, read_only=True, autosave_s=None) as r:
        assert [r.label(t, i) for i in range(10)] == state
        assert len(r.history()) == n_hist


def test_truncated_frames_file_says_what_is_intact_and_the_way_back(tmp_path: Path) -> None:
    from drotrack_annotate.store.frames import IMAGE_TOPIC
    from drotrack_annotate.synth import make_sequence, write_folder

    seq = make_sequence(40, 640, 360, 5)
    write_folder(iter(seq), tmp_path / "src", ".jpg", quality=97)  # ~5 MCAP chunks of frames
    root = tmp_path / "s.session"
    r = CliRunner().invoke(main, ["ingest", str(tmp_path / "src"), "-o", str(root)])
    assert r.exit_code == 0, r.output
    with Session.open(root, autosave_s=None) as s:
        t = s.add_track("car", reviewer="ann")
        s.set_box(t, 3, Box(100, 100, 40, 20), reviewer="ann")
        s.set_state(t, 30, "absent", reviewer="ann")
    frames = root / "frames.mcap"
    frames.write_bytes(frames.read_bytes()[: int(frames.stat().st_size * 0.6)])  # an interrupted copy
    intact = len(scan(frames).on(IMAGE_TOPIC))
    assert 0 < intact < 40
    r = CliRunner().invoke(main, ["info", str(root)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if x.startswith("Error:")]
    assert str(frames) in line and f"{intact} frames before the damage are intact" in line
    # The way back the message gives: re-ingest the source, copy the labelling files over.
    new = tmp_path / "new.session"
    assert CliRunner().invoke(main, ["ingest", str(tmp_path / "src"), "-o", str(new)]).exit_code == 0
    for name in ("annotations.mcap", "journal.jsonl", "runs"):
        src = root / name
        if src.is_dir():
            shutil.copytree(src, new / name)
        elif src.exists():
            shutil.copy2(src, new / name)
    with Session.open(new, read_only=True, autosave_s=None) as s:
        assert s.keyframes(1) == [3, 30] and s.label(1, 3).box == Box(100, 100, 40, 20)
