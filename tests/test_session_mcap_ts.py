"""Our run and annotation files open in Foxglove's own TypeScript reader (@mcap/core).

Skips cleanly unless node and ``tests/js/node_modules`` are there
(``npm ci --prefix tests/js``, offline once installed).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import SeekingReader

from drotrack_annotate.session import Session
from drotrack_annotate.store.runs import run_path
from tests.sessionkit import make_session

JS = Path(__file__).parent / "js"


def _node_reader() -> list[str]:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed")
    if not (JS / "node_modules" / "@mcap" / "core").is_dir() or not (JS / "node_modules" / "@foxglove" / "wasm-zstd").is_dir():
        pytest.skip("@mcap/core not installed (npm ci --prefix tests/js)")
    return [node, str(JS / "read_mcap.mjs")]


def _read(path: Path) -> dict:
    r = subprocess.run([*_node_reader(), str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_typescript_reader_reads_runs_and_annotations(tmp_path: Path) -> None:
    _node_reader()
    root, gt = make_session(tmp_path / "s", n=20, fps=29.97)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, gt[0])
        s.set_box(t, 12, gt[12])
        run_id = s.retrack(t, 0, preset="angular", direction="both")
    ts = _read(run_path(root, run_id))
    assert ts["indexed"]["topics"] == {"/drotrack/diagnostics": 22, "/drotrack/proposals": 11, "/drotrack/annotations": 11}
    assert ts["stream"]["done"] and ts["stream"]["topics"] == ts["indexed"]["topics"]
    assert "foxglove.ImageAnnotations:protobuf" in ts["indexed"]["schemas"]
    assert ts["indexed"]["metadata"]["drotrack.run"]["run_id"] == run_id
    with open(root / "frames.mcap", "rb") as fh:
        frame_times = {str(m.log_time) for _s, _c, m in SeekingReader(fh).iter_messages(topics=["/camera/image/compressed"])}
    assert set(ts["indexed"]["log_times"]["/drotrack/annotations"]) <= frame_times
    ann = _read(root / "annotations.mcap")
    # Written by our own chunk writer (store/mcapblocks.py): the overlay is still one
    # foxglove.ImageAnnotations per frame; labels come in one message per track, layer and block.
    assert ann["indexed"]["topics"]["/drotrack/annotations"] == 20 and ann["stream"]["done"]
    assert ann["indexed"]["topics"]["/drotrack/labels"] == 2  # key (frames 0, 12) and prop, one block each
    assert ann["stream"]["topics"] == ann["indexed"]["topics"]  # the stream reader validated every CRC
    assert ann["indexed"]["metadata"]["drotrack.annotations"]["format_version"] == "2"
    assert set(ann["indexed"]["log_times"]["/drotrack/annotations"]) == frame_times
    assert {"foxglove.ImageAnnotations:protobuf", "drotrack.LabelBlock:jsonschema"} <= set(ann["indexed"]["schemas"])


def test_typescript_reader_reads_the_old_annotations_layout() -> None:
    """A format_version 1 file (mcap's own writer, a message per label) still reads in Foxglove's reader."""
    ann = _read(Path(__file__).parent / "data" / "annotations_v1" / "annotations.mcap")
    assert ann["stream"]["done"] and ann["stream"]["topics"] == ann["indexed"]["topics"]
    assert ann["indexed"]["topics"]["/drotrack/labels"] == 57 and ann["indexed"]["topics"]["/drotrack/annotations"] == 40
