"""The engines (nano, hybrid, DroTrack) through ``track``, sessions and the factory, with the
real NanoTrack v2 ONNX files on real drone frames."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio
from drotrack_annotate.cli import main
from drotrack_annotate.params import DEFAULT_PRESET, preset_names
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.session import Session
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult
from drotrack_annotate.tracker.engines import available_presets, make_engine
from drotrack_annotate.tracker.nano import NANO_ENV, NanoModelsMissing
from drotrack_annotate.types import Box, TrackStatus

N = 24


@pytest.fixture(scope="module")
def gull(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[Box | None]]:
    """The first N frames of DTB70 Gull2 (a 29x24 px gull) and their ground truth."""
    src = shared_data / "Gull2"
    d = tmp_path_factory.mktemp("gull")
    (d / "img").mkdir()
    for p in sorted((src / "img").iterdir())[:N]:
        shutil.copy(p, d / "img" / p.name)
    rows = (src / "Gull2.txt").read_text().splitlines()[:N]
    (d / "gt.txt").write_text("\n".join(rows) + "\n")
    return d / "img", d / "gt.txt", boxio.read_boxes(d / "gt.txt")


@pytest.fixture()
def no_user_models(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No env var, and a user data folder without models."""
    monkeypatch.delenv(NANO_ENV, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr("pathlib.Path.home", lambda: tmp_path / "home")
    return tmp_path / "xdg" / "drotrack-annotate" / "models" / "nanotrackv2"


def run(*args: object, env: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, env=env)


def ious(boxes: list[Box | None], gt: list[Box | None]) -> list[float]:
    return [box_iou(b, g) if b is not None and g is not None else 0.0 for b, g in zip(boxes, gt, strict=True)]


@pytest.mark.parametrize("preset", ["nano", "hybrid"])
def test_track_folder_with_a_nano_engine(gull, nanotrack_dir: Path, tmp_path: Path, preset: str) -> None:
    img, gtf, gt = gull
    out = tmp_path / "out.txt"
    res = run("track", img, "--gt", gtf, "--preset", preset, "--nano-models", nanotrack_dir, "-o", out, "--quiet", "--json-stats")
    assert res.exit_code == 0, res.output
    stats = json.loads(res.output.strip().splitlines()[-1])
    assert stats["preset"] == preset and stats["frames"] == N and stats["tracker_fps"] > 0
    boxes = boxio.read_boxes(out, expected=N)
    # NanoTrack follows the gull through these frames (checked by eye: IoU 0.6-0.9).
    assert np.mean([v >= 0.5 for v in ious(boxes, gt)]) >= 0.9


def test_track_session_with_hybrid_stores_its_decisions(gull, nanotrack_dir: Path, tmp_path: Path) -> None:
    img, gtf, gt = gull
    sess = tmp_path / "g.session"
    assert run("ingest", img, "-o", sess, "--quiet").exit_code == 0
    res = run("track", sess, "--gt", gtf, "--preset", "hybrid", "--quiet", env={NANO_ENV: str(nanotrack_dir)})
    assert res.exit_code == 0, res.output
    assert "preset hybrid" in res.output
    with Session.open(sess, read_only=True, autosave_s=None) as s:
        t = s.tracks()[0].track_id
        assert [r.preset for r in s.runs(t)] == ["hybrid"]
        diags = [s.diagnostics(t, f) for f in range(1, N)]
        consulted = [d["hybrid"] for d in diags if d["hybrid"]["consulted"]]
        # Every third frame at least (check_every), each with NanoTrack's score and box.
        assert len(consulted) >= (N - 1) // 3 and all(0 <= h["nano_score"] <= 1 and len(h["nano_box"]) == 4 for h in consulted)
        assert all(h["decision"] for h in consulted)
        labs = s.labels(t)
    assert np.mean([v >= 0.5 for v in ious([lab.box for lab in labs], gt)]) >= 0.9


def test_session_retrack_with_nano(gull, nanotrack_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    img, _gtf, gt = gull
    sess = tmp_path / "n.session"
    assert run("ingest", img, "-o", sess, "--quiet").exit_code == 0
    monkeypatch.setenv(NANO_ENV, str(nanotrack_dir))
    with Session.open(sess, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, gt[0])  # type: ignore[arg-type]
        rid = s.retrack(t, 0, preset="nano")
        assert s.runs(t)[-1].preset == "nano" and s.runs(t)[-1].run_id == rid
        d = s.diagnostics(t, 5)
        assert d is not None and d["engine"] == "nano" and 0 <= d["nano"]["score"] <= 1
        assert all(lab.confidence is not None for lab in s.labels(t)[1:])


def test_missing_models_one_error_line_naming_files_and_folder(gull, no_user_models: Path, tmp_path: Path) -> None:
    img, gtf, _ = gull
    res = run("track", img, "--gt", gtf, "--preset", "nano", "-o", tmp_path / "x.txt")
    assert res.exit_code != 0
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    for frag in ("nanotrack_backbone_sim.onnx", "nanotrack_head_sim.onnx", str(no_user_models), "--nano-models", NANO_ENV):
        assert frag in lines[0]
    assert not (tmp_path / "x.txt").exists()
    # A folder given by option that lacks a file: that folder and that file are named.
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "nanotrack_backbone_sim.onnx").write_bytes(b"")
    res = run("track", img, "--gt", gtf, "--preset", "hybrid", "--nano-models", empty, "-o", tmp_path / "x.txt")
    lines = res.output.strip().splitlines()
    assert res.exit_code != 0 and len(lines) == 1 and lines[0].startswith(f"Error: --nano-models {empty}: nanotrack_head_sim.onnx not found")


def test_missing_models_on_a_session_create_no_track(gull, no_user_models: Path, tmp_path: Path) -> None:
    img, gtf, _ = gull
    sess = tmp_path / "m.session"
    assert run("ingest", img, "-o", sess, "--quiet").exit_code == 0
    res = run("track", sess, "--gt", gtf, "--preset", "hybrid")
    assert res.exit_code != 0 and res.output.startswith("Error: NanoTrack v2 model files not found")
    with Session.open(sess, read_only=True, autosave_s=None) as s:
        assert s.tracks() == []


def test_models_in_the_user_data_folder_are_found(nanotrack_dir: Path, no_user_models: Path) -> None:
    assert available_presets()[: len(preset_names())] == [DEFAULT_PRESET, *(p for p in preset_names() if p != DEFAULT_PRESET)]
    assert "nano" not in available_presets() and "hybrid" not in available_presets()
    with pytest.raises(NanoModelsMissing, match="nanotrack_backbone_sim.onnx and nanotrack_head_sim.onnx"):
        make_engine("nano")
    no_user_models.mkdir(parents=True)
    for f in nanotrack_dir.glob("*.onnx"):
        shutil.copy(f, no_user_models / f.name)
    assert available_presets()[-2:] == ["nano", "hybrid"]
    assert available_presets(nano_dir=no_user_models.parent) == available_presets()[:-2]  # a wrong folder given: not available
    make_engine("nano")


class _Scripted:
    """Stands in for the hybrid's DroTrack: the ground truth, except on chosen frames a
    confident box far off the gull (a silent failure), or LOST."""

    cnn_available = False
    cnn_status = "off"

    def __init__(self, gt: list[Box | None], wrong: set[int], lost: set[int]) -> None:
        self.gt, self.wrong, self.lost, self.f = gt, wrong, lost, 0

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        return FrameResult(box, TrackStatus.TRACKING, 1.0, FrameDiagnostics(0))

    def update(self, frame: np.ndarray) -> FrameResult:
        self.f += 1
        g = self.gt[self.f]
        assert g is not None
        if self.f in self.lost:
            return FrameResult(None, TrackStatus.LOST, 0.02, FrameDiagnostics(self.f))
        if self.f in self.wrong:
            return FrameResult(Box(g.x + 200, g.y + 150, g.w, g.h), TrackStatus.TRACKING, 0.9, FrameDiagnostics(self.f))
        return FrameResult(g, TrackStatus.TRACKING, 0.9, FrameDiagnostics(self.f))


def test_hybrid_disagreement_lowers_confidence_and_nano_redetects(gull, nanotrack_dir: Path) -> None:
    img, _gtf, gt = gull
    frames = [cv2.imread(str(p)) for p in sorted(img.iterdir())]
    eng = make_engine("hybrid", nano_dir=nanotrack_dir)
    eng._dt = _Scripted(gt, wrong={9, 10, 11}, lost={15, 16})  # type: ignore[attr-defined]
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = {f: eng.update(frames[f]) for f in range(1, 18)}
    h = {f: r.diagnostics.hybrid for f, r in out.items()}  # type: ignore[attr-defined]
    # Frame 9 is a periodic check (every 3 frames): NanoTrack disagrees, and a confident
    # DroTrack is overruled only by a NanoTrack score >= override_score; either way the
    # disagreement is in the diagnostics and the confidence falls below DroTrack's 0.9.
    assert h[9].consulted and h[9].iou < 0.5 and out[9].confidence < 0.9 * 0.7
    assert "disagree" in h[9].decision or h[9].decision == "nano took over"
    # Agreeing frames keep a high verdict (NanoTrack's, >= 0.9), scaled by the two boxes' IoU
    # (hybrid.verdict_overlap): far above the disagreeing frame's.
    assert all(out[f].confidence >= 0.9 * h[f].iou for f in (3, 6) if h[f].decision == "agree") and h[3].decision == "agree"
    assert min(out[f].confidence for f in (3, 6)) > out[9].confidence + 0.5
    # DroTrack lost: NanoTrack is consulted and its box offered, on the gull.
    assert h[15].consulted and h[15].why == "drotrack lost" and h[15].source == "nano"
    assert out[15].box is not None and box_iou(out[15].box, gt[15]) >= 0.5  # type: ignore[arg-type]


def test_make_engine_names() -> None:
    assert type(make_engine(DEFAULT_PRESET)).__name__ == "DroTrack"
    with pytest.raises(Exception, match="unknown preset 'nope'"):
        make_engine("nope")


def test_session_retrack_without_models_leaves_no_run(gull, no_user_models: Path, tmp_path: Path) -> None:
    img, _gtf, gt = gull
    sess = tmp_path / "e.session"
    assert run("ingest", img, "-o", sess, "--quiet").exit_code == 0
    with Session.open(sess, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, gt[0])  # type: ignore[arg-type]
        with pytest.raises(NanoModelsMissing, match=str(no_user_models)):
            s.retrack(t, 0, preset="hybrid")
        assert s.runs(t) == [] and s.labels(t)[1].box is None


def test_nanotracks_box_leaving_the_frame_is_no_box_once_a_sliver() -> None:
    """What is left inside the frame of a box leaving it: a box while it is one, none once a
    sliver (the hybrid re-initialises DroTrack on NanoTrack's box; a 35x1 one crashed it)."""
    from drotrack_annotate.tracker.nano import MIN_SIDE, NanoDiagnostics, nano_box

    def clip(x: float, y: float, w: float, h: float) -> Box | None:
        return nano_box(NanoDiagnostics(ran=True, ok=True, box=[x, y, w, h]), 640, 480)

    assert clip(10, 10, 35, 20) == Box(10, 10, 35, 20)
    assert clip(-10, 470, 35, 20) == Box(0, 470, 25, 10)
    assert clip(100, 480 - 1, 35, 20) is None  # 35x1 inside: a sliver
    assert clip(640 - MIN_SIDE, 10, 35, 20) == Box(640 - MIN_SIDE, 10, MIN_SIDE, 20)
    assert clip(700, 10, 35, 20) is None and nano_box(NanoDiagnostics(), 640, 480) is None
