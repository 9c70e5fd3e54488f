"""``track SESSION``, ``queue`` and ``info``'s labelling section through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio
from drotrack_annotate.cli import main
from drotrack_annotate.session import Session
from drotrack_annotate.types import BoxSource
from tests.sessionkit import make_session


def run(*args: str | Path):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_line_error(res, *fragments: str) -> None:  # type: ignore[no-untyped-def]
    out = res.output.strip()
    assert res.exit_code != 0 and len(out.splitlines()) == 1 and out.startswith("Error: "), out
    for f in fragments:
        assert f in out, out


@pytest.fixture()
def session(tmp_path: Path):
    root, gt = make_session(tmp_path / "s", n=30)
    return root, gt


def test_track_new_track_from_box_then_queue_and_info(session, tmp_path: Path) -> None:
    root, gt = session
    b = gt[0]
    res = run("track", root, "--box", f"{b.x + 1:g},{b.y + 1:g},{b.w:g},{b.h:g}", "--preset", "angular", "--label", "square",
              "-o", tmp_path / "boxes.txt", "--quiet")
    assert res.exit_code == 0, res.output
    assert "frames 1-29, 29 proposals" in res.output
    boxes = boxio.read_boxes(tmp_path / "boxes.txt", expected=30)
    assert boxes[0] == gt[0]  # 1-based on disk, the keyframe exactly
    with Session.open(root, read_only=True) as s:
        assert [t.label for t in s.tracks()] == ["square"] and s.keyframes(1) == [0]
        assert all(lab.source is BoxSource.PROPOSAL for lab in s.labels(1)[1:])
        assert len(s.runs()) == 1
    res = run("queue", root, "-n", "3", "--json")
    assert res.exit_code == 0, res.output
    items = json.loads(res.output)
    assert len(items) <= 3 and all({"track", "frame", "score", "reasons"} == set(it) for it in items)
    assert run("queue", root).exit_code == 0
    info = json.loads(run("info", root, "--json").output)["labelling"]
    assert info["tracks"]["1"]["label"] == "square" and info["tracks"]["1"]["proposed"] == 29
    assert info["keyframes"] == 1 and info["reviewed"] == 1 and info["reviewed_fraction"] == pytest.approx(1 / 30, abs=1e-4)
    (run_id, r), = info["runs"].items()
    assert r["preset"] == "angular" and r["span"] == "1-29" and r["cancelled"] is False
    assert "labelling:" in run("info", root).output


def test_track_existing_track_from_every_keyframe(session) -> None:
    root, gt = session
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        for k in (0, 10, 20):
            s.set_box(t, k, gt[k])
    res = run("track", root, "--preset", "angular", "--quiet")
    assert res.exit_code == 0, res.output
    with Session.open(root, read_only=True) as s:
        runs = s.runs()
        assert [(r.from_frame, r.span) for r in runs] == [(0, (1, 9)), (10, (11, 19)), (20, (21, 29))]
        assert all(lab.source is not BoxSource.NONE for lab in s.labels(t))
    res = run("track", root, "--preset", "angular", "--direction", "both", "--quiet")
    assert res.exit_code == 0, res.output
    with Session.open(root, read_only=True) as s:
        new = s.runs()[3:]
        assert [(r.from_frame, r.direction, r.span) for r in new] == [(0, "both", (1, 9)), (20, "both", (11, 29))]


def test_track_session_errors(session, tmp_path: Path) -> None:
    root, gt = session
    one_line_error(run("track", root), "no track yet", "--box")
    one_line_error(run("track", root, "--box", "500,500,10,10"), "outside")
    with Session.open(root, read_only=True) as s:
        assert s.tracks() == []  # a refused box leaves no empty track behind
    one_line_error(run("track", root, "--box", "1,1,10,10", "--from", "99"), "--from 99", "out of range")
    # Nothing to track from the last frame forward: refused before a track is created, so
    # retrying never piles up empty tracks.
    for _ in range(2):
        one_line_error(run("track", root, "--box", "1,1,10,10", "--from", "29"), "nothing to track forward")
    with Session.open(root, read_only=True) as s:
        assert s.tracks() == []
    with Session.open(root, autosave_s=None) as s:
        s.add_track()
        s.add_track()
    one_line_error(run("track", root), "2 tracks", "--track")
    one_line_error(run("track", root, "--track", "1"), "no box to start from")
    one_line_error(run("track", root, "--track", "7", "--from", "0"), "no track 7")
    one_line_error(run("queue", tmp_path / "nope"), "no such session")
    (tmp_path / "clip").mkdir()  # not a session: a box file is the only output, so -o is needed
    one_line_error(run("track", tmp_path / "clip", "--box", "1,1,5,5"), "-o/--output", "required")


def test_track_gt_file_and_output_refused_without_force(session, tmp_path: Path) -> None:
    root, gt = session
    gt_file = tmp_path / "gt.txt"
    boxio.write_boxes(gt_file, [None, None] + gt[2:])
    out = tmp_path / "o.txt"
    out.write_text("keep")
    one_line_error(run("track", root, "--gt", gt_file, "-o", out), "already exists")
    res = run("track", root, "--gt", gt_file, "--preset", "angular", "--quiet")
    assert res.exit_code == 0, res.output
    with Session.open(root, read_only=True) as s:
        assert s.keyframes(1) == [2] and s.label(1, 2).box == gt[2]  # first valid row
