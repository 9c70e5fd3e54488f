"""The box-too-small signals (tracker/extent.py: colour and edge spill) and the queue's use of them.

A box with the right centre and the wrong size is the failure no motion cue sees (Gull2: the
gull opens its wings, the box keeps its size). Here a target doubles on a drone-like ground
(synth.py's) under a box that keeps its first size: the target's colour spills into the
box's ring, and the queue ranks exactly the frames whose box is wrong first, while the
tracker's confidence (unchanged) says nothing.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate import review_queue as rq
from drotrack_annotate.bench import pooled_queue_quality
from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.effort import first_run
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.synth import make_small
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import extent
from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus

CX, CY = 160.0, 120.0
SIDE0 = 24.0
N = 40


def _side(i: int) -> float:
    """The target's side: SIDE0 for 15 frames, then growing to twice that by the end."""
    return SIDE0 if i < 15 else SIDE0 * (1.0 + (i - 14) / (N - 15))


def _frame(i: int, ground: np.ndarray) -> np.ndarray:
    img = ground.copy()
    s = _side(i)
    x0, y0, x1, y1 = (int(round(v)) for v in (CX - s / 2, CY - s / 2, CX + s / 2, CY + s / 2))
    rng = np.random.default_rng(i)
    patch = np.clip(np.array([40, 70, 215]) + rng.normal(0, 12, (y1 - y0, x1 - x0, 3)), 0, 255)
    img[y0:y1, x0:x1] = patch.astype(np.uint8)  # a textured red target, unlike the ground
    return img


@pytest.fixture(scope="module")
def clip() -> list[np.ndarray]:
    ground = make_small(1).frame(0)
    return [_frame(i, ground) for i in range(N)]


def _box(side: float) -> Box:
    return Box(CX - side / 2, CY - side / 2, side, side)


def test_spill_is_low_on_a_fitting_box_and_rises_as_the_target_outgrows_it(clip) -> None:
    lik = extent.target_likelihood(clip[0], _box(SIDE0))
    assert lik is not None
    frozen = [extent.spill(f, _box(SIDE0), lik) for f in clip]
    fitting = [extent.spill(f, _box(_side(i)), lik) for i, f in enumerate(clip)]
    assert max(frozen[:15]) < rq.SPILL_LOW, frozen[:15]
    assert max(fitting) < rq.SPILL_LOW, fitting  # a box that grows with the target: no spill
    assert frozen[-1] > 0.9, frozen[-1]  # the ring (twice the box) as target-coloured as the inside
    # Monotone with the target's growth (up to pixel rounding).
    assert all(b >= a - 0.05 for a, b in zip(frozen[15:], frozen[16:])), frozen[15:]


