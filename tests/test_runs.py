"""Run files: readable by mcap's own readers, timestamps equal to the frames', salvage."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.reader import NonSeekingReader, SeekingReader

from drotrack_annotate.errors import StoreError
from drotrack_annotate.session import Session
from drotrack_annotate.store import runs as runs_mod
from drotrack_annotate.store.frames import frame_time_ns
from drotrack_annotate.store.runs import read_run, recover_partial, run_path
from drotrack_annotate.store.salvage import scan
from tests.sessionkit import make_session


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory):
    root, boxes = make_session(tmp_path_factory.mktemp("runs") / "s", n=30, fps=29.97)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, boxes[0])
        run_id = s.retrack(t, 0, preset="angular")
    return root, run_id


def test_run_file_read_by_mcap_readers_with_frame_timestamps(tracked) -> None:
    root, run_id = tracked
    path = run_path(root, run_id)
    with open(root / "frames.mcap", "rb") as fh:
        frame_times = {m.sequence: m.log_time for _s, _c, m in SeekingReader(fh).iter_messages(topics=["/camera/image/compressed"])}
    with open(path, "rb") as fh:
        r = SeekingReader(fh)
        summary = r.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert "foxglove.ImageAnnotations" in schemas and "drotrack.Diagnostics" in schemas
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["drotrack.run"]["format_version"] == "1" and meta["drotrack.run"]["preset"] == "angular"
        assert json.loads(meta["drotrack.run"]["params"])["name"] == "angular"
        assert meta["drotrack.run.end"]["cancelled"] == "false"
        anns = list(r.iter_messages(topics=["/drotrack/annotations"]))
    assert len(anns) == 29
    for _schema, _ch, m in anns:
        # Foxglove "sync annotations" needs the image's exact timestamp, in the message too.
        assert m.log_time == frame_times[m.sequence] == frame_time_ns(m.sequence, 29.97)
        msg = ImageAnnotations.FromString(m.data)
        ts = msg.points[0].timestamp
        assert ts.seconds * 10**9 + ts.nanos == m.log_time and len(msg.points[0].points) == 4
    with open(path, "rb") as fh:
        topics = [ch.topic for _s, ch, _m in NonSeekingReader(fh).iter_messages()]
    assert topics.count("/drotrack/diagnostics") == 29 and topics.count("/drotrack/proposals") == 29
    d = read_run(path).diagnostics[10][0]
    assert {"corners", "flow", "correction", "fcm", "scaling", "confidence", "timing"} <= set(d)
    assert d["direction"] == "forward" and d["since_init"] == 10


def test_truncated_run_recovers_complete_messages(tracked, tmp_path: Path) -> None:
    root, run_id = tracked
    data = run_path(root, run_id).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with open(cut, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - mcap raises assorted types
        SeekingReader(fh).get_summary()
    rd = read_run(cut)
    assert not rd.info.complete and rd.info.recovered and 0 < rd.info.recovered < scan(run_path(root, run_id)).recovered
    assert rd.warnings and "recovered" in rd.warnings[0]
    assert rd.info.run_id == run_id  # the metadata written first survived


def test_newer_run_format_refused(tracked, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root, run_id = tracked
    from drotrack_annotate.store import mcapio

    p = tmp_path / "new.mcap"
    with open(p, "wb") as fh:
        w = mcapio.open_writer(fh)
        mcapio.add_kind_metadata(w, runs_mod.RUN_KIND, 2, {"run_id": "x"})
        w.finish()
    with pytest.raises(StoreError, match="newer"):
        read_run(p)


_KILL_MID_RUN = r"""
import os, sys, threading
from drotrack_annotate.session import Session
s = Session.open(sys.argv[1], autosave_s=None)
t = s.add_track()
s.set_box(t, 0, __import__("tests.sessionkit", fromlist=["x"]).moving_square(1)[1][0])
def on_prop(frame, lab):
    if frame == 60:
        os._exit(9)   # killed outright mid-run: no finish, no rename
s.retrack(t, 0, preset="angular", on_proposal=on_prop)
"""


def test_killed_run_is_salvaged_on_open(tmp_path: Path) -> None:
    root, _ = make_session(tmp_path / "s", n=80)
    r = subprocess.run([sys.executable, "-c", _KILL_MID_RUN, str(root)], cwd=Path(__file__).parent.parent, capture_output=True, text=True)
    assert r.returncode == 9, r.stderr
    parts = list((root / "runs").glob(".*.part"))
    assert len(parts) == 1
    with Session.open(root, autosave_s=None) as s:
        assert not list((root / "runs").glob(".*.part"))
        (info,) = s.runs()
        assert info.cancelled and info.recovered is not None and info.recovered > 0
        # Chunks are flushed every few frames: most of the 60 proposals survive.
        assert 30 <= info.frames <= 60
        # The salvaged file is a finished MCAP again: mcap's seeking reader opens it.
        with open(root / info.path, "rb") as fh:
            assert SeekingReader(fh).get_summary().statistics.message_count == info.recovered
        # The run was never acknowledged as an edit: its proposals are not in the labels.
        assert all(lab.run_id is None for lab in s.labels(1))
    assert recover_partial(root) == []
