"""The hybrid engine on real drone footage: NanoTrack's search consulted only on the frames its
schedule names, re-finding the target DroTrack lost, and its verdicts in the confidence."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult
from drotrack_annotate.tracker.drotrack import DroTrack
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.tracker.engines import engine_params
from drotrack_annotate.tracker.hybrid import HybridEngine, HybridParams
from drotrack_annotate.types import Box, TrackStatus


def _clip(shared_data: Path, seq: str, n: int | None = None) -> tuple[list[np.ndarray], list[Box | None]]:
    files = sorted((shared_data / seq / "img").glob("*.jpg"))
    gt = boxio.read_boxes(shared_data / seq / f"{seq}.txt", expected=len(files))
    files = files[:n] if n else files
    return [cv2.imread(str(f)) for f in files], gt[: len(files)]


class _Scripted:
    """Stands in for the hybrid's DroTrack: the ground truth at a chosen status and confidence
    per frame, or LOST; counts its (re-)initialisations."""

    cnn_available = False
    cnn_status = "off"

    def __init__(self, gt: list[Box | None], unsure: set[int] = frozenset(), lost: set[int] = frozenset(),  # type: ignore[assignment]
                 wrong: set[int] = frozenset()) -> None:  # type: ignore[assignment]
        self.gt, self.unsure, self.lost, self.wrong, self.f, self.inits = gt, unsure, lost, wrong, 0, 0

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        self.inits += 1
        return FrameResult(box, TrackStatus.TRACKING, 1.0, FrameDiagnostics(self.f))

    def update(self, frame: np.ndarray) -> FrameResult:
        self.f += 1
        g = self.gt[self.f]
        assert g is not None
        if self.f in self.lost:
            return FrameResult(None, TrackStatus.LOST, 0.0, FrameDiagnostics(self.f))
        if self.f in self.wrong:  # confidently on the background beside the target (in a 1280 px frame)
            x = g.x - 1.3 * g.w if g.cx > 640 else g.x + 1.3 * g.w
            return FrameResult(Box(x, g.y, g.w, g.h), TrackStatus.TRACKING, 0.9, FrameDiagnostics(self.f))
        if self.f in self.unsure:
            return FrameResult(g, TrackStatus.UNCERTAIN, 0.4, FrameDiagnostics(self.f))
        return FrameResult(g, TrackStatus.TRACKING, 0.9, FrameDiagnostics(self.f))


def _without_dcf() -> DroTrackParams:
    """The hybrid's DroTrack without the correlation filter: the DroTrack that loses
    wakeboard4's rider in the spray (with the filter it keeps them, and nothing is to re-find)."""
    p = engine_params("hybrid")
    assert p is not None
    return dataclasses.replace(p, dcf=dataclasses.replace(p.dcf, enabled=False))


def _hybrid(nanotrack_dir: Path, scripted: _Scripted | None = None, params: DroTrackParams | None = None,
            **hp: object) -> HybridEngine:
    eng = HybridEngine(params or engine_params("hybrid"), nano_dir=nanotrack_dir, hybrid=HybridParams(**hp))  # type: ignore[arg-type]
    if scripted is not None:
        eng._dt = scripted  # type: ignore[assignment]
    calls: list[int] = []
    search = eng._nets.search

    def counted(*a, **k):  # type: ignore[no-untyped-def]
        calls.append(eng._f)
        return search(*a, **k)

    eng._nets.search = counted  # type: ignore[method-assign]
    eng.search_calls = calls  # type: ignore[attr-defined]
    return eng


def test_nano_runs_only_on_the_scheduled_frames(shared_data: Path, nanotrack_dir: Path) -> None:
    """boat1, DroTrack confident but for frames 10-13: NanoTrack's nets run every 3rd frame,
    every 2nd while DroTrack is unsure, and on no other frame."""
    frames, gt = _clip(shared_data, "boat1", 25)
    dt = _Scripted(gt, unsure={10, 11, 12, 13})
    eng = _hybrid(nanotrack_dir, dt, check_every=3, unsure_every=2, drift_budget=0.0)  # (the spacing by drift: below)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = [eng.update(f) for f in frames[1:]]
    expected = [3, 6, 9, 11, 13, 16, 19, 22]
    assert eng.consulted_frames == expected and eng.search_calls == expected  # type: ignore[attr-defined]
    assert [i for i, r in enumerate(out, 1) if r.diagnostics.hybrid.consulted] == expected  # type: ignore[attr-defined]
    assert all(out[f - 1].diagnostics.hybrid.decision == "agree" for f in expected)  # type: ignore[attr-defined]
    assert dt.inits == 1  # agreement re-initialises nothing
    # Every output box is on the boat (DroTrack's centre, NanoTrack's size).
    assert min(box_iou(r.box, g) for r, g in zip(out, gt[1:], strict=True)) >= 0.7  # type: ignore[arg-type]


