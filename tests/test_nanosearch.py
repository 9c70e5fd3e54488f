"""NanoTrack's nets run by hand (tracker/nanosearch.py) against cv2.TrackerNano, on the real
sequences, and its search where cv2's cannot go: any centre, a fixed template, a wider crop."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.synth import make_sequence
from drotrack_annotate.tracker.nano import NanoEngine, int_rect, load_nets, nano_confidence, nano_factory
from drotrack_annotate.tracker.nanosearch import NanoTrackPy
from drotrack_annotate.types import Box

SEQS = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")


def _frames(shared_data: Path, seq: str, idx: list[int]) -> tuple[dict[int, np.ndarray], list[Box | None]]:
    files = sorted((shared_data / seq / "img").glob("*.jpg"))
    gt = boxio.read_boxes(shared_data / seq / f"{seq}.txt", expected=len(files))
    return {i: cv2.imread(str(files[i])) for i in idx}, gt


@pytest.fixture(scope="module")
def nets(nanotrack_dir: Path):  # type: ignore[no-untyped-def]
    return load_nets(nanotrack_dir)


@pytest.mark.parametrize("seq", SEQS)
def test_one_step_is_cv2_trackernano_exactly(shared_data: Path, nanotrack_dir: Path, nets, seq: str) -> None:  # type: ignore[no-untyped-def]
    """From the same box, one step gives cv2's integer box and its tracking score (to float
    rounding): the crops, both nets, the softmax, penalties, window and smoothing are cv2's."""
    n = len(list((shared_data / seq / "img").glob("*.jpg")))
    starts = [0, n // 3, (2 * n) // 3]
    frames, gt = _frames(shared_data, seq, sorted({i for s in starts for i in (s, s + 1)}))
    factory = nano_factory(nanotrack_dir)
    checked = 0
    for s in starts:
        if gt[s] is None or gt[s].w < 1 or gt[s].h < 1:
            continue
        ref = factory()
        ref.init(frames[s], int_rect(gt[s]))
        ok, rect = ref.update(frames[s + 1])
        mine = NanoTrackPy(nets)
        mine.init(frames[s], gt[s])
        r = mine.update(frames[s + 1])
        assert ok and tuple(rect) == mine.int_box().as_tuple(), (seq, s)
        assert r.pscore == pytest.approx(ref.getTrackingScore(), abs=1e-5)
        checked += 1
    assert checked >= 2


def test_a_whole_run_stays_with_cv2_trackernano(shared_data: Path, nanotrack_dir: Path, nets) -> None:  # type: ignore[no-untyped-def]
    """60 frames of boat1 stepped by both: the boxes stay together (cv2 5.x's state update is
    not public, so boxes may differ by a pixel after some frames, never by a drift)."""
    frames, gt = _frames(shared_data, "boat1", list(range(60)))
    ref = nano_factory(nanotrack_dir)()
    ref.init(frames[0], int_rect(gt[0]))  # type: ignore[arg-type]
    mine = NanoTrackPy(nets)
    mine.init(frames[0], gt[0])  # type: ignore[arg-type]
    ious = []
    for i in range(1, 60):
        _ok, rect = ref.update(frames[i])
        mine.update(frames[i])
        ious.append(box_iou(Box(*rect), mine.int_box()))
    assert min(ious) >= 0.85 and float(np.mean(ious)) >= 0.95


def test_search_anywhere_with_a_fixed_template(nets) -> None:  # type: ignore[no-untyped-def]
    """The template of frame 0 finds the car 40 frames later from a centre half a box away
    (a search cv2.TrackerNano cannot make without re-initialising, which would replace the
    template). Far from the car it reports something else: often with as high a score
    (anything object-like scores high), which is why the hybrid judges a search by where its
    box is against DroTrack's, not by the score alone."""
    seq = make_sequence(60, 640, 360, seed=3, occlusion=False, distractor=False)
    f0, f = seq.frame(0), seq.frame(40)
    tmpl = nets.template(f0, seq.boxes[0])
    g = seq.boxes[40]
    off = nets.search(f, tmpl, g.cx + 0.5 * g.w, g.cy - 0.5 * g.h, g.w, g.h)
    assert box_iou(off.box, g) >= 0.6 and off.score >= 0.8 and off.second < 0.5
    far = nets.search(f, tmpl, 40.0 if g.cx > 320 else 600.0, 300.0 if g.cy < 180 else 40.0, g.w, g.h)
    assert box_iou(far.box, g) == 0.0


@pytest.mark.parametrize("seed", [3, 5])
def test_a_wider_reach_redetects_what_the_tracking_crop_misses(nets, seed: int) -> None:  # type: ignore[no-untyped-def]
    """Centred 0.8 of a tracking crop's half side from the car, a tracking search misses it
    entirely; the re-detection search (reach 1.5, a weak window) finds it. (Wider reaches
    shrink the car below what the net saw in training: at 2.5 the box is found less often,
    hence the hybrid's max_reach of 1.5.)"""
    seq = make_sequence(60, 640, 360, seed=seed, occlusion=False, distractor=False)
    f0, f = seq.frame(0), seq.frame(20)
    tmpl = nets.template(f0, seq.boxes[0])
    g = seq.boxes[20]
    near = nets.search(f, tmpl, g.cx, g.cy, g.w, g.h)
    half = near.scale * 255 / 2  # the tracking crop's half side, full-res px
    cx = g.cx - 0.8 * half if g.cx > 320 else g.cx + 0.8 * half
    blind = nets.search(f, tmpl, cx, g.cy, g.w, g.h)
    wide = nets.search(f, tmpl, cx, g.cy, g.w, g.h, reach=1.5, window_influence=0.2)
    assert box_iou(near.box, g) >= 0.9 and box_iou(blind.box, g) < 0.2
    assert box_iou(wide.box, g) >= 0.6


def test_nano_confidence_falls_on_the_signs_of_a_failure() -> None:
    good = nano_confidence(0.99, 0.98, 0.2, 0.9, 0.0)
    assert good >= 0.95
    assert nano_confidence(0.6, 0.98, 0.2, 0.9, 0.0) < 0.2  # score dropped far below its level
    assert nano_confidence(0.99, 0.98, 0.99, 0.9, 0.0) < good - 0.2  # an equally good look-alike
    assert nano_confidence(0.99, 0.98, 0.2, 0.1, 0.0) < good - 0.3  # colours unlike the template
    assert nano_confidence(0.99, 0.98, 0.2, 0.9, np.log(2.0)) < good - 0.5  # area doubled in a frame


def test_nano_preset_confidence_ranks_the_lost_gull(shared_data: Path, nanotrack_dir: Path) -> None:
    """Gull2: NanoTrack jumps to the second gull and stays there; cv2's score stays near 1
    there, the preset's confidence ranks those frames below the ones it tracks right."""
    files = sorted((shared_data / "Gull2" / "img").glob("*.jpg"))
    gt = boxio.read_boxes(shared_data / "Gull2" / "Gull2.txt", expected=len(files))
    eng = NanoEngine(nanotrack_dir)
    eng.init(cv2.imread(str(files[0])), gt[0])  # type: ignore[arg-type]
    conf, fail = [], []
    for i in range(1, 120):
        r = eng.update(cv2.imread(str(files[i])))
        g = gt[i]
        if g is None:
            continue
        conf.append(r.confidence)
        fail.append(r.box is None or box_iou(r.box, g) < 0.5)
    conf_a, fail_a = np.array(conf), np.array(fail)
    assert 5 <= fail_a.sum() <= len(fail_a) - 5
    assert float(np.median(conf_a[fail_a])) < float(np.median(conf_a[~fail_a])) - 0.2


def test_the_blob_is_cv2_dnn_blob_from_image() -> None:
    """The crop's blob, made in numpy for speed, is cv2.dnn's (RGB planes, float32) to the bit,
    odd sizes and a non-contiguous crop included."""
    from drotrack_annotate.tracker.nanosearch import _blob

    rng = np.random.default_rng(7)
    for shape in ((255, 255, 3), (127, 127, 3), (31, 17, 3)):
        crop = rng.integers(0, 256, shape, dtype=np.uint8)
        ref = cv2.dnn.blobFromImage(crop, 1.0, swapRB=True)
        mine = _blob(crop)
        assert mine.dtype == ref.dtype and mine.shape == ref.shape and np.array_equal(mine, ref)
    view = rng.integers(0, 256, (300, 300, 3), dtype=np.uint8)[10:265:1, 20:275]
    assert np.array_equal(_blob(view), cv2.dnn.blobFromImage(np.ascontiguousarray(view), 1.0, swapRB=True))


def test_a_crop_past_the_frame_is_padded_with_the_frames_mean_colour() -> None:
    """The search crop past the frame's edges: the frame's pixels where it overlaps, the frame's
    mean colour (rounded) elsewhere, exactly as a crop built by hand; wholly outside, all mean."""
    from drotrack_annotate.tracker.nanosearch import _crop

    rng = np.random.default_rng(3)
    frame = rng.integers(0, 256, (72, 128, 3), dtype=np.uint8)
    mean = np.array(cv2.mean(frame)[:3]).round().astype(np.uint8)
    for cx, cy, side in ((5.0, 5.0, 40), (120.0, 70.0, 61), (64.0, 36.0, 200), (64.0, 36.0, 30), (-500.0, 10.0, 20)):
        c = (side + 1) // 2
        x0, y0 = int(cx) - c, int(cy) - c
        ref = np.empty((side, side, 3), np.uint8)
        ref[:] = mean
        for yy in range(side):
            for xx in range(side):
                fy, fx = y0 + yy, x0 + xx
                if 0 <= fy < 72 and 0 <= fx < 128:
                    ref[yy, xx] = frame[fy, fx]
        assert np.array_equal(_crop(frame, cx, cy, side, side), ref), (cx, cy, side)
        assert np.array_equal(_crop(frame, cx, cy, side, 17), cv2.resize(ref, (17, 17))), (cx, cy, side)
