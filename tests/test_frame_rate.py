"""The engine told the frame rate (``rate``, tracker/framerate.py) and the tool telling it:
videos, sessions, UAV123_10fps's layout, ``track --fps`` (benchmarks/FAILURES.md, eighth
round: fps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.datasets import load_dataset, strided
from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import iou
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.synth import make_small, write_folder
from drotrack_annotate.tracker import framerate
from drotrack_annotate.tracker.drotrack import DroTrack


def _iou(a, b) -> float:  # type: ignore[no-untyped-def]
    return 0.0 if a is None else float(iou(np.array([a.as_tuple()]), np.array([b.as_tuple()]))[0])


# -- the scaling itself ---------------------------------------------------------------------------

@pytest.mark.parametrize("fps", [None, 10.0, 12.5, 25.0, 30.0, 60.0])
def test_at_or_above_the_reference_or_unknown_the_parameters_are_the_same_object(fps: float | None) -> None:
    p = preset("angular")
    assert framerate.at_frame_rate(p, fps) is p
    assert DroTrack(p, fps=fps).params is p


def test_at_a_third_of_the_reference_windows_shrink_emas_quicken_and_the_ring_turns_on() -> None:
    p = preset("angular")
    q = framerate.at_frame_rate(p, 10.0 / 3)
    assert q.recentre.window == 7 and p.recentre.window == 20  # the same 2 s
    assert q.fresh.frames == 1 and q.recovery.every_uncertain == 2 and q.recovery.sparse_after == 3
    assert q.extent.every == 1
    # the velocity EMA keeps its time constant: (1 - r') = (1 - r)^3
    assert q.flow.velocity_rate == pytest.approx(1 - (1 - p.flow.velocity_rate) ** 3)
    assert q.dcf.ring == p.rate.ring and p.dcf.ring == 0.0
    # the size steps are a switch of their own, off (they cost wakeboard10 at 3.3 fps)
    assert q.scaling.max_step == p.scaling.max_step and not p.rate.steps
    on = DroTrackParams.from_dict({"rate": {"steps": True}}, p)
    s = framerate.at_frame_rate(on, 10.0 / 3)
    assert s.scaling.max_step == pytest.approx(1.05**3 - 1) and s.recovery.growth == pytest.approx(3 * p.recovery.growth)
    # the rest of the engine is untouched
    assert q.corners == p.corners and q.dcf.take_psr == p.dcf.take_psr


def test_the_ring_needs_half_the_reference_rate_and_off_switches_keep_the_paper() -> None:
    p = preset("angular")
    assert framerate.at_frame_rate(p, 6.0).dcf.ring == 0.0  # k = 1.7 < rate.ring_from
    assert framerate.at_frame_rate(p, 5.0).dcf.ring == 0.5
    paper = preset("paper-angular")
    assert not paper.rate.enabled and framerate.at_frame_rate(paper, 1.0) is paper
    off = DroTrackParams.from_dict({"rate": {"enabled": False}}, p)
    assert framerate.at_frame_rate(off, 2.0) is off


def test_window_step_ema_are_the_same_time_and_rate() -> None:
    assert framerate.window(20, 3.0) == 7 and framerate.window(1, 10.0) == 1 and framerate.window(0, 3.0) == 0
    assert framerate.step(0.05, 2.0) == pytest.approx(0.1025) and framerate.step(0.5, 100.0) == 1.0
    # two frames at r' are one frame at r twice: (1 - r')^1 = (1 - r)^2
    assert framerate.ema(0.5, 2.0) == pytest.approx(0.75) and framerate.ema(0.0, 3.0) == 0.0


@pytest.mark.parametrize("bad", [0.0, -5.0, float("nan"), 2000.0])
def test_a_bad_engine_frame_rate_is_one_error(bad: float) -> None:
    with pytest.raises(InputError, match="frame rate"):
        DroTrack(preset("angular"), fps=bad)


@pytest.mark.parametrize("bad", [{"reference": 0}, {"ring": 3}, {"windows": 1}])
def test_rate_params_are_validated(bad: dict) -> None:
    with pytest.raises(InputError, match="rate\\."):
        DroTrackParams.from_dict({"rate": bad}, preset("angular"))


# -- real behaviour at a low frame rate -------------------------------------------------------

@pytest.mark.parametrize("start", [6, 39, 60, 180])
def test_told_3_3_fps_the_engine_finds_the_rider_a_box_side_away(shared_data: Path, start: int) -> None:
    """wakeboard4 (UAV123@10fps footage) seen every third frame, at 3.3 fps: initialised on the
    reviewer's box, asked for the frame three later, where the rider is 0.9-1.6 box sides away.
    Told nothing, the engine coasts onto the spray (IoU < 0.2); told 10/3 fps it turns on the
    filter's ring (k = 3) and lands on the rider (IoU > 0.7). Told 10 fps, it is the first."""
    import cv2

    d = shared_data / "wakeboard4"
    files = sorted((d / "img").glob("*.jpg"))
    gt = boxio.read_boxes(d / "wakeboard4.txt", expected=len(files))
    a, b = cv2.imread(str(files[start])), cv2.imread(str(files[start + 3]))
    got = {}
    for fps in (None, 10.0, 10.0 / 3):
        t = DroTrack(preset("angular"), fps=fps)
        t.init(a, gt[start])
        got[fps] = _iou(t.update(b).box, gt[start + 3])
    assert got[None] < 0.2 and got[10.0] == got[None] and got[10.0 / 3] > 0.7, got