def test_hybrid_refinds_the_wakeboarder_drotrack_loses(shared_data: Path, nanotrack_dir: Path) -> None:
    """wakeboard4: DroTrack alone (correlation filter off) loses the wakeboarder in the spray
    around frame 50 and never finds them again; the hybrid, the same DroTrack inside, has them
    on most of those frames."""
    frames, gt = _clip(shared_data, "wakeboard4")
    alone = DroTrack(_without_dcf())
    eng = _hybrid(nanotrack_dir, params=_without_dcf())
    alone.init(frames[0], gt[0])  # type: ignore[arg-type]
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    lost_alone, right = [], []
    for i in range(1, len(frames)):
        a, h = alone.update(frames[i]), eng.update(frames[i])
        if gt[i] is not None and a.box is None:
            lost_alone.append(i)
            right.append(h.box is not None and box_iou(h.box, gt[i]) >= 0.5)  # type: ignore[arg-type]
    assert len(lost_alone) >= 50
    assert float(np.mean(right)) >= 0.75
    # ... and NanoTrack's nets did not run on every frame.
    assert len(eng.search_calls) < 0.75 * (len(frames) - 1)  # type: ignore[attr-defined]


def test_a_lost_drotrack_is_redetected_over_a_widening_crop(shared_data: Path, nanotrack_dir: Path) -> None:
    """DroTrack reports LOST on frames 8-14 of boat1: NanoTrack searches every one of them,
    wider with every lost frame, returns the boat, and DroTrack is re-initialised on it."""
    frames, gt = _clip(shared_data, "boat1", 18)
    dt = _Scripted(gt, lost=set(range(8, 15)))
    eng = _hybrid(nanotrack_dir, dt)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = {i: eng.update(frames[i]) for i in range(1, 18)}
    h = {i: r.diagnostics.hybrid for i, r in out.items()}  # type: ignore[attr-defined]
    assert all(h[i].consulted and h[i].why == "drotrack lost" for i in range(8, 15))
    assert all(out[i].box is not None and box_iou(out[i].box, gt[i]) >= 0.5 for i in range(8, 15))  # type: ignore[arg-type]
    assert h[8].source == "nano" and dt.inits >= 2


def test_disagreement_lowers_the_confidence_and_enters_the_queue(shared_data: Path, nanotrack_dir: Path) -> None:
    """DroTrack confidently on the background at frames 9-11 of boat1: the check at frame 9
    disagrees, the confidence falls well below DroTrack's 0.9, the frames after it are checked
    too, and the queue names the disagreement."""
    from drotrack_annotate.review_queue import diagnostic_signals

    frames, gt = _clip(shared_data, "boat1", 16)
    dt = _Scripted(gt, wrong={9, 10, 11})
    eng = _hybrid(nanotrack_dir, dt, check_every=3, drift_budget=0.0)  # a check on frame 9
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = {i: eng.update(frames[i]) for i in range(1, 16)}
    h9 = out[9].diagnostics.hybrid  # type: ignore[attr-defined]
    assert h9.consulted and h9.iou < 0.5
    assert h9.decision in ("nano took over", "disagree: kept drotrack")
    assert out[9].confidence < 0.9 * 0.7 or (h9.decision == "nano took over" and box_iou(out[9].box, gt[9]) >= 0.5)  # type: ignore[arg-type]
    assert out[10].diagnostics.hybrid.consulted  # type: ignore[attr-defined]  # a follow-up
    assert diagnostic_signals([out[9].diagnostics.to_dict()])["peer_iou"] < 0.5
    # Agreeing checks keep a high confidence.
    assert out[3].diagnostics.hybrid.decision == "agree" and out[3].confidence >= 0.8  # type: ignore[attr-defined]


