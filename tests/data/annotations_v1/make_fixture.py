"""Writes ``annotations.mcap`` here in format_version 1 (one message per label cell and per
edit), and ``expected.json``: the labels and history a reader must get back from it.

Run once, at commit 63a242c (the last writer of version 1), from the repository root:
``PYTHONPATH=$PWD .venv/bin/python tests/data/annotations_v1/make_fixture.py``. The session
it labels is ``tests.sessionkit.make_session(root, n=FRAMES)`` (frames are not kept here: the
test makes them again, identical, and copies this ``annotations.mcap`` next to them).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from drotrack_annotate.session import Session
from drotrack_annotate.store.annotations import label_to_dict
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from tests.sessionkit import make_session

HERE = Path(__file__).parent
FRAMES = 40


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root, gt = make_session(Path(tmp) / "s", n=FRAMES)
        with Session.create(root, autosave_s=None) as s:
            a = s.add_track("gull", reviewer="ana")
            s.set_box(a, 0, gt[0], reviewer="ana")
            s.set_box(a, 30, gt[30], reviewer="ana")
            props = [FrameLabel(f, Box(gt[f].x + 0.25, gt[f].y, gt[f].w, gt[f].h), source=BoxSource.PROPOSAL, reviewer="ana",
                                time=1.7e9 + f, confidence=0.5 + f / 100, status=TrackStatus.TRACKING, run_id="r1")
                     for f in range(1, FRAMES)]
            s.set_proposals(a, props, op="retrack", reviewer="ana", run_id="r1")
            s.accept(a, 5, reviewer="bob")
            s.set_state(a, 12, FrameState.ABSENT, reviewer="bob")
            s.set_box(a, 20, Box(1.5, 2.25, 10.0, 12.0), reviewer="bob")
            s.undo(reviewer="bob")  # the box on 20 withdrawn
            b = s.add_track("boat", reviewer="bob")
            s.import_labels(b, [FrameLabel(f, gt[f], source=BoxSource.IMPORTED, reviewer="bob", time=1.7e9)
                                for f in range(0, FRAMES, 3)], reviewer="bob")
            s.set_state(b, 9, FrameState.OCCLUDED, reviewer="ana")
            s.save()
            cells = sorted(
                ({"track": tid, "layer": layer, **label_to_dict(lab)} for tid, ls in s._layers.items()
                 for layer, cs in ls.items() for lab in cs.values()),
                key=lambda d: (d["track"], d["layer"], d["f"]),
            )
            expected = {
                "frames": FRAMES,
                "tracks": [{"id": t.track_id, "label": t.label} for t in s.tracks()],
                "cells": cells,
                "resolved": {str(t.track_id): [label_to_dict(lab) for lab in s.labels(t.track_id)] for t in s.tracks()},
                "history": [[e.op, e.reviewer, len(e.changes)] for e in s.history()],
                "last_seq": s.last_seq,
            }
        shutil.copy(root / "annotations.mcap", HERE / "annotations.mcap")
        (HERE / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")


if __name__ == "__main__":
    main()
