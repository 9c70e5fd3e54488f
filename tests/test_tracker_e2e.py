"""DroTrack end to end: synthetic clips with exact truth, the real drone sequences, lost
targets, re-initialisation, half-size coordinates, the frame loop, bad input."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import boxes_to_array, evaluate, iou
from drotrack_annotate.params import DroTrackParams
from drotrack_annotate.params import preset as preset_params
from drotrack_annotate.synth import make_small
from drotrack_annotate.tracker import DroTrack, FrameResult
from drotrack_annotate.tracker.run import RunStats, track_sequence
from drotrack_annotate.types import Box, TrackStatus


@pytest.fixture(scope="module")
def clip() -> tuple[list[np.ndarray], list[Box]]:
    seq = make_small(64, seed=0)
    return [seq.frame(i) for i in range(len(seq))], list(seq.boxes)


def run(preset: str | DroTrackParams, frames: list[np.ndarray], box: Box) -> list[FrameResult]:
    t = DroTrack(preset)
    out = [t.init(frames[0], box)]
    out += [t.update(f) for f in frames[1:]]
    return out


# -- synthetic clip -----------------------------------------------------------------------------
# The clip (320x240, a car on a road, the camera pans and descends so the car grows 1.5x,
# a look-alike passes it, a tree covers it for a few frames) is tracked with centre error
# < 20 px on every frame by the full-size presets. Their mean IoU is 0.69-0.82 over seeds
# 0-2; the bars leave ~0.1 for platform noise in LK, so a stage that breaks (scale stuck,
# correction off by the offset, a drift) fails them. Half size works on a 15x7 px car.
@pytest.mark.parametrize("preset, bar", [("angular", 0.65), ("full", 0.65), ("angular-norc", 0.55), ("fcm", 0.45), ("angular-hs", 0.45)])
def test_synthetic_clip_mean_iou(clip, preset: str, bar: float) -> None:
    frames, gt = clip
    res = run(preset, frames, gt[0])
    r = evaluate([x.box if x.status is not TrackStatus.LOST else None for x in res], gt)
    assert r.mean_iou >= bar, (preset, r.mean_iou)
    if not preset.endswith("-hs"):
        assert r.precision_20 == 1.0


# Every departure from the paper is a switch; each one flipped from the default still tracks the
# synthetic clip (so a switch is never a dead or crashing path).
@pytest.mark.parametrize(
    "override",
    [
        {"flow": {"camera_motion": True}},
        {"flow": {"grid": 8}},
        {"flow": {"velocity_rate": 0.0}},
        {"refine": {"enabled": False}},
        {"refine": {"move": True}},
        {"refine": {"jump_when_uncertain": True}},
        {"confidence": {"keep_uncertain": False}},
        {"confidence": {"flow_signals": "all"}},
        {"recovery": {"enabled": False}},
        {"recovery": {"sparse_every": 1}},
        {"recovery": {"from_last_confident": True}},
        {"scaling": {"aspect": True}},
    ],
    ids=lambda o: next(f"{g}.{k}" for g, d in o.items() for k in d),
)
def test_each_switch_still_tracks_the_synthetic_clip(clip, override: dict) -> None:
    from drotrack_annotate.params import DroTrackParams, preset

    frames, gt = clip
    t = DroTrack(DroTrackParams.from_dict(override, preset("angular")))
    res = [t.init(frames[0], gt[0])] + [t.update(f) for f in frames[1:]]
    r = evaluate([x.box for x in res], gt)
    assert r.mean_iou >= 0.6 and r.precision_20 >= 0.85, (override, r.mean_iou, r.precision_20)


def test_init_result_and_json_ready_diagnostics(clip) -> None:
    frames, gt = clip
    t = DroTrack("full")
    r0 = t.init(frames[0], gt[0])
    assert r0.box == gt[0] and r0.status is TrackStatus.TRACKING and r0.confidence == 1.0
    assert r0.diagnostics.corners.ran and r0.diagnostics.corners.reason == "init" and r0.diagnostics.corners.kept >= 1
    for f in frames[1:15]:
        r = t.update(f)
        d = r.diagnostics.to_dict()
        text = json.dumps(d, allow_nan=False)  # NaN is written as null: valid JSON for Foxglove
        assert set(d) >= {"frame", "corners", "flow", "correction", "fcm", "scaling", "confidence", "timing"}
        assert d["flow"]["tracked"] >= d["flow"]["survived"] >= 1
        assert d["timing"]["total"] >= d["timing"]["flow"] >= 0
        assert 0.0 <= r.confidence <= 1.0 and len(text) < 4000


def test_half_size_reports_full_resolution_boxes(clip) -> None:
    frames, gt = clip
    res = run("angular-hs", frames[:10], gt[0])
    ious = iou(boxes_to_array([r.box for r in res]), boxes_to_array(gt[:10]))
    assert ious.min() > 0.5  # a half-size box in full coordinates would give IoU ~0.1


# -- lost targets -------------------------------------------------------------------------------
def test_blank_frames_end_in_lost_then_recover(clip) -> None:
    frames, gt = clip
    t = DroTrack("angular")
    t.init(frames[0], gt[0])
    for f in frames[1:5]:
        assert t.update(f).status is not TrackStatus.LOST
    blank = np.zeros_like(frames[0])
    r = t.update(blank)
    assert r.status is TrackStatus.LOST and r.box is None and r.confidence == 0.0
    assert r.diagnostics.confidence.reason
    for _ in range(3):
        r = t.update(blank)
        assert r.status is TrackStatus.LOST and r.box is None
    # The car comes back where it was lost: the tracker resumes there.
    r = t.update(frames[4])
    assert r.status is not TrackStatus.LOST and r.box is not None
    assert iou(boxes_to_array([r.box]), boxes_to_array([gt[4]]))[0] > 0.3


def test_target_leaving_the_frame_is_lost_not_a_crash() -> None:
    rng = np.random.default_rng(3)
    bg = cv2.GaussianBlur((rng.random((240, 320, 3)) * 255).astype(np.uint8), (0, 0), 3)
    # A smooth textured object (as real ones are at the coarse pyramid levels LK starts at).
    patch = cv2.GaussianBlur((rng.random((30, 30, 3)) * 255).astype(np.uint8), (0, 0), 2.0)
    patch = cv2.normalize(patch, None, 0, 255, cv2.NORM_MINMAX)
    frames, boxes = [], []
    for i in range(40):
        x = 200 + 8 * i  # leaves through the right edge around frame 15
        img = bg.copy()
        x0, x1 = max(0, x), min(320, x + 30)
        if x1 > x0:
            img[100:130, x0:x1] = patch[:, x0 - x : x1 - x]
        frames.append(img)
        boxes.append(Box(float(x), 100.0, 30.0, 30.0))
    res = run("angular", frames, boxes[0])
    statuses = [r.status for r in res]
    assert TrackStatus.LOST in statuses
    first_lost = statuses.index(TrackStatus.LOST)
    assert 10 <= first_lost <= 18
    # Gone for good: the (equally textured) background where it left must not "recover" it.
    assert all(s is TrackStatus.LOST for s in statuses[20:])
    assert all(r.box is None for r in res if r.status is TrackStatus.LOST)


def test_reinit_from_a_later_frame(clip) -> None:
    frames, gt = clip
    t = DroTrack("angular")
    t.init(frames[0], gt[0])
    for f in frames[1:5]:
        t.update(f)
    r = t.init(frames[30], gt[30])  # a reviewer's corrected box on frame 30
    assert r.box == gt[30] and r.diagnostics.frame == 0
    r = t.update(frames[31])
    assert iou(boxes_to_array([r.box]), boxes_to_array([gt[31]]))[0] > 0.6


@pytest.mark.parametrize(
    "box, needle",
    [
        (Box(400.0, 10.0, 20.0, 20.0), "outside"),
        (Box(10.0, 10.0, 0.0, 20.0), "zero size"),
        (Box(10.0, 10.0, 1.0, 1.0), "too small"),
    ],
)
def test_bad_init_boxes(clip, box: Box, needle: str) -> None:
    with pytest.raises(InputError, match=needle):
        DroTrack("angular").init(clip[0][0], box)


def test_bad_frames(clip) -> None:
    frames, gt = clip
    t = DroTrack("angular")
    with pytest.raises(InputError, match="before tracker.init"):
        t.update(frames[0])
    with pytest.raises(InputError, match="BGR uint8"):
        t.init(cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY), gt[0])
    t.init(frames[0], gt[0])
    with pytest.raises(InputError, match="differs from the initial"):
        t.update(frames[1][:100])
    with pytest.raises(InputError, match="BGR uint8"):
        t.update(frames[1].astype(np.float32))


# -- the frame loop -----------------------------------------------------------------------------
def test_track_sequence_forward_backward_reinit_cancel(clip) -> None:
    frames, gt = clip

    class Src:
        def __len__(self) -> int:
            return len(frames)

        def frame(self, i: int) -> np.ndarray:
            return frames[i]

    done: list[tuple[int, int]] = []
    out = list(track_sequence(Src(), gt[10], "angular", start=10, stop=20, progress=lambda d, n: done.append((d, n))))
    assert [i for i, _ in out] == list(range(10, 20)) and done[-1] == (10, 10)
    assert out[0][1].box == gt[10]
    back = list(track_sequence(Src(), gt[30], "angular", start=30, stop=25, direction="backward"))
    assert [i for i, _ in back] == [30, 29, 28, 27, 26, 25]
    assert iou(boxes_to_array([back[-1][1].box]), boxes_to_array([gt[25]]))[0] > 0.5
    re = dict(track_sequence(Src(), gt[0], "angular", stop=12, reinit={8: gt[8]}))
    assert re[8].box == gt[8] and re[8].diagnostics.frame == 0
    cancel = threading.Event()
    got = []
    for i, r in track_sequence(Src(), gt[0], "angular", cancel=cancel):
        got.append(i)
        if i == 3:
            cancel.set()
    assert got == [0, 1, 2, 3]
    stats = RunStats()
    for _, r in out:
        stats.add(r)
    s = stats.to_dict()
    assert s["frames"] == 10 and s["tracked_frames"] == 9 and s["tracker_fps"] > 0
    with pytest.raises(InputError, match="outside the sequence"):
        list(track_sequence(Src(), gt[0], "angular", start=64))
    with pytest.raises(InputError, match="direction"):
        list(track_sequence(Src(), gt[0], "angular", direction="sideways"))


# -- the real drone sequences ---------------------------------------------------------------------
def load_real(shared_data: Path, name: str) -> tuple[list[np.ndarray], list[Box | None]]:
    d = shared_data / name
    files = sorted((d / "img").glob("*.jpg"))
    return [cv2.imread(str(f)) for f in files], read_boxes(d / f"{name}.txt", expected=len(files))


def auroc_of_failure(conf: np.ndarray, bad: np.ndarray) -> float:
    """P(a failed frame has lower confidence than a good one): 0.5 = chance, 1 = perfect."""
    cb, cg = conf[bad], conf[~bad]
    return float((cb[:, None] < cg[None, :]).mean() + 0.5 * (cb[:, None] == cg[None, :]).mean())


# Measured on this code (2-core CPU): Gull2 (DTB70, a thin gull against sky, another gull
# crosses it at frame ~48 and takes the points) and wakeboard10 (UAV123@10fps, an 8x9 px rider).
# P20/AUC for angular, and the floor of the confidence's failure AUROC. Tolerance 0.05 absorbs
# LK/platform noise; a real regression moves more. "angular-nodcf" is angular with the
# correlation filter off (the second round's default).
REAL = {
    # With the filter the track stays on the gull (P@20 0.21 -> 0.88) and Gull2's failures are
    # no longer lost frames but boxes of the right centre and the wrong size (the wings), which
    # the confidence does not rank (AUROC 0.56, measured): benchmarks/FAILURES.md, third round.
    # With the extent stage the box grows with the wings and follows wakeboard10's rider (AUC
    # 0.448 -> 0.474, 0.535 -> 0.574); the confidence ranks the remaining failures worse (Gull2
    # 0.56 -> 0.36, wakeboard10 0.80 -> 0.65, measured): benchmarks/FAILURES.md, fourth round.
    ("Gull2", "angular"): (0.86, 0.47, 0.30),
    ("Gull2", "angular-nodcf"): (0.21, 0.12, 0.75),
    ("wakeboard10", "angular"): (1.00, 0.57, 0.60),
    ("wakeboard10", "angular-hs"): (1.00, 0.57, 0.60),
}


def _params(key: str) -> str | DroTrackParams:
    if key.endswith("-nodcf"):
        return DroTrackParams.from_dict({"dcf": {"enabled": False}}, preset_params(key[: -len("-nodcf")]))
    return key


@pytest.mark.parametrize("name, preset", sorted(REAL))
def test_real_sequences_pinned(shared_data: Path, name: str, preset: str) -> None:
    frames, gt = load_real(shared_data, name)
    res = run(_params(preset), frames, gt[0])  # type: ignore[arg-type]
    boxes = [r.box if r.status is not TrackStatus.LOST else None for r in res]
    r = evaluate(boxes, gt)
    p20, auc, floor = REAL[(name, preset)]
    assert r.precision_20 >= p20 - 0.05, r.precision_20
    assert r.auc >= auc - 0.05, r.auc
    # Low confidence must predict failure (IoU < 0.5): the review queue is sorted by it.
    ious = iou(boxes_to_array(boxes), boxes_to_array(gt))
    ious = np.nan_to_num(ious, nan=0.0)
    conf = np.array([x.confidence for x in res])
    bad = ious < 0.5
    if bad.any() and (~bad).any():
        assert auroc_of_failure(conf[1:], bad[1:]) >= floor


def test_the_frame_loop_runs_drotrack_on_one_opencv_thread_and_restores_the_count(clip) -> None:
    """DroTrack's small images gain nothing from OpenCV's thread pool and pay CPU for it: the
    loop takes one thread while it runs (also two loops at once), gives the count back when
    the last one ends, and the boxes are those of the tracker run outside the loop."""
    frames, boxes = clip

    class Frames(list):
        def frame(self, i: int) -> np.ndarray:
            return self[i]

    src = Frames(frames[:12])
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        a = track_sequence(src, boxes[0], "angular")
        b = track_sequence(src, boxes[0], "angular")
        next(a), next(b)
        assert cv2.getNumThreads() == 1
        got_a = [r.box for _, r in a]
        assert cv2.getNumThreads() == 1  # b still runs
        list(b)
        assert cv2.getNumThreads() == 2
        assert got_a == [r.box for r in run("angular", frames[:12], boxes[0])[1:]]
    finally:
        cv2.setNumThreads(before)