@pytest.mark.parametrize("bad", [{"check_every": -1}, {"unsure_every": 1.5}, {"agree_iou": 2.0}, {"max_reach": 0.5},
                                 {"max_jump": -1.0}, {"lookalike_peak": 1.5}, {"output_extent": "yes"}, {"check_cells": 8},
                                 {"check_cells": 17}, {"verdict_lookalike": -0.5}, {"verdict_overlap": 1}, {"spill_to_queue": "no"}, {"hist_to_queue": 0},
                                 {"hist_relative": "on"}, {"px_floor": -1.0}, {"px_in_runs": "no"},
                                 {"lead_after_key": 0}])
def test_bad_hybrid_params_are_refused(bad: dict) -> None:
    from drotrack_annotate.errors import InputError

    with pytest.raises(InputError, match="hybrid"):
        HybridParams(**bad)


def _truck_run(shared_data: Path, nanotrack_dir: Path, **hp: object) -> tuple[list[Box | None], list[float], list[bool]]:
    frames, gt = _clip(shared_data, "truck4_1")
    eng = _hybrid(nanotrack_dir, **hp)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = [eng.update(f) for f in frames[1:]]
    fail = [r.box is None or box_iou(r.box, g) < 0.5 for r, g in zip(out, gt[1:], strict=True)]  # type: ignore[arg-type]
    return [r.box for r in out], [r.confidence for r in out], fail


def test_the_verdict_ranks_the_truck_boxes_a_few_px_off(shared_data: Path, nanotrack_dir: Path) -> None:
    """truck4_1 (the 11x8 px truck, a quarter of whose frames fail by a box 1-3 px off): the
    confidence ranks those failures better with a look-alike peak costing the verdict up to
    all of the score (``verdict_lookalike`` 2.0) and with the verdict scaled by the two boxes'
    IoU (``verdict_overlap``), each alone and more together; the boxes are the same."""
    from drotrack_annotate.review_queue import auroc

    old = {"verdict_lookalike": 0.5, "verdict_overlap": False}
    boxes, conf, fail = _truck_run(shared_data, nanotrack_dir, **old)
    assert sum(fail) >= 30  # the few-px misses are there to rank
    base = auroc([1 - c for c in conf], fail)
    got = {}
    for name, hp in (("lookalike", {"verdict_overlap": False}), ("overlap", {"verdict_lookalike": 0.5}), ("both", {})):
        b, c, f = _truck_run(shared_data, nanotrack_dir, **hp)
        assert b == boxes and f == fail  # the confidence moves no box
        got[name] = auroc([1 - x for x in c], f)
    assert got["lookalike"] > base + 0.05 and got["overlap"] > base + 0.04
    assert got["both"] > max(got["lookalike"], got["overlap"])


def _gull2_with_a_right_but_unsure_drotrack(nanotrack_dir: Path, shared_data: Path, **hp: object) -> tuple[dict, list[Box | None]]:
    frames, gt = _clip(shared_data, "Gull2", 62)
    # DroTrack on the gull but uncertain from frame 13 on, as the real one is there.
    dt = _Scripted(gt, unsure=set(range(13, 62)))
    eng = _hybrid(nanotrack_dir, dt, **hp)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    return {i: eng.update(frames[i]) for i in range(1, 62)}, gt


def test_nanotrack_jumping_to_the_second_gull_is_refused(shared_data: Path, nanotrack_dir: Path) -> None:
    """Gull2, frames 44-55: NanoTrack's best cell jumps from the gull to the second gull
    beside it (a target side and more from where the box was heading) while DroTrack keeps
    moving smoothly on the gull. The hybrid keeps DroTrack's box and lowers the confidence;
    with the guard off NanoTrack takes over and the box leaves the gull."""
    out, gt = _gull2_with_a_right_but_unsure_drotrack(nanotrack_dir, shared_data)
    refused = [i for i, r in out.items() if "look-alike" in r.diagnostics.hybrid.decision]  # type: ignore[attr-defined]
    assert refused and min(refused) >= 40
    on_gull = [box_iou(out[i].box, gt[i]) >= 0.5 for i in range(40, 62)]  # type: ignore[arg-type]
    assert all(on_gull)
    assert max(out[i].confidence for i in refused) < 0.5
    assert all(out[i].status is TrackStatus.UNCERTAIN for i in refused)

    off, _ = _gull2_with_a_right_but_unsure_drotrack(nanotrack_dir, shared_data, max_jump=0.0)
    assert any(r.diagnostics.hybrid.decision == "nano took over" for r in off.values())  # type: ignore[attr-defined]
    assert sum(box_iou(off[i].box, gt[i]) < 0.5 for i in range(40, 62)) >= 10  # type: ignore[arg-type]


