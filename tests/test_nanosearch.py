"""NanoTrack's nets run by hand (tracker/nanosearch.py) against cv2.TrackerNano, on the real
sequences, and its search where cv2's cannot go: any centre, a fixed template, a wider crop."""

from __future__ import annotations

import dataclasses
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


@pytest.fixture(scope="module", params=["cv2", "onnxruntime"])
def nets(nanotrack_dir: Path, request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    # Both runtimes of the nets (tracker/nanort.py): each must be cv2.TrackerNano's arithmetic.
    return load_nets(nanotrack_dir, runtime=request.param)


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


@pytest.mark.parametrize("seq", ["car14", "boat1", "wakeboard10"])
def test_a_smaller_search_map_finds_the_target_at_the_same_scale(shared_data: Path, nets, seq: str) -> None:  # type: ignore[no-untyped-def]
    """The head rewritten for a 12x12 map (a 191 px crop, the same px scale as the 255 px one)
    finds the target from the previous frame's box as the full 16x16 search does, on real
    frames."""
    n = len(list((shared_data / seq / "img").glob("*.jpg")))
    idx = list(range(1, n, max(1, n // 12)))
    frames, gt = _frames(shared_data, seq, sorted({0, *idx, *(i - 1 for i in idx)}))
    tmpl = nets.template(frames[0], gt[0])
    full, small = [], []
    for i in idx:
        p, g = gt[i - 1], gt[i]
        if p is None or g is None:
            continue
        a = nets.search(frames[i], tmpl, p.cx, p.cy, p.w, p.h)
        b = nets.search(frames[i], tmpl, p.cx, p.cy, p.w, p.h, cells=12)
        assert b.scale == pytest.approx(a.scale)  # the same px per crop px
        full.append(box_iou(a.box, g))
        small.append(box_iou(b.box, g))
    assert len(small) >= 8
    assert float(np.mean(small)) >= float(np.mean(full)) - 0.05 and float(np.mean(np.array(small) >= 0.5)) >= 0.9
    # Its map is the full map's inner 12x12 cells: their window is the full window's centre.
    assert nets.head_of(12) is not None and np.array_equal(nets._windows[12], nets.window[2:14, 2:14])


def test_the_rewritten_head_is_the_files_head_on_a_full_map(nanotrack_dir: Path, nets) -> None:  # type: ignore[no-untyped-def]
    """Only the map's shape constant is rewritten: at 16 cells the rewritten head's outputs are
    the file's; a 12-cell head takes a 12x12 feature map and gives a 12x12 map."""
    from drotrack_annotate.tracker.nanosearch import head_for

    rng = np.random.default_rng(0)
    z = rng.normal(size=(1, 48, 8, 8)).astype(np.float32)
    x = rng.normal(size=(1, 48, 16, 16)).astype(np.float32)
    outs = []
    for net in (nets.head, head_for(nanotrack_dir / "nanotrack_head_sim.onnx", 16, nets._read)):
        net.setInput(z, "input1")
        net.setInput(x, "input2")
        outs.append([o.copy() for o in net.forward(["output1", "output2"])])
    assert all(np.array_equal(a, b) for a, b in zip(*outs, strict=True))
    h12 = head_for(nanotrack_dir / "nanotrack_head_sim.onnx", 12, nets._read)
    h12.setInput(z, "input1")
    h12.setInput(x[:, :, 2:14, 2:14].copy(), "input2")
    cls, loc = h12.forward(["output1", "output2"])
    assert cls.shape == (1, 2, 12, 12) and loc.shape == (1, 4, 12, 12)


def test_a_head_file_without_the_map_shape_falls_back_to_the_full_map(tmp_path: Path, nanotrack_dir: Path) -> None:
    """Another export of the head (the shape constant not found once) is refused by head_for,
    and a search asked for 12 cells then runs the full 16x16 map instead of failing."""
    from drotrack_annotate.tracker.nanosearch import _MAP_SHAPE, head_for

    raw = (nanotrack_dir / "nanotrack_head_sim.onnx").read_bytes()
    # The same weights with the constant's 16s written as 17s: no [1, -1, 16, 16] left.
    other = raw.replace(_MAP_SHAPE, np.array([1, -1, 17, 17], "<i8").tobytes())
    d = tmp_path / "models"
    d.mkdir()
    (d / "nanotrack_head_sim.onnx").write_bytes(other)
    (d / "nanotrack_backbone_sim.onnx").write_bytes((nanotrack_dir / "nanotrack_backbone_sim.onnx").read_bytes())
    with pytest.raises(ValueError, match="found 0 times"):
        head_for(d / "nanotrack_head_sim.onnx", 12)
    nets = load_nets(nanotrack_dir)
    nets._head_path = d / "nanotrack_head_sim.onnx"
    seq = make_sequence(30, 640, 360, seed=3, occlusion=False, distractor=False)
    tmpl = nets.template(seq.frame(0), seq.boxes[0])
    g = seq.boxes[10]
    r = nets.search(seq.frame(10), tmpl, g.cx, g.cy, g.w, g.h, cells=12)
    assert nets.head_of(12) is None
    assert r == dataclasses.replace(nets.search(seq.frame(10), tmpl, g.cx, g.cy, g.w, g.h), ms=r.ms)