def test_told_3_3_fps_the_reviewer_corrects_wakeboard10_less(shared_data: Path) -> None:
    """wakeboard10 every third frame (53 frames at 3.3 fps), the effort simulation: the engine
    told the frame rate needs fewer corrections than the one told nothing (measured 2 against
    5): its extent stage pulls the box's size every frame instead of every other (``extent.every``
    2 -> 1, the same 0.2 s at 10 fps), and the rider grows 6.8x over the clip."""
    import cv2

    from drotrack_annotate.effort import simulate_corrections

    d = shared_data / "wakeboard10"
    files = sorted((d / "img").glob("*.jpg"))
    gt = boxio.read_boxes(d / "wakeboard10.txt", expected=len(files))
    frames, g = strided(files, gt, 3)
    imgs = [cv2.imread(str(f)) for f in frames]
    n = {}
    for fps in (None, 10.0 / 3):
        t = DroTrack(preset("angular"), fps=fps)
        n[fps] = simulate_corrections("x", t.init, lambda f, t=t: t.update(f).box, enumerate(imgs), g).corrections
    assert n[10.0 / 3] < n[None] - 1, n


# -- the tool tells the engine ---------------------------------------------------------------

from tests.test_track_cli import one_line_error, run  # noqa: E402  (the CLI helpers, one place)


@pytest.fixture(scope="module")
def layout(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list]:
    """A UAV123-style root with one 10 fps sequence (data_seq/UAV123_10fps/synth/%06d.jpg and
    anno/UAV123_10fps/synth.txt), and a plain folder of the same frames."""
    seq = make_small(12, seed=0)
    root = tmp_path_factory.mktemp("uav")
    frames = root / "data_seq" / "UAV123_10fps" / "synth"
    frames.mkdir(parents=True)
    for i in range(len(seq)):
        import cv2

        cv2.imwrite(str(frames / f"{i + 1:06d}.jpg"), seq.frame(i))
    (root / "anno" / "UAV123_10fps").mkdir(parents=True)
    boxio.write_boxes(root / "anno" / "UAV123_10fps" / "synth.txt", list(seq.boxes))
    plain = root / "plain"
    write_folder((seq.frame(i) for i in range(len(seq))), plain)
    return frames, plain, list(seq.boxes)