def test_the_spill_and_edge_signals_are_measured_on_the_box_the_hybrid_outputs(shared_data: Path, nanotrack_dir: Path) -> None:
    """boat1: every frame's hybrid section carries the spill/edge signals of the output box (the
    box the reviewer sees: DroTrack's centre, NanoTrack's size), and the queue reads those, not
    the ones DroTrack measured on its own box."""
    from drotrack_annotate.review_queue import diagnostic_signals
    from drotrack_annotate.tracker import extent

    frames, gt = _clip(shared_data, "boat1", 10)
    # The spill goes to the queue with spill_to_queue on (off by default: the test below).
    eng = _hybrid(nanotrack_dir, _Scripted(gt), spill_to_queue=True)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    lik = extent.target_likelihood(frames[0], gt[0])  # type: ignore[arg-type]
    assert lik is not None
    for i in range(1, 10):
        r = eng.update(frames[i])
        h = r.diagnostics.hybrid  # type: ignore[attr-defined]
        assert r.box is not None
        assert h.spill == pytest.approx(extent.spill(frames[i], r.box, lik))
        assert h.edges == pytest.approx(extent.edge_spill(frames[i], r.box))
        d = r.diagnostics.to_dict()
        d["confidence"] = {"spill": h.spill + 5.0, "edges": h.edges + 5.0}  # DroTrack's, on another box
        sig = diagnostic_signals([d])
        assert sig["spill"] == pytest.approx(h.spill, abs=1e-3) and sig["edges"] == pytest.approx(h.edges, abs=1e-3)
    off = _hybrid(nanotrack_dir, _Scripted(gt), output_extent=False)
    off.init(frames[0], gt[0])  # type: ignore[arg-type]
    assert math.isnan(off.update(frames[1]).diagnostics.hybrid.spill)  # type: ignore[attr-defined]


def test_a_confident_drotrack_is_checked_on_the_smaller_map_a_lost_one_on_the_full(shared_data: Path, nanotrack_dir: Path) -> None:
    """boat1, DroTrack confident but lost on frames 8-10: the periodic checks search a 12x12
    map (the cheaper 191 px crop), the re-detections of the lost frames the full 16x16 one;
    the checks on the small map still agree with DroTrack's right box."""
    frames, gt = _clip(shared_data, "boat1", 16)
    dt = _Scripted(gt, lost={8, 9, 10})
    eng = _hybrid(nanotrack_dir, dt, drift_budget=0.0)  # checks on frames 3 and 6
    cells: dict[int, int] = {}
    search = eng._nets.search

    def recorded(*a, **k):  # type: ignore[no-untyped-def]
        r = search(*a, **k)
        cells[eng._f] = a[8] if len(a) > 8 else k.get("cells", 16)
        return r

    eng._nets.search = recorded  # type: ignore[method-assign]
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = {i: eng.update(frames[i]) for i in range(1, 16)}
    h = {i: r.diagnostics.hybrid for i, r in out.items()}  # type: ignore[attr-defined]
    assert [cells[i] for i in (3, 6)] == [12, 12] and all(h[i].decision == "agree" for i in (3, 6))
    assert all(cells[i] == 16 and h[i].why == "drotrack lost" for i in (8, 9, 10))
    assert all(box_iou(out[i].box, gt[i]) >= 0.7 for i in range(1, 16))  # type: ignore[arg-type]
    # A target under check_cells_from px a side (truck4_1's 11x8 px truck) is checked on the full map.
    tframes, tgt = _clip(shared_data, "truck4_1", 7)
    tiny = _hybrid(nanotrack_dir, _Scripted(tgt))
    tcells: list[int] = []
    tsearch = tiny._nets.search
    tiny._nets.search = lambda *a, **k: (tcells.append(a[8]), tsearch(*a, **k))[1]  # type: ignore[method-assign]
    tiny.init(tframes[0], tgt[0])  # type: ignore[arg-type]
    for f in tframes[1:]:
        tiny.update(f)
    assert tiny.consulted_frames == [3, 6] and tcells == [16, 16]


