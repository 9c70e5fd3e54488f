"""``track`` through the real CLI (click's CliRunner) on synthetic frames and sessions."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio
from drotrack_annotate.cli import main
from drotrack_annotate.metrics import evaluate
from drotrack_annotate.synth import make_small, write_folder
from drotrack_annotate.tracker.drotrack import DroTrack

N = 20


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, Path]:
    """A folder of N synthetic frames (PNG), its exact gt file and the gt boxes."""
    seq = make_small(64, seed=0)  # the first N frames of the standard test clip
    d = tmp_path_factory.mktemp("clip")
    write_folder((seq.frame(i) for i in range(N)), d / "img")
    gt = list(seq.boxes[:N])
    boxio.write_boxes(d / "gt.txt", gt)
    return d / "img", gt, d / "gt.txt"


def run(*args: object) -> "click.testing.Result":  # type: ignore[name-defined]  # noqa: F821
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_line_error(res, *fragments: str) -> None:  # type: ignore[no-untyped-def]
    assert res.exit_code != 0
    lines = [ln for ln in res.output.strip().splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    for f in fragments:
        assert f in lines[0], lines[0]


def test_track_with_box_writes_one_line_per_frame(clip, tmp_path: Path) -> None:
    img, gt, _ = clip
    out = tmp_path / "boxes.txt"
    res = run("track", img, "--box", boxio.format_box(gt[0], decimals=4), "--preset", "angular", "-o", out, "--quiet", "--json-stats")
    assert res.exit_code == 0, res.output
    boxes = boxio.read_boxes(out, expected=N)
    r = evaluate(boxes, gt)
    assert r.mean_iou > 0.6 and r.precision_20 == 1.0
    stats = json.loads(res.stdout.strip().splitlines()[-1])
    assert stats["frames"] == N and stats["preset"] == "angular" and stats["tracker_fps"] > 0
    assert set(stats["ms_per_frame"]) >= {"flow", "corners", "correction", "scaling", "fcm", "cnn", "total"}


def test_track_from_gt_starts_at_its_first_valid_row(clip, tmp_path: Path) -> None:
    img, gt, _ = clip
    g = tmp_path / "gt.txt"
    boxio.write_boxes(g, [None, None, None] + gt[3:])
    out = tmp_path / "b.txt"
    res = run("track", img, "--gt", g, "--preset", "full-hs", "-o", out, "-q")
    assert res.exit_code == 0, res.output
    lines = out.read_text().splitlines()
    assert len(lines) == N and lines[:3] == ["NaN,NaN,NaN,NaN"] * 3
    b3 = boxio.read_boxes(out)[3]
    assert b3 is not None and b3.as_tuple() == pytest.approx(gt[3].as_tuple(), abs=0.01)
    # full without weights on this machine: said once, as a warning, not an error
    assert res.output.count("VGG16 weights not found") <= 1


def test_params_file_overrides_single_values(clip, tmp_path: Path) -> None:
    img, gt, gtf = clip
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"corners": {"n_points": 1}, "fcm": {"clusters": 3}}))
    res = run("track", img, "--gt", gtf, "--preset", "angular", "--params", p, "-o", tmp_path / "o.txt", "--quiet", "--json-stats")
    assert res.exit_code == 0, res.output
    bad = tmp_path / "bad.json"
    bad.write_text('{"fcm": {"clusterz": 3}}')
    one_line_error(run("track", img, "--gt", gtf, "--params", bad, "-o", tmp_path / "o2.txt"), "unknown parameter fcm.clusterz")
    bad.write_text("{oops")
    one_line_error(run("track", img, "--gt", gtf, "--params", bad, "-o", tmp_path / "o3.txt"), "bad.json: not valid JSON")


@pytest.mark.parametrize(
    "box, needle",
    [
        ("5000,10,20,20", "outside the 320x240 frame"),
        ("10,10,0,20", "width and height must be positive"),
        ("10,10,nan,20", "NaN"),
        ("10,10,20", "expected 4 values"),
        ("a,b,c,d", "not a number"),
    ],
)
def test_bad_box_is_a_one_line_error(clip, tmp_path: Path, box: str, needle: str) -> None:
    img, _, _ = clip
    out = tmp_path / "x.txt"
    one_line_error(run("track", img, "--box", box, "--preset", "angular", "-o", out), needle)
    assert not out.exists()


def test_other_bad_input(clip, tmp_path: Path) -> None:
    img, gt, gtf = clip
    out = tmp_path / "x.txt"
    one_line_error(run("track", img, "--preset", "angular", "-o", out), "exactly one of --box")
    one_line_error(run("track", img, "--box", "1,1,5,5", "--gt", gtf, "-o", out), "exactly one of --box")
    allnan = tmp_path / "nan.txt"
    allnan.write_text("NaN,NaN,NaN,NaN\n" * 3)
    one_line_error(run("track", img, "--gt", allnan, "-o", out), "no valid box")
    one_line_error(run("track", img, "--gt", gtf, "--preset", "full", "--weights", tmp_path / "none.pth", "-o", out), "none.pth: weights file not found")
    out.write_text("keep me\n")
    one_line_error(run("track", img, "--gt", gtf, "--preset", "angular", "-o", out), "already exists")
    assert out.read_text() == "keep me\n"
    assert run("track", img, "--gt", gtf, "--preset", "angular", "-o", out, "--force", "--quiet").exit_code == 0
    empty = tmp_path / "empty"
    empty.mkdir()
    res = run("track", empty, "--box", "1,1,5,5", "-o", tmp_path / "y.txt")
    assert res.exit_code != 0 and "Traceback" not in res.output


def test_lost_frames_are_written_as_nan(clip, tmp_path: Path) -> None:
    img, gt, _ = clip
    # Blank frames 8..11 in a copy of the clip.
    d = tmp_path / "blank"
    import cv2

    frames = [cv2.imread(str(p)) for p in sorted(img.glob("*.png"))]
    for i in range(8, 12):
        frames[i] = np.zeros_like(frames[i])
    write_folder(frames, d)
    out = tmp_path / "o.txt"
    res = run("track", d, "--box", boxio.format_box(gt[0], decimals=4), "--preset", "angular", "-o", out, "--quiet")
    assert res.exit_code == 0, res.output
    boxes = boxio.read_boxes(out, expected=N)
    assert all(b is None for b in boxes[8:12])
    assert all(b is not None for b in boxes[:8])


def test_ctrl_c_keeps_the_frames_done(clip, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    img, gt, gtf = clip
    real = DroTrack.update
    calls = {"n": 0}

    def interrupted(self, frame):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(DroTrack, "update", interrupted)
    out = tmp_path / "part.txt"
    res = run("track", img, "--gt", gtf, "--preset", "angular", "-o", out, "--quiet")
    assert res.exit_code == 130
    assert "interrupted: wrote the 6 frames done" in res.output
    boxes = boxio.read_boxes(out)
    assert len(boxes) == 6 and all(b is not None for b in boxes)


def test_track_a_session(clip, tmp_path: Path) -> None:
    img, gt, gtf = clip
    sess = tmp_path / "s.session"
    res = run("ingest", img, "-o", sess, "--quiet")
    assert res.exit_code == 0, res.output
    out = tmp_path / "s.txt"
    res = run("track", sess, "--gt", gtf, "--preset", "angular-hs", "-o", out, "--quiet")
    assert res.exit_code == 0, res.output
    boxes = boxio.read_boxes(out, expected=N)
    assert evaluate(boxes, gt).precision_20 >= 0.9
    assert not any(b is not None and math.isnan(b.x) for b in boxes)


def test_one_frame_clip_summary_has_no_none_fps(clip, tmp_path: Path) -> None:
    """A one-frame clip has no timed frame: the summary says so instead of 'at None fps'."""
    img, gt, _ = clip
    one = tmp_path / "one"
    one.mkdir()
    first = sorted(img.iterdir())[0]
    (one / first.name).write_bytes(first.read_bytes())
    out = tmp_path / "boxes.txt"
    res = run("track", one, "--box", boxio.format_box(gt[0], decimals=4), "--preset", "angular", "-o", out)
    assert res.exit_code == 0, res.output
    assert len(boxio.read_boxes(out)) == 1
    assert "None" not in res.output and "tracked 1 frames" in res.output, res.output
