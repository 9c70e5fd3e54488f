"""Stressed versions of real sequences with exact ground truth (benchmarks/bench_stress.py).

The held-out drone clips the default is judged on have what our six shared clips lack: heavy
motion blur (from the first frames), zooms of many times, strong camera motion. These
functions make those conditions out of real frames, deterministically (fixed seeds), with the
ground truth moved by the same map as the pixels:

- :func:`blur_plan` / :func:`motion_blur`: a linear blur kernel (length, direction) per frame.
  A centred line kernel moves no pixel's centre of mass, so the ground truth is unchanged.
- :func:`zoom_plan`: a crop about a moving point resized back to the frame size, its scale
  changing smoothly by ``ratio`` over the clip; :func:`shake_plan`: a smooth random
  translation and small rotation of the whole frame. Both are a 2x3 affine map per frame
  (:func:`warp_frame`); :func:`warp_box` moves the box by the same map.

A box under a rotation is not a box: :func:`warp_box` maps the centre exactly and scales the
size by the map's scale (the object's own extent, which is what a reviewer would draw for a
rotation of a few degrees), then clips to the frame. A box with less than ``min_visible`` of
its area inside the frame is absent (None), as a target out of view is in the datasets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.types import Box


@dataclass(frozen=True, slots=True)
class Blur:
    """One frame's linear motion blur: ``length`` px (0 = none) along ``angle`` radians."""

    length: float
    angle: float


def line_kernel(length: float, angle: float) -> np.ndarray:
    """(k, k) float32 kernel summing to 1: a centred line ``length`` px long at ``angle``.

    Sampled densely and splatted bilinearly, so a non-integer length or any angle has no
    staircase; odd side, centred, so the blur moves no centre of mass.
    """
    if length < 1.0:
        k = np.zeros((1, 1), np.float32)
        k[0, 0] = 1.0
        return k
    half = int(np.ceil(length / 2.0)) + 1
    side = 2 * half + 1
    k = np.zeros((side, side), np.float64)
    ts = np.linspace(-length / 2.0, length / 2.0, max(int(length * 4), 2))
    xs = half + ts * np.cos(angle)
    ys = half + ts * np.sin(angle)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), wgt)
    return (k / k.sum()).astype(np.float32)


def motion_blur(frame: np.ndarray, blur: Blur) -> np.ndarray:
    """``frame`` (H, W, C) uint8 blurred by ``blur``'s line kernel (border replicated)."""
    if blur.length < 1.0:
        return frame
    return cv2.filter2D(frame, -1, line_kernel(blur.length, blur.angle), borderType=cv2.BORDER_REPLICATE)


def blur_plan(n: int, width: int, seed: int, *, peak: tuple[float, float] = (15.0, 25.0),
              opening: int = 30, stretch: tuple[int, int] = (15, 30), gap: tuple[int, int] = (25, 60)) -> list[Blur]:
    """Per-frame blur for ``n`` frames of a ``width``-px wide clip.

    An opening stretch from frame 0 (the reported failure was on frame 2 of a blurred clip:
    the reviewer's first box is drawn on a blurred frame too), then stretches of ``stretch``
    frames every ``gap`` frames. Inside a stretch the length rises to a peak drawn from
    ``peak`` (px at 1280 wide, scaled to ``width``) and falls back (a sine arch, never below
    40 % of the peak inside: the blur is heavy throughout), its direction drifting by up to
    30 degrees; between stretches the frames are sharp.
    """
    rng = np.random.default_rng(seed)
    s = width / 1280.0
    out = [Blur(0.0, 0.0)] * n
    start, first = 0, True
    while start < n:
        length = opening if first else int(rng.integers(stretch[0], stretch[1] + 1))
        top = float(rng.uniform(*peak)) * s
        a0 = float(rng.uniform(0, np.pi))
        da = float(rng.uniform(-np.pi / 6, np.pi / 6))
        for j in range(length):
            i = start + j
            if i >= n:
                break
            u = (j + 0.5) / length
            # The opening is at its heaviest from the first frames on; later stretches arch.
            arch = 1.0 if first and u < 0.6 else np.sin(np.pi * u)
            out[i] = Blur(top * (0.4 + 0.6 * arch), a0 + da * u)
        start += length + int(rng.integers(gap[0], gap[1] + 1))
        first = False
    return out