def test_hybrid_drotrack_leaves_out_the_stages_that_cost_it() -> None:
    """The hybrid's DroTrack is `angular` without the extent stage, the re-centring and the
    frame-rate rescaling (each measured worse or no better inside the hybrid, at a CPU cost): a
    change to any other default must not slip into the hybrid unmeasured."""
    p = engine_params("hybrid")
    assert p is not None and p.name == "hybrid"
    assert preset("angular").extent.enabled and preset("angular").recentre.enabled and preset("angular").rate.enabled
    assert not p.extent.enabled and not p.recentre.enabled and not p.rate.enabled
    base = preset("angular")
    assert dataclasses.replace(p, name=base.name, extent=base.extent, recentre=base.recentre, rate=base.rate) == base


def _gull2_queue_auroc(shared_data: Path, nanotrack_dir: Path, **hp: object) -> tuple[float, list[Box | None]]:
    """The review queue's AUROC on Gull2 after one forward run (``track --box GT0``, ``queue``)."""
    from drotrack_annotate.effort import first_run
    from drotrack_annotate.review_queue import frame_scores, queue_quality, rank, score_frames

    frames, gt = _clip(shared_data, "Gull2")
    h, w = frames[0].shape[:2]
    labels, extras = first_run(lambda: _hybrid(nanotrack_dir, **hp), lambda i: frames[i], gt, w, h)
    scores = frame_scores(rank(score_frames(labels, extras), None), len(gt))
    boxes = [lab.box for lab in labels]
    return queue_quality(scores, boxes, gt).auroc, boxes


def test_the_queue_leaves_out_the_colour_spill_when_the_hybrid_says_so(shared_data: Path, nanotrack_dir: Path) -> None:
    """Gull2: the output box's colour spill is higher on the right frames (the gull's wings
    spread past any box) than on the failures; with ``spill_to_queue`` off the queue leaves it
    out (the edges stay) and ranks the failures better; the boxes are the same."""
    from drotrack_annotate.review_queue import diagnostic_signals

    on, boxes_on = _gull2_queue_auroc(shared_data, nanotrack_dir, spill_to_queue=True)
    off, boxes_off = _gull2_queue_auroc(shared_data, nanotrack_dir, spill_to_queue=False)
    assert boxes_on == boxes_off
    assert off > on + 0.02
    d = {"confidence": {"spill": 1.2, "edges": 0.9, "hist": 0.4},
         "hybrid": {"spill": 1.1, "edges": 0.8, "queue_spill": False, "source": "drotrack"}}
    sig = diagnostic_signals([d])
    assert "spill" not in sig and sig["edges"] == pytest.approx(0.8) and sig["hist"] == pytest.approx(0.4)
    d["hybrid"]["queue_spill"] = True  # type: ignore[index]
    assert diagnostic_signals([d])["spill"] == pytest.approx(1.1)


def test_the_hybrid_reports_its_colour_level_and_its_px_error(shared_data: Path, nanotrack_dir: Path) -> None:
    """truck4_1, 40 frames: every frame's ``appearance`` is DroTrack's histogram similarity over
    the median of this run's earlier ones (capped at 1; NaN where the box is NanoTrack's) and
    its ``px_error`` the floor plus how far NanoTrack's offset from DroTrack moved between the
    last two checks; both off, neither is reported. The boxes are the same either way."""
    frames, gt = _clip(shared_data, "truck4_1", 40)
    eng = _hybrid(nanotrack_dir)
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = [eng.update(f) for f in frames[1:]]
    hists: list[float] = []
    prev: tuple[float, float] | None = None
    moved = 0.0
    for r in out:
        h = r.diagnostics.hybrid  # type: ignore[attr-defined]
        if h.consulted and h.drotrack_box:
            n, d = Box(*h.nano_box), Box(*h.drotrack_box)
            off = (n.cx - d.cx, n.cy - d.cy)
            moved = math.hypot(off[0] - prev[0], off[1] - prev[1]) if prev is not None else 0.0
            prev = off
        assert h.px_error == pytest.approx(1.5 + moved, abs=1e-9)
        v = r.diagnostics.confidence.hist
        assert h.queue_hist_relative
        if h.source == "drotrack" and math.isfinite(v):
            want = min(1.0, v / max(float(np.median(hists)), 0.05)) if len(hists) >= 3 else v
            assert h.appearance == pytest.approx(want, abs=1e-9)
            hists.append(v)
        else:
            assert math.isnan(h.appearance)
    got = [r.diagnostics.hybrid for r in out]  # type: ignore[attr-defined]
    assert any(h.px_error > 2.0 for h in got), "DroTrack drifts against NanoTrack on the truck"
    assert any(h.appearance < 0.95 for h in got) and any(math.isnan(h.appearance) for h in got)
    off = _hybrid(nanotrack_dir, hist_relative=False, px_floor=0.0)
    off.init(frames[0], gt[0])  # type: ignore[arg-type]
    off_out = [off.update(f) for f in frames[1:]]
    assert [r.box for r in off_out] == [r.box for r in out]
    assert all(math.isnan(r.diagnostics.hybrid.px_error) and not r.diagnostics.hybrid.queue_hist_relative for r in off_out)  # type: ignore[attr-defined]


