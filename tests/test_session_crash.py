"""kill -9 a real process mid-session: every acknowledged edit is there after reopening."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource
from tests.sessionkit import make_session

REPO = Path(__file__).resolve().parent.parent

# Edits frames in a loop, printing "ack <frame> <seq>" once each edit call has returned (the
# moment the UI would tell the reviewer it is saved). A fast autosave folds and truncates the
# journal concurrently, so the kill also lands inside folds.
_EDITOR = r"""
import sys
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box
s = Session.open(sys.argv[1], autosave_s=float(sys.argv[2]))
t = s.tracks()[0].track_id if s.tracks() else s.add_track("boat", reviewer="ann")
print("ready", flush=True)
for k in range(10**6):
    f = k % 40
    s.set_box(t, f, Box(1 + k % 50, 2, 10, 10), reviewer="ann")
    print("ack", f, s.last_seq, k, flush=True)
"""


def _run_and_kill(root: Path, acks_before_kill: int, autosave_s: float) -> list[tuple[int, int, int]]:
    p = subprocess.Popen([sys.executable, "-c", _EDITOR, str(root), str(autosave_s)], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    acks = []
    try:
        assert p.stdout is not None
        assert p.stdout.readline().strip() == "ready"
        while len(acks) < acks_before_kill:
            line = p.stdout.readline().split()
            assert line and line[0] == "ack", p.stderr.read() if p.stderr else ""
            acks.append((int(line[1]), int(line[2]), int(line[3])))
        os.kill(p.pid, signal.SIGKILL)  # right after an acknowledged edit
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    return acks


@pytest.mark.parametrize("autosave_s", [0.0, 0.02], ids=["journal-only", "folding-every-20ms"])
def test_kill_9_loses_no_acknowledged_edit(tmp_path: Path, autosave_s: float) -> None:
    root, _ = make_session(tmp_path / "s", n=40)
    acks = _run_and_kill(root, 150, autosave_s)
    last_frame, last_seq, last_k = acks[-1]
    with Session.open(root, autosave_s=None) as s:
        t = s.tracks()[0].track_id
        assert s.last_seq >= last_seq  # nothing acknowledged is lost (a later unacked one may be there)
        hist = [e for e in s.history() if e.op == "set_box"]
        seqs = [e.seq for e in s.history()]
        assert seqs == list(range(1, len(seqs) + 1))  # no edit applied twice, none skipped
        assert len(hist) >= last_k + 1
        # The last acknowledged edit is in the history as made, and its box is on its frame
        # unless a later (unacknowledged) edit of the loop rewrote that frame: the editor runs
        # on while this process reads its acks, and on a loaded machine it can be 40 edits
        # (one lap of the frames) ahead by the time the kill lands.
        acked = [e for e in hist if e.seq == last_seq]
        assert len(acked) == 1 and acked[0].frames == (last_frame,)
        assert acked[0].changes[0].after.box == Box(1 + last_k % 50, 2, 10, 10)
        if not [e for e in hist if e.frames == (last_frame,) and e.seq > last_seq]:
            lab = s.label(t, last_frame)
            assert lab.source is BoxSource.CORRECTED and lab.box == Box(1 + last_k % 50, 2, 10, 10)
        # Every frame edited holds the value of its newest edit in the history.
        for f in range(40):
            newest = [e for e in hist if e.frames == (f,)][-1]
            assert s.label(t, f) == newest.changes[0].after
    # And the session keeps working after the crash (lock released by the kernel).
    with Session.open(root, autosave_s=None) as s:
        s.set_box(1, 0, Box(5, 5, 5, 5))
