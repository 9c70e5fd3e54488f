"""The stress augmentations (drotrack_annotate/stress.py): the ground truth moves with the pixels."""

from __future__ import annotations

import numpy as np
import pytest

from drotrack_annotate.stress import (
    Blur,
    blur_plan,
    line_kernel,
    motion_blur,
    shake_plan,
    stress,
    warp_box,
    warp_frame,
    zoom_plan,
)
from drotrack_annotate.types import Box

W, H = 320, 180


def _scene(box: Box) -> np.ndarray:
    """A dark frame with ``box``'s pixels (integer edges) white."""
    f = np.zeros((H, W, 3), np.uint8)
    f[int(box.y):int(box.y + box.h), int(box.x):int(box.x + box.w)] = 255
    return f


def _bright_box(f: np.ndarray) -> Box:
    """The box of the pixels above half brightness, edges at sub-pixel precision from the
    mass of the partly covered border pixels."""
    m = f[..., 0].astype(float) / 255.0
    cols, rows = m.sum(0), m.sum(1)
    xs, ys = np.nonzero(cols > 0.5 * cols.max())[0], np.nonzero(rows > 0.5 * rows.max())[0]
    # A full row's mass is the box's width, a full column's its height (bilinear warping keeps
    # the mass), so the area over one is the other.
    w = m.sum() / cols.max()
    h = m.sum() / rows.max()
    cx = (m.sum(0) * (np.arange(W) + 0.5)).sum() / m.sum()
    cy = (m.sum(1) * (np.arange(H) + 0.5)).sum() / m.sum()
    assert len(xs) and len(ys)
    return Box(cx - w / 2, cy - h / 2, w, h)


def _gt_path(n: int) -> list[Box | None]:
    """A 16x12 target moving right and down across the frame."""
    return [Box(100.0 + 2 * i, 60.0 + i, 16.0, 12.0) for i in range(n)]


@pytest.mark.parametrize("zoom_in", [True, False])
def test_zoom_map_moves_the_box_onto_the_targets_pixels(zoom_in: bool) -> None:
    gt = _gt_path(30)
    maps = zoom_plan(gt, W, H, ratio=6.0, zoom_in=zoom_in, seed=3)
    scales = [float(np.hypot(m[0, 0], m[1, 0])) for m in maps]
    # The scale changes 6x, monotonically, in the asked direction.
    assert max(scales) / min(scales) == pytest.approx(6.0, rel=1e-6)
    d = np.diff(scales)
    assert (d >= 0).all() if zoom_in else (d <= 0).all()
    for i in (0, 10, 20, 29):
        want = warp_box(gt[i], maps[i], W, H)
        got = _bright_box(warp_frame(_scene(gt[i]), maps[i]))
        assert want is not None
        # Inside the frame (not clipped): the box is the white pixels, to a tenth of a pixel.
        assert abs(want.cx - got.cx) < 0.1 and abs(want.cy - got.cy) < 0.1, (i, want, got)
        assert abs(want.w - got.w) < 0.15 * max(1.0, scales[i]) and abs(want.h - got.h) < 0.15 * max(1.0, scales[i])


def test_shake_moves_the_box_centre_with_the_frame() -> None:
    gt = _gt_path(40)
    maps = shake_plan(40, W, H, seed=1, shift=40.0, degrees=2.0)
    moved = [warp_box(b, m, W, H) for b, m in zip(gt, maps)]
    steps = [np.hypot(a.cx - b.cx, a.cy - b.cy) for a, b in zip(moved, moved[1:]) if a and b]
    assert max(steps) > 2.0  # the camera does move
    for i in range(0, 40, 7):
        got = _bright_box(warp_frame(_scene(gt[i]), maps[i]))
        want = moved[i]
        assert want is not None
        assert abs(want.cx - got.cx) < 0.15 and abs(want.cy - got.cy) < 0.15


def test_a_box_mostly_out_of_view_is_absent_and_one_partly_out_is_clipped() -> None:
    m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert warp_box(Box(W - 4.0, 10.0, 10.0, 10.0), m, W, H) is None  # 40 % inside
    b = warp_box(Box(W - 7.0, 10.0, 10.0, 10.0), m, W, H)  # 70 % inside
    assert b is not None and b.x + b.w == pytest.approx(W) and b.w == pytest.approx(7.0)
    assert warp_box(None, m, W, H) is None


def test_line_blur_keeps_the_centre_and_spreads_along_its_direction() -> None:
    k = line_kernel(21.0, 0.0)
    assert k.sum() == pytest.approx(1.0, abs=1e-5)
    ys, xs = np.nonzero(k > 1e-4)
    assert xs.max() - xs.min() >= 20 and ys.max() - ys.min() <= 1
    f = _scene(Box(150.0, 80.0, 6.0, 6.0))
    g = motion_blur(f, Blur(21.0, np.pi / 2))  # vertical
    a, b = _bright_box(f), _bright_box(g)
    assert abs(a.cx - b.cx) < 0.05 and abs(a.cy - b.cy) < 0.05
    rows = np.nonzero(g[..., 0].sum(1))[0]
    assert rows.max() - rows.min() >= 6 + 18


def test_blur_plan_is_heavy_from_frame_0_deterministic_and_has_sharp_gaps() -> None:
    p = blur_plan(200, 1280, seed=5)
    assert p == blur_plan(200, 1280, seed=5)
    assert p != blur_plan(200, 1280, seed=6)
    assert all(p[i].length >= 15 * 0.4 for i in range(3))  # frames 0-2: the reported failure
    assert max(b.length for b in p) <= 25.0
    assert any(b.length == 0 for b in p) and sum(b.length > 0 for b in p) >= 60


def test_stress_variants_keep_frame_size_and_a_first_box() -> None:
    gt = _gt_path(12)
    frames = [_scene(b) for b in gt]
    for v in ("plain", "blur", "zoomin", "zoomout", "shake"):
        fn, sgt = stress(v, frames, gt, seed=0)
        assert fn(5).shape == (H, W, 3) and fn(5).dtype == np.uint8
        assert len(sgt) == 12 and sgt[0] is not None
    with pytest.raises(ValueError, match="unknown stress variant"):
        stress("fog", frames, gt)