def _queue_auroc(shared_data: Path, nanotrack_dir: Path, seq: str, **hp: object) -> tuple[float, list[Box | None]]:
    """The review queue's AUROC after one forward run (``track --box GT0``, ``queue``)."""
    from drotrack_annotate.effort import first_run
    from drotrack_annotate.review_queue import frame_scores, queue_quality, rank, score_frames

    frames, gt = _clip(shared_data, seq)
    h, w = frames[0].shape[:2]
    labels, extras = first_run(lambda: _hybrid(nanotrack_dir, **hp), lambda i: frames[i], gt, w, h)
    scores = frame_scores(rank(score_frames(labels, extras), None), len(gt))
    boxes = [lab.box for lab in labels]
    return queue_quality(scores, boxes, gt).auroc, boxes


@pytest.mark.parametrize(("seq", "gain"), [("wakeboard10", 0.03), ("truck4_1", 0.02)])
def test_the_queue_ranks_the_few_px_failures_better_with_the_colour_level_and_the_px_error(
        shared_data: Path, nanotrack_dir: Path, seq: str, gain: float) -> None:
    """wakeboard10's 6-30 px rider and truck4_1's 11x8 px truck, whose failures are boxes 1-3 px
    off: the queue ranks them better with the colour figure against the run's usual level
    (``hist_relative``) and the IoU a box would lose at its expected px error (``px_floor``)
    than with both off (the seventh round's queue); the boxes are the same."""
    on, boxes_on = _queue_auroc(shared_data, nanotrack_dir, seq)
    off, boxes_off = _queue_auroc(shared_data, nanotrack_dir, seq, hist_relative=False, px_floor=0.0)
    assert boxes_on == boxes_off
    assert on > off + gain


def test_the_extent_signals_are_measured_once_and_not_at_all_where_track_writes_only_boxes(shared_data: Path, nanotrack_dir: Path) -> None:
    """truck4_1, 20 frames: inside the hybrid DroTrack's own spill/edges (on a box the hybrid
    does not output, and which the queue does not read) are not measured, the output box's are;
    ``queue_signals`` off (``track`` writing boxes only: it looks for the attribute) measures
    neither. Every box, status and confidence is the same three ways."""
    from drotrack_annotate.tracker.engines import make_engine

    frames, gt = _clip(shared_data, "truck4_1", 20)
    assert make_engine("hybrid", nano_dir=nanotrack_dir).queue_signals is True  # type: ignore[union-attr]
    runs = []
    for signals in (True, False):
        eng = HybridEngine(engine_params("hybrid"), nano_dir=nanotrack_dir)
        eng.queue_signals = signals
        assert eng._dt.queue_signals is False  # type: ignore[attr-defined]
        eng.init(frames[0], gt[0])  # type: ignore[arg-type]
        runs.append([eng.update(f) for f in frames[1:]])
    on, off = runs
    for a, b in zip(on, off):
        assert a.box == b.box and a.status == b.status and a.confidence == b.confidence
        assert math.isnan(a.diagnostics.confidence.edges) and math.isnan(a.diagnostics.confidence.spill)  # type: ignore[attr-defined]
        assert math.isfinite(a.diagnostics.hybrid.edges)  # type: ignore[attr-defined]
        assert math.isnan(b.diagnostics.hybrid.edges)  # type: ignore[attr-defined]
    # Without the output box's own signals, DroTrack's are the queue's: measured again.
    eng = HybridEngine(engine_params("hybrid"), nano_dir=nanotrack_dir, hybrid=HybridParams(output_extent=False))
    assert eng._dt.queue_signals is True  # type: ignore[attr-defined]
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    assert math.isfinite(eng.update(frames[1]).diagnostics.confidence.edges)  # type: ignore[attr-defined]


