"""Keeping the box on the target, not on background it overlaps (tracker/recentre.py, flow.camera_transform).

The failure (truck4_1): a small target whose box's corners are the background's; LK follows
them perfectly and the target slides out of the box. Here the same on a synthetic scene with
exact ground truth: a textured ground panned by the camera, and a flat orange target of the
ground's own grey level (invisible to LK, the filter and the grey template, plain in colour)
driving across it at 0.25 px/frame relative to the ground.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.metrics import evaluate
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import extent
from drotrack_annotate.tracker.flow import camera_transform
from drotrack_annotate.tracker.recentre import BackgroundLock, background_points, colour_shift
from drotrack_annotate.types import Box

W, H = 240, 180
TARGET = (16, 12)  # px
CAMERA = (-0.6, 0.25)  # px/frame: the ground's motion in the image
OWN = (0.25, 0.0)  # px/frame: the target's motion against the ground
ORANGE = (40, 100, 200)  # BGR: grey level ~110, the ground's mean


def _ground(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A grey-green ground with strong texture at several scales (corners everywhere)."""
    g = np.zeros((h, w), np.float32)
    for cell, amp in ((24, 50.0), (8, 35.0), (3, 20.0)):
        small = rng.uniform(-1, 1, (h // cell + 2, w // cell + 2)).astype(np.float32)
        g += amp * cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)[cell : cell + h, cell : cell + w]
    grey = np.clip(110 + g, 0, 255)
    return np.stack([grey * 0.9, grey * 1.05, grey * 0.95], axis=2).clip(0, 255).astype(np.uint8)


def _sequence(n: int, seed: int = 0) -> tuple[list[np.ndarray], list[Box]]:
    rng = np.random.default_rng(seed)
    world = _ground(rng, H + 200, W + 200)
    frames, boxes = [], []
    for i in range(n):
        ox, oy = 100 - CAMERA[0] * i, 100 - CAMERA[1] * i  # world offset of the image's origin
        m = np.array([[1, 0, -ox], [0, 1, -oy]], np.float64)
        img = cv2.warpAffine(world, m, (W, H), flags=cv2.INTER_LINEAR)
        # The target moves with the ground plus its own motion against it.
        x, y = 100 + (CAMERA[0] + OWN[0]) * i, 80 + (CAMERA[1] + OWN[1]) * i
        # Flat orange of the ground's grey level under it: the same in grey, plain in colour.
        xi, yi = int(round(x)), int(round(y))
        img[yi : yi + TARGET[1], xi : xi + TARGET[0]] = ORANGE
        frames.append(img)
        boxes.append(Box(float(xi), float(yi), float(TARGET[0]), float(TARGET[1])))
    return frames, boxes


def _centre_errors(params: DroTrackParams, frames: list[np.ndarray], gt: list[Box]) -> np.ndarray:
    t = DroTrack(params)
    t.init(frames[0], gt[0])
    err = []
    for f, g in zip(frames[1:], gt[1:]):
        b = t.update(f).box
        err.append(math.inf if b is None else math.hypot(b.x + b.w / 2 - g.x - g.w / 2, b.y + b.h / 2 - g.y - g.h / 2))
    return np.array(err)


def test_the_target_slides_out_without_recentring_and_stays_in_the_box_with_it() -> None:
    frames, gt = _sequence(120)
    off = DroTrackParams.from_dict({"recentre": {"enabled": False}}, preset("angular"))
    on = DroTrackParams.from_dict({"recentre": {"enabled": True}}, preset("angular"))
    e_off = _centre_errors(off, frames, gt)
    e_on = _centre_errors(on, frames, gt)
    # The premise: LK, the filter and the template follow the ground (the target moved 30 px
    # against it by the end, two box widths; measured 18-20 px behind over the last 20).
    assert np.median(e_off[-20:]) > 12, e_off[-20:]
    # With the stage the box follows the target's colour once its motion has been the
    # ground's for a window (20 frames): measured 0-0.3 px.
    assert np.median(e_on[-20:]) < 3, e_on[-20:]
    assert np.median(e_on[-20:]) < 0.25 * np.median(e_off[-20:])


def test_the_stage_does_not_act_where_the_box_moves_against_the_background() -> None:
    """A target that moves with its corners (textured, like the ground) is never re-centred:
    the gate stays shut and the boxes are those of the stage switched off, bit for bit."""
    rng = np.random.default_rng(3)
    world = _ground(rng, H + 200, W + 200)
    # A high-contrast block pattern: corners of its own, which LK follows.
    patch = np.kron(np.random.default_rng(4).integers(0, 2, (5, 6)), np.ones((4, 4))).astype(np.uint8)
    patch = np.stack([40 + 180 * patch] * 3, axis=2).astype(np.uint8)
    frames, gt = [], []
    for i in range(40):
        ox, oy = 100 - CAMERA[0] * i, 100 - CAMERA[1] * i
        img = cv2.warpAffine(world, np.array([[1, 0, -ox], [0, 1, -oy]], np.float64), (W, H))
        x, y = 80 + i, 60 + i // 2  # ~1.7 px/frame against the ground
        img[y : y + 20, x : x + 24] = patch
        frames.append(img)
        gt.append(Box(float(x), float(y), 24.0, 20.0))
    on = DroTrackParams.from_dict({"recentre": {"enabled": True}}, preset("angular"))
    off = DroTrackParams.from_dict({"recentre": {"enabled": False}}, preset("angular"))
    a, b = DroTrack(on), DroTrack(off)
    a.init(frames[0], gt[0])
    b.init(frames[0], gt[0])
    for f, g in zip(frames[1:], gt[1:]):
        ra, rb = a.update(f), b.update(f)
        assert ra.box == rb.box
        assert rb.box is not None and abs(rb.box.x - g.x) < 3 and abs(rb.box.y - g.y) < 3  # the premise: it is followed
    assert not a._bg_lock.locked


def test_colour_shift_moves_toward_the_target_pixels() -> None:
    frame = np.full((60, 80, 3), (90, 110, 100), np.uint8)
    frame[20:30, 30:40] = (30, 120, 230)  # the target, orange
    box = Box(30, 20, 10, 10)
    lik = extent.target_likelihood(frame, box)
    assert lik is not None
    # The box slid 4 px right: the target's pixels are on its left.
    sh = colour_shift(frame, lik, (39.0, 25.0), (10.0, 10.0), base=0.5)
    assert sh is not None
    assert sh.cx < 39.0 - 1.5 and abs(sh.cy - 25.0) < 0.5
    # A box with none of the target's colour gives nothing to move to.
    assert colour_shift(frame, lik, (10.0, 10.0), (10.0, 10.0), base=0.5) is None
    # Outside the frame: nothing.
    assert colour_shift(frame, lik, (-20.0, -20.0), (10.0, 10.0), base=0.5) is None


def test_background_lock_needs_a_full_window_within_tolerance() -> None:
    lock = BackgroundLock(window=5, tol=1.0)
    for _ in range(4):
        lock.push((0.1, 0.0))
        assert not lock.locked  # not measured long enough
    lock.push((0.1, 0.0))
    assert lock.locked and abs(lock.drift - 0.5) < 1e-9
    # 0.3 px/frame against the background: invisible per frame, 1.5 px over the window.
    for _ in range(5):
        lock.push((0.3, 0.0))
    assert not lock.locked
    # A frame the camera could not be measured on breaks the run.
    for _ in range(5):
        lock.push((0.0, 0.0))
    lock.push(None)
    assert not lock.locked and math.isnan(lock.drift)


def test_background_points_only_cleans_a_box_that_holds_both() -> None:
    acc = np.array([[0.2, 0.1], [0.3, -0.2], [5.0, 1.0], [6.0, 0.0]])
    age = np.full(4, 10)
    assert background_points(acc, age, 5, 1.0, 3.0).tolist() == [True, True, False, False]
    # Every point moves like the background (a target at rest): nothing is dropped.
    assert not background_points(acc[:2], age[:2], 5, 1.0, 3.0).any()
    # Points not yet followed long enough are not judged.
    assert not background_points(acc, np.full(4, 3), 5, 1.0, 3.0).any()


@pytest.mark.parametrize("max_side", [0, 64])
def test_camera_transform_recovers_the_ground_motion(max_side: int) -> None:
    rng = np.random.default_rng(1)
    world = cv2.cvtColor(_ground(rng, 260, 260), cv2.COLOR_BGR2GRAY)
    a = world[30:230, 30:230]
    m = np.array([[1, 0, 3.0], [0, 1, -2.0]], np.float64)  # content moves (+3, -2)
    b = cv2.warpAffine(world, m, (260, 260))[30:230, 30:230]
    t = camera_transform(a, b, (90.0, 90.0, 20.0, 20.0), preset("angular").flow, max_side=max_side)
    assert t is not None
    moved = t @ np.array([100.0, 100.0, 1.0])
    assert abs(moved[0] - 103.0) < 0.25 and abs(moved[1] - 98.0) < 0.25, moved


def test_paper_presets_keep_the_stages_off() -> None:
    for name in ("paper-angular", "paper-fcm", "paper-full"):
        p = preset(name)
        assert not p.recentre.enabled and not p.background.enabled


def test_truck4_1_stays_on_the_truck(shared_data: Path) -> None:
    """The real failure: from frame ~6 the box's corners are the road's and the palm trees',
    the truck slides out (P@20 0.22 over the clip with the stage off). Frames 0-89."""
    d = shared_data / "truck4_1"
    files = sorted((d / "img").glob("*.jpg"))[:90]
    gt = read_boxes(d / "truck4_1.txt", expected=193)[:90]
    frames = [cv2.imread(str(f)) for f in files]

    def run(on: bool) -> tuple[float, float]:
        t = DroTrack(DroTrackParams.from_dict({"recentre": {"enabled": on}}, preset("angular")))
        boxes = [t.init(frames[0], gt[0]).box] + [t.update(f).box for f in frames[1:]]
        r = evaluate(boxes, gt)
        return r.precision_20, r.auc

    p_off, a_off = run(False)
    p_on, a_on = run(True)
    assert p_off < 0.5 and a_off < 0.15, (p_off, a_off)  # the premise: it slides
    assert p_on >= 0.75 and a_on >= 0.25, (p_on, a_on)


def test_camera_tracker_follows_a_rigid_ground_and_refuses_one_that_does_not_move_as_one() -> None:
    from drotrack_annotate.tracker.recentre import CameraTracker

    rng = np.random.default_rng(2)
    world = cv2.cvtColor(_ground(rng, 300, 300), cv2.COLOR_BGR2GRAY)
    box = (140.0, 140.0, 20.0, 20.0)  # frame coordinates; the ROI is (100, 100)-(300, 300)
    cam = CameraTracker(rigid=0.25)
    for i in range(12):  # corners detected once, then followed (and re-detected at 10)
        a = cv2.warpAffine(world, np.array([[1, 0, 1.5 * i], [0, 1, -0.5 * i]], np.float64), (300, 300))[100:300, 100:300]
        b = cv2.warpAffine(world, np.array([[1, 0, 1.5 * (i + 1)], [0, 1, -0.5 * (i + 1)]], np.float64), (300, 300))[100:300, 100:300]
        d = cam.step(a, b, (100, 100), box)
        assert d is not None and abs(d[0] - 1.5) < 0.1 and abs(d[1] + 0.5) < 0.1, (i, d)
    # Every corner moving on its own (waves): no camera to compare the box with.
    jitter = CameraTracker(rigid=0.25)
    a = world[100:300, 100:300]
    flow = rng.normal(0, 1.2, (2, 200, 200)).astype(np.float32)
    flow = cv2.GaussianBlur(flow.transpose(1, 2, 0), (0, 0), 3) * 3
    gx, gy = np.meshgrid(np.arange(200, dtype=np.float32), np.arange(200, dtype=np.float32))
    b = cv2.remap(a, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR)
    assert jitter.step(a, b, (100, 100), box) is None


def _water_then_shore(rng: np.random.Generator, water: int, shore: int) -> list[np.ndarray]:
    """Grey 200x200 ROIs (origin (100, 100)) of a textured ground: ``water`` frames where every
    part moves on its own (a fresh smooth random warp each frame: no similarity fits), then
    ``shore`` frames where it moves as one (1.5, -0.5 px a frame)."""
    world = cv2.cvtColor(_ground(rng, 300, 300), cv2.COLOR_BGR2GRAY)
    gx, gy = np.meshgrid(np.arange(300, dtype=np.float32), np.arange(300, dtype=np.float32))
    frames = []
    for _ in range(water):
        flow = cv2.GaussianBlur(rng.normal(0, 1.2, (300, 300, 2)).astype(np.float32), (0, 0), 3) * 3
        frames.append(cv2.remap(world, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR)[100:300, 100:300])
    for i in range(shore):
        m = np.array([[1, 0, 1.5 * i], [0, 1, -0.5 * i]], np.float64)
        frames.append(cv2.warpAffine(world, m, (300, 300))[100:300, 100:300])
    return frames


@pytest.mark.parametrize("cooldown_max", [5, 20, 40])
def test_camera_follow_backs_off_on_water_and_resumes_at_a_shore_within_its_cap(cooldown_max: int) -> None:
    # recentre.cooldown_max: after failed fits in a row the camera follow waits 5, 10, 20, ...
    # frames (the cost: fewer tries on water); where the ground turns rigid the fits start again
    # at most cooldown_max frames later, and from then on every frame is fitted as with the
    # fixed 5-frame cool-down (the slow path): the gate's 20 fits in a row start that much later.
    from drotrack_annotate.tracker.recentre import CameraTracker

    water, shore = 120, 60
    frames = _water_then_shore(np.random.default_rng(5), water, shore)
    box = (140.0, 140.0, 20.0, 20.0)

    def run(cap: int) -> tuple[list[int], list[bool]]:
        cam = CameraTracker(rigid=0.25, cooldown_max=cap)
        tried, fitted = [], []
        for i in range(1, len(frames)):
            before = cam._cooldown
            d = cam.step(frames[i - 1], frames[i], (100, 100), box)
            if before == 0:
                tried.append(i)
            fitted.append(d is not None)
        return tried, fitted

    slow_tried, slow_fit = run(5)
    fast_tried, fast_fit = run(cooldown_max)
    on_water = lambda tried: sum(1 for i in tried if i < water)  # noqa: E731
    first_fit = lambda fit: next(i for i, ok in enumerate(fit, 1) if ok)  # noqa: E731
    assert not any(slow_fit[: water - 1]) and not any(fast_fit[: water - 1])  # water: no camera either way
    assert water <= first_fit(slow_fit) <= water + 5
    assert water <= first_fit(fast_fit) <= water + cooldown_max
    if cooldown_max > 5:
        assert on_water(fast_tried) <= on_water(slow_tried) / 2  # what it saves
    # After its first fit on the shore the backed-off follow fits every frame, as the slow one does.
    k = first_fit(fast_fit)
    assert all(fast_fit[k - 1:]) and all(slow_fit[k - 1:])


def test_camera_follow_back_off_leaves_every_box_of_a_real_water_clip_unchanged(shared_data: Path) -> None:
    # wakeboard4's water fails the camera fit nearly every time: the backed-off follow (the
    # default recentre.cooldown_max) tries less often and, its gate never opening there, gives
    # the fixed 5-frame cool-down's boxes, statuses and confidences on every frame.
    import dataclasses

    d = shared_data / "wakeboard4"
    files = sorted((d / "img").glob("*.jpg"))[:120]
    frames = [cv2.imread(str(f)) for f in files]
    box = read_boxes(d / "wakeboard4.txt", expected=len(sorted((d / "img").glob("*.jpg"))))[0]
    fast = preset("angular")
    assert fast.recentre.cooldown_max > 5
    slow = dataclasses.replace(fast, recentre=dataclasses.replace(fast.recentre, cooldown_max=5))

    def run(p: DroTrackParams) -> tuple[list, int]:
        t = DroTrack(p)
        res = [t.init(frames[0], box)]
        fits = 0
        finish = t._cam_tracker.finish

        def counted(*a, **k):  # noqa: ANN002, ANN003, ANN202
            nonlocal fits
            fits += 1
            return finish(*a, **k)

        t._cam_tracker.finish = counted  # type: ignore[method-assign]
        res += [t.update(f) for f in frames[1:]]
        return [(r.box, r.status, r.confidence) for r in res], fits

    fast_res, fast_fits = run(fast)
    slow_res, slow_fits = run(slow)
    assert fast_res == slow_res
    assert fast_fits < slow_fits