def _water_frame(i: int) -> np.ndarray:
    """Flat water (faint noise) and a patterned target (a 4-px checkerboard, the structure of
    feathers or a vehicle's parts), its side as ``_side``; colours shared with the water."""
    rng = np.random.default_rng(100 + i)
    img = np.clip(np.array([120, 115, 100]) + rng.normal(0, 2, (240, 320, 3)), 0, 255).astype(np.uint8)
    s = _side(i)
    x0, y0, x1, y1 = (int(round(v)) for v in (CX - s / 2, CY - s / 2, CX + s / 2, CY + s / 2))
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dark = ((yy // 4 + xx // 4) % 2).astype(bool)
    img[y0:y1, x0:x1][dark] = (60, 58, 50)
    img[y0:y1, x0:x1][~dark] = (125, 120, 105)
    return img


def test_edge_spill_is_low_on_a_fitting_box_and_high_when_the_target_outgrows_it() -> None:
    clip = [_water_frame(i) for i in range(N)]
    frozen = [extent.edge_spill(f, _box(SIDE0)) for f in clip]
    fitting = [extent.edge_spill(f, _box(_side(i))) for i, f in enumerate(clip)]
    assert max(frozen[:15]) < rq.EDGE_LOW, frozen[:15]
    assert max(fitting) < rq.EDGE_LOW, fitting  # a box that grows with the target
    assert frozen[-1] > rq.EDGE_HIGH * 0.9, frozen[-1]  # the ring as patterned as the inside
    assert all(b >= a - 0.05 for a, b in zip(frozen[15:], frozen[16:])), frozen[15:]
    # A box beside the target (its own size, one side off): the edges are around it.
    assert extent.edge_spill(clip[0], Box(CX - SIDE0 / 2 + SIDE0 * 0.8, CY - SIDE0 / 2, SIDE0, SIDE0)) > 2 * frozen[0]
    # A large box is measured on a shrunk patch: same answer within a little.
    big = cv2.resize(clip[-1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
    b4 = Box(4 * (CX - SIDE0 / 2), 4 * (CY - SIDE0 / 2), 4 * SIDE0, 4 * SIDE0)
    assert abs(extent.edge_spill(big, b4) - frozen[-1]) < 0.25 * frozen[-1], (extent.edge_spill(big, b4), frozen[-1])


def test_spill_is_nan_where_there_is_nothing_to_compare(clip) -> None:
    lik = extent.target_likelihood(clip[0], _box(SIDE0))
    assert lik is not None
    h, w = clip[0].shape[:2]
    assert math.isnan(extent.spill(clip[0], Box(w + 10, 10, 20, 20), lik))  # outside the frame
    assert math.isnan(extent.spill(clip[0], Box(0, 0, w, h), lik))  # no ring inside the frame
    assert math.isnan(extent.edge_spill(clip[0], Box(w + 10, 10, 20, 20)))
    assert math.isnan(extent.edge_spill(clip[0], Box(0, 0, w, h)))
    assert math.isnan(extent.edge_spill(np.full_like(clip[0], 90), Box(100, 100, 20, 20)))  # flat inside
    assert extent.target_likelihood(clip[0], Box(w + 10, 10, 20, 20)) is None


def test_queue_ranks_the_frames_where_the_box_stays_small_first(clip) -> None:
    """The tracker's box keeps its size at a steady 0.9 confidence while the target doubles:
    the frames where the target has outgrown the box most come first, all of them wrong, and
    the queue ranks wrong frames above right ones where without the signal it cannot."""
    lik = extent.target_likelihood(clip[0], _box(SIDE0))
    assert lik is not None
    labels = [FrameLabel(0, _box(SIDE0), source=BoxSource.CORRECTED)]
    extras = {}
    for i in range(1, N):
        labels.append(FrameLabel(i, _box(SIDE0), source=BoxSource.PROPOSAL, confidence=0.9, status=TrackStatus.TRACKING))
        extras[i] = rq.diagnostic_signals([{"confidence": {"spill": extent.spill(clip[i], _box(SIDE0), lik)}}])
    items = rq.rank(rq.score_frames(labels, extras), None)
    gt = [_box(_side(i)) for i in range(N)]
    outgrown = {i for i in range(1, N) if _side(i) >= 1.7 * SIDE0}  # the ring is mostly target
    assert len(outgrown) >= 5
    assert {it.frame for it in items[: len(outgrown)]} == outgrown
    assert all(rq.box_iou(labels[f].box, gt[f]) < 0.5 for f in outgrown)  # type: ignore[arg-type]
    assert all(any("spills past the box" in r for r in it.reasons) for it in items[: len(outgrown)])
    right = [it for it in items if rq.box_iou(labels[it.frame].box, gt[it.frame]) >= 0.5]  # type: ignore[arg-type]
    assert not right, right  # at 0.9 confidence and no spill a right frame is not worth a look
    q = rq.queue_quality(rq.frame_scores(items, N), [lab.box for lab in labels], gt)
    assert q.failures >= 10 and q.frames - q.failures >= 10, q
    # Without the signal the same queue cannot tell (one confidence everywhere): chance.
    bare = rq.rank(rq.score_frames(labels, {}), None)
    q0 = rq.queue_quality(rq.frame_scores(bare, N), [lab.box for lab in labels], gt)
    assert q0.silent_auroc == 0.5
    assert q.silent_auroc >= 0.75, q


def test_drotrack_reports_the_spill_of_its_box_without_it_moving_a_box(clip) -> None:
    """The tracker puts the final box's spill in every frame's diagnostics; the signal is the
    queue's, so the same run with it knocked out gives the same boxes."""
    def run(knock_out: bool) -> tuple[list, list[float]]:
        # The re-centring (recentre.*) reads the same likelihood table and does move boxes.
        t = DroTrack(DroTrackParams.from_dict({"recentre": {"enabled": False}}, preset("angular")))
        t.init(clip[0], _box(SIDE0))
        if knock_out:
            t._likelihood = None  # noqa: SLF001 -- what a tracker without the signal does
        res = [t.update(f) for f in clip[1:]]
        conf = [r.diagnostics.to_dict()["confidence"] for r in res]
        assert all((c["spill"] is None) == (c["edges"] is None) for c in conf)
        return [(r.box, r.status, r.confidence) for r in res], [c["spill"] for c in conf]

    with_sig, spills = run(False)
    without, none_spills = run(True)
    assert with_sig == without
    assert all(s is None for s in none_spills)
    shown = [s for (b, _st, _c), s in zip(with_sig, spills) if b is not None]
    assert shown and all(s is not None and math.isfinite(s) for s in shown)
    assert min(shown[:10]) < rq.SPILL_LOW, shown[:10]  # the target still fits the first box


# -- on the six real sequences -----------------------------------------------------------------
REAL_N = 150  # frames per sequence (Gull2's wings, wakeboard4's spray, truck4_1's tree are inside)
REAL_SEQS = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")


@pytest.fixture(scope="module")
def first_runs(shared_data: Path) -> dict[str, tuple[list[FrameLabel], dict, list[Box | None]]]:
    """Each sequence tracked forward from frame 0's ground truth with the default preset, as
    ``track S --box GT0`` leaves a session (the queue's labels and inputs)."""
    out = {}
    for name in REAL_SEQS:
        d = shared_data / name
        files = sorted((d / "img").glob("*.jpg"))[:REAL_N]
        frames = [cv2.imread(str(f)) for f in files]
        gt = read_boxes(d / f"{name}.txt")[:REAL_N]
        h, w = frames[0].shape[:2]
        labels, extras = first_run(lambda: DroTrack("angular"), frames.__getitem__, gt, w, h)
        out[name] = (labels, extras, gt)
    return out


def _quality(runs: dict) -> tuple[rq.QueueQuality, dict[str, rq.QueueQuality]]:
    parts, per = [], {}
    for name, (labels, extras, gt) in runs.items():
        s = rq.frame_scores(rq.rank(rq.score_frames(labels, extras), None), len(labels))
        b = [lab.box for lab in labels]
        per[name] = rq.queue_quality(s, b, gt)
        parts.append((s, b, gt))
    return pooled_queue_quality(parts), per


def test_real_queue_ranks_wrong_boxes_first_and_the_spill_is_why(first_runs, monkeypatch) -> None:
    """Pooled over the six (measured 0.903 over these 150 frames each; 0.913 / 0.897 over the
    whole clips, benchmarks/FAILURES.md); without the colour and edge spill, 0.816."""
    q, per = _quality(first_runs)
    assert 0.87 <= q.auroc < 0.995, q
    assert 0.87 <= q.silent_auroc < 0.995, q
    # wakeboard10 0.832 -> 0.726 with the extent stage (its box follows the rider: half the
    # failures, and the remaining near misses rank worse; benchmarks/FAILURES.md, fourth round)
    floors = {"Gull2": 0.60, "wakeboard10": 0.68, "truck4_1": 0.74, "wakeboard4": 0.70}  # 0.650 0.726 0.799 0.755
    for name, floor in floors.items():
        assert per[name].auroc >= floor, (name, per[name])
    for key in ("spill", "edges"):  # nearly every shown box has both
        assert sum(key in ex for _l, extras, _g in first_runs.values() for ex in extras.values()) > 0.8 * len(REAL_SEQS) * (REAL_N - 1)
    monkeypatch.setattr(rq, "EDGE_WEIGHT", 0.0)
    q_colour, _ = _quality(first_runs)
    monkeypatch.setattr(rq, "SPILL_WEIGHT", 0.0)
    q0, _ = _quality(first_runs)
    assert q.auroc >= q_colour.auroc + 0.02, (q, q_colour)  # 0.859 with the colour alone
    assert q_colour.auroc >= q0.auroc + 0.02, (q_colour, q0)
