"""The correlation filter's detection on a second thread beside LK (``DroTrack.overlap``).

Two trackers run in lockstep on the same real frames, one in the serial order and one with the
overlap: every frame's box, status, confidence and diagnostic (timings aside) must be equal,
on clips whose paths include the filter overruling LK, LK losing every point, the target
out of view and its recovery (car14).
"""

from __future__ import annotations

import importlib.util
import threading
from pathlib import Path

import pytest

from drotrack_annotate import video
from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker.run import LoopClock, track_sequence
from drotrack_annotate.video import open_source

REPO = Path(__file__).resolve().parent.parent


def _flatten():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("check_identical", REPO / "benchmarks" / "check_identical.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.flatten


@pytest.mark.parametrize("name, frames", [("car14", None), ("wakeboard4", 120)])
def test_overlap_tracks_exactly_as_the_serial_order(shared_data: Path, name: str, frames: int | None) -> None:
    flatten = _flatten()
    gt = read_boxes(shared_data / name / f"{name}.txt")
    start = next(i for i, b in enumerate(gt) if b is not None)
    serial, both = DroTrack("angular"), DroTrack("angular")
    both.overlap = True
    statuses: set[str] = set()
    reasons: set[str] = set()
    with open_source(shared_data / name / "img") as src:
        stop = len(src) if frames is None else start + frames
        f = src.frame(start)
        assert flatten(serial.init(f, gt[start])) == flatten(both.init(f, gt[start]))
        for i in range(start + 1, stop):
            f = src.frame(i)
            a, b = serial.update(f), both.update(f)
            assert flatten(a) == flatten(b), f"{name} frame {i}"
            statuses.add(a.status.value)
            reasons.add(a.diagnostics.confidence.reason if a.diagnostics.confidence else "")
    assert both.worker_cpu_s > 0 and serial.worker_cpu_s == 0  # the detection did run on the thread
    both.end_overlap()
    assert not any(t.name.startswith("drotrack-dcf") and t.is_alive() for t in threading.enumerate())
    if name == "car14":  # the car drives out of the view and another comes back: the loss paths ran
        assert "lost" in statuses and "lost: out of view" in reasons, (statuses, reasons)


def test_a_frame_that_ends_early_waits_for_its_detection(shared_data: Path) -> None:
    """A path that returns (or raises) before reading the detection still joins it: no
    detection of one frame runs on into the next."""
    gt = read_boxes(shared_data / "boat1" / "boat1.txt")
    with open_source(shared_data / "boat1" / "img") as src:
        t = DroTrack("angular")
        t.overlap = True
        t.init(src.frame(0), gt[0])
        started: list = []
        orig = t._dcf_ahead

        def ahead(frame):  # type: ignore[no-untyped-def]
            started.append(orig(frame))
            return started[-1]

        def boom(*_a):  # type: ignore[no-untyped-def]
            raise RuntimeError("a stage failed")

        t._dcf_ahead = ahead  # type: ignore[method-assign]
        t._update_tracked = boom  # type: ignore[method-assign]
        with pytest.raises(RuntimeError, match="a stage failed"):
            t.update(src.frame(1))
        assert len(started) == 1 and started[0].done()
        t.end_overlap()


def test_track_sequence_overlaps_where_a_core_is_free(shared_data: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gt = read_boxes(shared_data / "wakeboard10" / "wakeboard10.txt")
    seen: list[bool] = []

    def run(cores: int, lane: bool) -> tuple[list, LoopClock, DroTrack]:
        monkeypatch.setattr(video, "usable_cores", lambda: cores)
        eng, clock = DroTrack("angular"), LoopClock()
        orig = eng.update

        def update(frame):  # type: ignore[no-untyped-def]
            seen.append(eng.overlap)
            return orig(frame)

        eng.update = update  # type: ignore[method-assign]
        with open_source(shared_data / "wakeboard10" / "img") as src:
            if lane:
                with video.one_core():
                    out = [r.box for _i, r in track_sequence(src, gt[0], stop=40, tracker=eng, clock=clock)]
            else:
                out = [r.box for _i, r in track_sequence(src, gt[0], stop=40, tracker=eng, clock=clock)]
        assert not eng.overlap and eng._pool is None  # ended with the loop, its thread joined
        return out, clock, eng

    on, clock_on, eng_on = run(2, False)
    assert all(seen) and len(seen) == 39
    seen.clear()
    one, _c, eng_one = run(1, False)
    lane, _c, eng_lane = run(2, True)
    assert not any(seen) and eng_one.worker_cpu_s == 0 and eng_lane.worker_cpu_s == 0
    assert on == one == lane
    # The loop's CPU figure counts the overlap thread's work too (the judges' CPU ratio).
    assert eng_on.worker_cpu_s > 0 and clock_on.update_cpu_s >= eng_on.worker_cpu_s


def test_the_hybrid_overlaps_its_drotrack_and_tracks_the_same(shared_data: Path, nanotrack_dir: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """``hybrid``'s DroTrack gets the second thread too (through ``track_sequence``, as the CLI,
    sessions and the UI run it): the same boxes, statuses and confidences as without it, and
    NanoTrack runs only after DroTrack's update, whose detection ends inside it."""
    from drotrack_annotate.tracker.engines import engine_params
    from drotrack_annotate.tracker.hybrid import HybridEngine

    flatten = _flatten()
    gt = read_boxes(shared_data / "wakeboard4" / "wakeboard4.txt")

    def run(cores: int) -> tuple[list, HybridEngine]:
        monkeypatch.setattr(video, "usable_cores", lambda: cores)
        eng = HybridEngine(engine_params("hybrid"), nano_dir=nanotrack_dir)
        inner = eng._dt.update
        seen: list[bool] = []

        def update(frame):  # type: ignore[no-untyped-def]
            seen.append(eng.overlap)
            return inner(frame)  # (its detection joined inside it: test_a_frame_that_ends_early...)

        eng._dt.update = update  # type: ignore[method-assign]
        with open_source(shared_data / "wakeboard4" / "img") as src:
            out = [flatten(r) for _i, r in track_sequence(src, gt[0], stop=60, tracker=eng)]
        assert all(seen) == (cores > 1) and any(seen) == (cores > 1)
        assert not eng.overlap
        return out, eng

    on, eng_on = run(2)
    off, eng_off = run(1)
    assert on == off
    assert eng_on.worker_cpu_s > 0 and eng_off.worker_cpu_s == 0