def _fill_centres(gt: Sequence[Box | None]) -> np.ndarray:
    """(N, 2) ground-truth centres, gaps (absent frames) linearly interpolated, ends held."""
    c = np.array([[np.nan, np.nan] if b is None else [b.cx, b.cy] for b in gt], float)
    idx = np.arange(len(c))
    ok = ~np.isnan(c[:, 0])
    if not ok.any():
        raise ValueError("the ground truth has no box")
    return np.stack([np.interp(idx, idx[ok], c[ok, k]) for k in (0, 1)], axis=1)


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (edges held)."""
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(x.shape[1])], axis=1)


def _smooth_noise(rng: np.random.Generator, n: int, amps: Sequence[float], periods: Sequence[float]) -> np.ndarray:
    """(n,) a sum of sinusoids with random phases: a smooth, bounded random signal."""
    t = np.arange(n, dtype=float)
    return sum(a * np.sin(2 * np.pi * t / p + rng.uniform(0, 2 * np.pi)) for a, p in zip(amps, periods))  # type: ignore[return-value]


def similarity(scale: float, angle: float, centre: tuple[float, float], to: tuple[float, float]) -> np.ndarray:
    """(2, 3) float64: the map taking ``centre`` to ``to``, scaling by ``scale`` and rotating
    by ``angle`` radians about it (x' = s R (x - centre) + to)."""
    c, s_ = np.cos(angle) * scale, np.sin(angle) * scale
    r = np.array([[c, -s_], [s_, c]])
    t = np.asarray(to, float) - r @ np.asarray(centre, float)
    return np.hstack([r, t[:, None]])


def zoom_plan(gt: Sequence[Box | None], width: int, height: int, *, ratio: float = 6.0, zoom_in: bool = True,
              seed: int = 0, max_fill: float = 0.5, max_scale: float = 8.0) -> list[np.ndarray]:
    """Per-frame (2, 3) maps: a crop about a moving point resized to the frame, its scale
    going smoothly (log-cosine ease) from ``s_lo`` to ``s_lo * ratio`` (``zoom_in``) or back.

    ``s_hi`` is the largest scale at which the target's largest side fills at most
    ``max_fill`` of the frame's height (and at most ``max_scale``); below scale 1 the window is
    larger than the frame and the border is replicated. The moving point is the target's
    smoothed centre plus a smooth random offset (up to a quarter of the window), held so the
    window stays inside the frame where it fits: the target moves in the view as a camera
    operator's framing does, and leaves it only if the ground truth does.
    """
    n = len(gt)
    rng = np.random.default_rng(seed)
    sides = [max(b.w, b.h) for b in gt if b is not None]
    s_hi = min(max_scale, max_fill * height / max(max(sides), 1.0))
    s_lo = s_hi / ratio
    u = 0.5 - 0.5 * np.cos(np.pi * np.arange(n) / max(n - 1, 1))
    if not zoom_in:
        u = 1.0 - u
    scale = s_lo * ratio ** u
    centre = _smooth(_fill_centres(gt), 4.0)
    off = np.stack([_smooth_noise(rng, n, (0.15, 0.08), (97.0, 31.0)), _smooth_noise(rng, n, (0.15, 0.08), (89.0, 29.0))], 1)
    maps = []
    for i in range(n):
        hw, hh = width / (2 * scale[i]), height / (2 * scale[i])
        cx = centre[i, 0] + off[i, 0] * 2 * hw
        cy = centre[i, 1] + off[i, 1] * 2 * hh
        cx = float(np.clip(cx, min(hw, width - hw), max(hw, width - hw)))
        cy = float(np.clip(cy, min(hh, height - hh), max(hh, height - hh)))
        maps.append(similarity(float(scale[i]), 0.0, (cx, cy), (width / 2, height / 2)))
    return maps


def shake_plan(n: int, width: int, height: int, *, seed: int = 0, shift: float = 40.0, degrees: float = 2.0) -> list[np.ndarray]:
    """Per-frame (2, 3) maps: the whole frame translated by a smooth random path (amplitudes
    ``shift``, ``shift/2``, ``shift/4`` px at 1280 wide, periods 40, 12, 5 frames: up to ~30 px a
    frame) and rotated by up to ``degrees`` about its centre (border replicated). Frame 0 is
    the clip as it is: the reviewer's box stays where it was drawn, even at the frame's edge."""
    rng = np.random.default_rng(seed)
    s = width / 1280.0
    amps = (shift * s, shift * s / 2, shift * s / 4)
    dx = _smooth_noise(rng, n, amps, (40.0, 12.0, 5.0))
    dy = _smooth_noise(rng, n, amps, (43.0, 11.0, 6.0))
    rot = np.deg2rad(_smooth_noise(rng, n, (degrees * 0.7, degrees * 0.3), (50.0, 9.0)))
    dx, dy, rot = dx - dx[0], dy - dy[0], rot - rot[0]
    c = (width / 2, height / 2)
    return [similarity(1.0, float(rot[i]), c, (c[0] + dx[i], c[1] + dy[i])) for i in range(n)]


def warp_frame(frame: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``frame`` (H, W, C) uint8 under the (2, 3) map ``m``, same size, border replicated."""
    h, w = frame.shape[:2]
    return cv2.warpAffine(frame, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def warp_box(box: Box | None, m: np.ndarray, width: int, height: int, min_visible: float = 0.5) -> Box | None:
    """``box`` under the similarity ``m`` (module docstring), clipped to the frame; None when
    less than ``min_visible`` of its area is inside.

    Pixel-centre convention: ``cv2.warpAffine`` maps pixel centres (integer coordinates), and a
    box's continuous edges sit half a pixel outside its first and last pixel centres, so the
    map is applied to ``centre - 0.5`` and the half pixel added back.
    """
    if box is None:
        return None
    scale = float(np.hypot(m[0, 0], m[1, 0]))
    c = m[:, :2] @ np.array([box.cx - 0.5, box.cy - 0.5]) + m[:, 2] + 0.5
    w, h = box.w * scale, box.h * scale
    x0, y0, x1, y1 = c[0] - w / 2, c[1] - h / 2, c[0] + w / 2, c[1] + h / 2
    cx0, cy0, cx1, cy1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(width)), min(y1, float(height))
    if cx1 <= cx0 or cy1 <= cy0 or (cx1 - cx0) * (cy1 - cy0) < min_visible * w * h:
        return None
    return Box(float(cx0), float(cy0), float(cx1 - cx0), float(cy1 - cy0))


VARIANTS = ("blur", "zoomin", "zoomout", "shake")


def stress(variant: str, frames: Sequence[np.ndarray], gt: Sequence[Box | None], seed: int = 0):  # type: ignore[no-untyped-def]
    """(frame function ``i -> (H, W, C) uint8``, ground truth) of ``variant`` over a clip.

    ``blur``: :func:`blur_plan`; ``zoomin`` / ``zoomout``: :func:`zoom_plan` by 6x;
    ``shake``: :func:`shake_plan`; ``plain``: the clip as it is.
    """
    h, w = frames[0].shape[:2]
    n = len(frames)
    if variant == "plain":
        return (lambda i: np.asarray(frames[i])), list(gt)
    if variant == "blur":
        plan = blur_plan(n, w, seed)
        return (lambda i: motion_blur(np.ascontiguousarray(frames[i]), plan[i])), list(gt)
    if variant in ("zoomin", "zoomout"):
        maps = zoom_plan(gt, w, h, zoom_in=variant == "zoomin", seed=seed)
    elif variant == "shake":
        maps = shake_plan(n, w, h, seed=seed)
    else:
        raise ValueError(f"unknown stress variant {variant!r} (one of plain, {', '.join(VARIANTS)})")
    return (lambda i: warp_frame(np.ascontiguousarray(frames[i]), maps[i])), [warp_box(b, m, w, h) for b, m in zip(gt, maps)]