def test_the_periodic_checks_are_spaced_by_the_drift_they_catch(shared_data: Path, nanotrack_dir: Path) -> None:
    """DroTrack confident on the ground truth: on boat1's 155x319 px boat the drift measured
    between checks (NanoTrack's offset from DroTrack) costs the box under ``drift_budget``'s IoU
    over longer gaps, and the checks spread out (up to ``max_check_every``); on truck4_1's 11x8
    px truck the 1.5 px floor alone costs more, and the checks stay every 3rd frame; with the
    budget 0 both are every 3rd frame."""
    frames, gt = _clip(shared_data, "boat1", 40)
    eng = _hybrid(nanotrack_dir, _Scripted(gt))
    eng.init(frames[0], gt[0])  # type: ignore[arg-type]
    out = [eng.update(f) for f in frames[1:]]
    gaps = np.diff([0, *eng.consulted_frames])
    assert gaps.min() >= 3 and gaps.max() > 3 and gaps.max() <= HybridParams().max_check_every
    assert len(eng.consulted_frames) < 13
    assert min(box_iou(r.box, g) for r, g in zip(out, gt[1:], strict=True)) >= 0.7  # type: ignore[arg-type]
    off = _hybrid(nanotrack_dir, _Scripted(gt), drift_budget=0.0)
    off.init(frames[0], gt[0])  # type: ignore[arg-type]
    for f in frames[1:]:
        off.update(f)
    assert off.consulted_frames == list(range(3, 40, 3))
    frames, gt = _clip(shared_data, "truck4_1", 30)
    truck = _hybrid(nanotrack_dir, _Scripted(gt))
    truck.init(frames[0], gt[0])  # type: ignore[arg-type]
    for f in frames[1:]:
        truck.update(f)
    assert truck.consulted_frames == list(range(3, 30, 3))


def test_bad_drift_spacing_values_are_refused() -> None:
    from drotrack_annotate.errors import InputError

    for bad in ({"drift_budget": 1.5}, {"drift_budget": -0.1}, {"drift_floor": -1.0}, {"max_check_every": -1}, {"max_check_every": 2.5}):
        with pytest.raises(InputError):
            HybridParams(**bad)  # type: ignore[arg-type]

def test_the_queue_leads_no_run_from_the_frame_after_a_drawn_box(shared_data: Path, nanotrack_dir: Path) -> None:
    """truck4_1's 11x8 px truck: its box is suspicious on nearly every frame (the edge term),
    so one run spans the clip from the frame after the reviewer's box, and with
    ``lead_after_key`` on that frame, right, was raised to the top of the queue. Off (the
    hybrid's default), frame 1 ranks by its own signals and the queue ranks the failures
    better; the boxes are the same."""
    from drotrack_annotate.effort import first_run
    from drotrack_annotate.review_queue import frame_scores, queue_quality, rank, score_frames

    frames, gt = _clip(shared_data, "truck4_1")
    h, w = frames[0].shape[:2]
    got = {}
    for lead in (True, False):
        labels, extras = first_run(lambda: _hybrid(nanotrack_dir, lead_after_key=lead), lambda i: frames[i], gt, w, h)
        items = {it.frame: it for it in score_frames(labels, extras)}
        scores = frame_scores(rank(list(items.values()), None), len(gt))
        got[lead] = (items, queue_quality(scores, [lab.box for lab in labels], gt).auroc, [lab.box for lab in labels], extras)
    (led, auroc_led, boxes_led, _), (own, auroc_own, boxes_own, ex) = got[True], got[False]
    assert boxes_led == boxes_own
    assert box_iou(boxes_own[1], gt[1]) >= 0.5, "frame 1 is right"  # type: ignore[arg-type]
    assert led[1].reasons[0].startswith("failure starts") and not own[1].reasons[0].startswith("failure starts")
    assert own[1].score < led[1].score
    assert auroc_own > auroc_led
    assert all(e.get("key_start") == 0.0 and "px_in_runs" not in e for f, e in ex.items() if "px_error" in e)