class _Spy:
    """make_engine, recording the frame rate each engine was built for."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, *modules: object) -> None:
        from drotrack_annotate.tracker import engines

        self.fps: list[float | None] = []
        real = engines.make_engine

        def spy(*a, **kw):  # type: ignore[no-untyped-def]
            self.fps.append(kw.get("fps"))
            return real(*a, **kw)

        for m in modules:
            monkeypatch.setattr(m, "make_engine", spy)


def test_a_uav123_10fps_folder_is_10_fps_through_ingest_track_and_the_dataset(layout, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from drotrack_annotate.cli import cmd_track
    from drotrack_annotate.tracker import engines

    frames, plain, gt = layout
    box = boxio.format_box(gt[0], decimals=4)
    spy = _Spy(monkeypatch, cmd_track, engines)
    res = run("track", frames, "--box", box, "-o", tmp_path / "a.txt", "--quiet", "--json-stats")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout.strip().splitlines()[-1])["source_fps"] == 10.0 and spy.fps == [10.0]
    res = run("track", plain, "--box", box, "-o", tmp_path / "b.txt", "--quiet", "--json-stats")
    assert json.loads(res.stdout.strip().splitlines()[-1])["source_fps"] == 30.0 and spy.fps[-1] == 30.0
    res = run("track", plain, "--box", box, "--fps", "4", "-o", tmp_path / "c.txt", "--quiet")
    assert res.exit_code == 0, res.output
    assert spy.fps[-1] == 4.0
    # ingest stores it, and the session's re-track (CLI, UI, project: Session.retrack) passes it on
    res = run("ingest", frames, "-o", tmp_path / "s")
    assert res.exit_code == 0 and "at 10 fps" in res.output, res.output
    res = run("track", tmp_path / "s", "--box", box, "--quiet")
    assert res.exit_code == 0, res.output
    assert spy.fps[-1] == 10.0
    # the dataset loader knows its version
    (seq,) = load_dataset(frames.parent.parent.parent)
    assert seq.fps == 10.0 and seq.meta["version"] == "UAV123_10fps"


def test_an_ingested_frame_rate_reaches_the_sessions_engine(layout, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from drotrack_annotate.tracker import engines

    _frames, plain, gt = layout
    spy = _Spy(monkeypatch, engines)
    assert run("ingest", plain, "--fps", "5", "-o", tmp_path / "s").exit_code == 0
    res = run("track", tmp_path / "s", "--box", boxio.format_box(gt[0], decimals=4), "--quiet")
    assert res.exit_code == 0, res.output
    assert spy.fps == [5.0]


@pytest.mark.parametrize("bad", ["0", "-3", "abc", "nan", "1e9"])
def test_track_refuses_a_bad_fps_in_one_line(layout, tmp_path: Path, bad: str) -> None:  # type: ignore[no-untyped-def]
    _frames, plain, gt = layout
    res = run("track", plain, "--box", boxio.format_box(gt[0], decimals=4), "--fps", bad, "-o", tmp_path / "x.txt")
    one_line_error(res, "--fps")
    assert not (tmp_path / "x.txt").exists()


def test_track_refuses_fps_for_a_session(layout, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _frames, plain, gt = layout
    assert run("ingest", plain, "-o", tmp_path / "s").exit_code == 0
    res = run("track", tmp_path / "s", "--box", boxio.format_box(gt[0], decimals=4), "--fps", "5")
    one_line_error(res, "--fps", "ingest")


def test_the_hybrid_is_told_the_rate_and_keeps_its_drotrack_frame_counted(nanotrack_dir: Path) -> None:
    """``hybrid``'s DroTrack is built with the frame rate, its ``rate`` off in the preset (the
    rescaled constants helped two clips and cost one at 3.3 fps, FAILURES.md); on, it rescales."""
    from drotrack_annotate.tracker.engines import engine_params, make_engine

    h = make_engine("hybrid", nano_dir=nanotrack_dir, fps=10.0 / 3)
    assert h._dt.fps == pytest.approx(10.0 / 3) and h._dt.params is h._dt.given_params
    on = DroTrackParams.from_dict({"rate": {"enabled": True}}, engine_params("hybrid"))
    h = make_engine("hybrid", params=on, nano_dir=nanotrack_dir, fps=10.0 / 3)
    assert h._dt.params.recentre.window == 7 and h._dt.params.dcf.ring == 0.5
