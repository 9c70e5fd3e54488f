"""Does the box cover the whole target? The target's colour and edges spilling past the box.

A box with the right centre and the wrong size is the failure no motion cue sees (Gull2: the
gull opens its wings, the box keeps its size; the flow, the filter's PSR and the box's colour
all look as on a right box). What does change: the ring just outside a too-small box holds
target-coloured pixels, while outside a box that fits it holds background. The first frame's
box (the reviewer's) against its own ring gives a per-colour target likelihood
(``P(target | colour)``, DAT's colour model); a frame's *spill* is the ring's mean likelihood
over the box's. ~0.3-0.6 on a fitting box, ~1 and more where the target spills past it.
The same for structure, whatever the colours (a grey gull over grey water): the *edge
spill* is the mean gradient magnitude in a ring (``EDGE_RING_SCALE``) over that inside; a
box on the target holds its edges (~0.15-0.5), a box that is too small or off it has them
around it (~0.5-1.3).

The spill is diagnostics only: it never moves a box (the queue and the reviewer read it).
The extent stage further down (``fit_extent``, ``pull``, ``calibrate``; ``params.ExtentParams``)
does: it measures the target's extent on a foreground map and moves the box's sides toward it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from drotrack_annotate.types import Box

#: Colour bins per BGR channel of the likelihood table (8: 512 colours, enough pixels per bin
#: on a 30-px target).
BINS = 8
#: The ring is the box scaled by this (about its centre) minus the box.
RING_SCALE = 2.0
#: The edge ring: the box scaled by this minus the box (tuned with the queue's weights).
EDGE_RING_SCALE = 1.6
#: Patches longer than this (px) are shrunk first: the ratio, not the detail, matters.
EDGE_MAX_SIDE = 128
#: At most about this many pixels are sampled (strided) from a large box and its ring.
MAX_SAMPLES = 8192


def _bin_index(pixels: np.ndarray) -> np.ndarray:
    q = (pixels >> 5).astype(np.int32) if BINS == 8 else (pixels.astype(np.int32) * BINS) // 256
    return (q[..., 0] * BINS + q[..., 1]) * BINS + q[..., 2]


def _box_and_ring(frame: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray] | None:
    """Bin indices of the pixels inside ``box`` and of its ring (strided on large boxes);
    None when either is empty (a box at or past the frame's edge keeps what is inside)."""
    fh, fw = frame.shape[:2]
    pad_w, pad_h = (RING_SCALE - 1) / 2 * box.w, (RING_SCALE - 1) / 2 * box.h
    x0, y0 = max(0, int(round(box.x - pad_w))), max(0, int(round(box.y - pad_h)))
    x1, y1 = min(fw, int(round(box.x2 + pad_w))), min(fh, int(round(box.y2 + pad_h)))
    if x1 <= x0 or y1 <= y0:
        return None
    step = max(1, int(math.sqrt((x1 - x0) * (y1 - y0) / MAX_SAMPLES)))
    big = frame[y0:y1:step, x0:x1:step]
    ys = np.arange(y0, y1, step)
    xs = np.arange(x0, x1, step)
    return _split_rect(_bin_index(big), (ys >= box.y) & (ys < box.y2), (xs >= box.x) & (xs < box.x2))


def _split_rect(a: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``a[inside]`` and ``a[~inside]`` (1-D, C order) for ``inside = rows[:, None] & cols[None, :]``
    where ``rows`` and ``cols`` each hold one run of True (a box's rows and columns on an
    increasing grid); None when ``inside`` is empty or everything. The inside is a slice, not a
    full-size mask test: the same values in the same order (so the same means, bit for bit)."""
    r, c = np.flatnonzero(rows), np.flatnonzero(cols)
    if not len(r) or not len(c) or (len(r) == len(rows) and len(c) == len(cols)):
        return None
    r0, r1, c0, c1 = int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1
    ring = np.ones(a.shape[:2], bool)
    ring[r0:r1, c0:c1] = False
    return a[r0:r1, c0:c1].reshape(-1), a[ring]


def target_likelihood(frame: np.ndarray, box: Box) -> np.ndarray | None:
    """Per-colour ``P(target | colour)`` (``BINS**3`` floats) from ``box`` against its ring on
    ``frame`` (the reviewer's first box); None when the box or its ring is empty."""
    parts = _box_and_ring(frame, box)
    if parts is None:
        return None
    inner, ring = parts
    h_in = np.bincount(inner, minlength=BINS**3) / inner.size
    h_ring = np.bincount(ring, minlength=BINS**3) / ring.size
    return h_in / (h_in + h_ring + 1e-9)


def spill(frame: np.ndarray, box: Box, likelihood: np.ndarray) -> float:
    """Mean target likelihood in ``box``'s ring over that inside it (NaN when either is
    empty or the inside has no target colour at all)."""
    parts = _box_and_ring(frame, box)
    if parts is None:
        return float("nan")
    inner, ring = parts
    p_in = float(likelihood[inner].mean())
    return float(likelihood[ring].mean()) / p_in if p_in > 1e-3 else float("nan")


def edge_spill(frame: np.ndarray, box: Box) -> float:
    """Mean gradient magnitude (Sobel, grey) in ``box``'s ring over that inside it (NaN when
    either is empty or the inside is flat)."""
    fh, fw = frame.shape[:2]
    pad_w, pad_h = (EDGE_RING_SCALE - 1) / 2 * box.w, (EDGE_RING_SCALE - 1) / 2 * box.h
    x0, y0 = max(0, int(box.x - pad_w)), max(0, int(box.y - pad_h))
    x1, y1 = min(fw, int(box.x2 + pad_w)), min(fh, int(box.y2 + pad_h))
    if x1 - x0 < 3 or y1 - y0 < 3:
        return float("nan")
    grey = cv2.cvtColor(frame[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
    scale = min(1.0, EDGE_MAX_SIDE / max(x1 - x0, y1 - y0))
    if scale < 1.0:
        grey = cv2.resize(grey, (max(3, round((x1 - x0) * scale)), max(3, round((y1 - y0) * scale))), interpolation=cv2.INTER_AREA)
    g = grey.astype(np.float32)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    # Pixel centres back in frame coordinates (the shrunk grid spans the same rectangle).
    ys = y0 + (np.arange(mag.shape[0]) + 0.5) * (y1 - y0) / mag.shape[0] - 0.5
    xs = x0 + (np.arange(mag.shape[1]) + 0.5) * (x1 - x0) / mag.shape[1] - 0.5
    parts = _split_rect(mag, (ys >= box.y) & (ys < box.y2), (xs >= box.x) & (xs < box.x2))
    if parts is None:
        return float("nan")
    m_in = float(parts[0].mean())
    return float(parts[1].mean()) / m_in if m_in > 1e-3 else float("nan")


# --------------------------------------------------------------------------- the box's extent
# Not in the paper, and unlike the spill above it moves the box (``params.ExtentParams``): the
# target's extent measured on a foreground map around the box pulls the box's width and height
# toward it, each on its own axis (a car turning from portrait to landscape, a gull opening its
# wings), a little every frame and only where the map separates the target from its
# surroundings.


@dataclass(frozen=True)
class ExtentFit:
    """The target's extent measured around a box (full-resolution px)."""

    size: tuple[float, float]  # (w, h) of the segment(s) under the box
    contrast: float  # (foreground level in the box - the surroundings') / the box's: ~1 clean, <= 0 none
    touches: bool  # the segment reaches the window's border (it is the background's, not the target's)


def _window(frame: np.ndarray, centre: tuple[float, float], wsize: tuple[float, float], max_side: int) -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    """The ``wsize`` window around ``centre`` (border replicated), shrunk so its longer side is
    at most ``max_side`` px; returns it, its origin (full-res px) and its scale (px per px)."""
    x0, y0 = int(round(centre[0] - wsize[0] / 2)), int(round(centre[1] - wsize[1] / 2))
    x1, y1 = x0 + max(2, int(round(wsize[0]))), y0 + max(2, int(round(wsize[1])))
    fh, fw = frame.shape[:2]
    a, b, c, d = max(0, x0), max(0, y0), min(fw, x1), min(fh, y1)
    if c <= a or d <= b:
        return frame[0:0, 0:0], (x0, y0), (1.0, 1.0)
    k = min(1.0, max_side / max(x1 - x0, y1 - y0))
    # A large window is strided to about twice the output first, the border added after:
    # INTER_AREA or a border over a large crop cost more than all the rest.
    step = max(1, int(1.0 / k / 2))
    roi = frame[b:d:step, a:c:step]
    if (a, b, c, d) != (x0, y0, x1, y1):
        t, l = -(-(b - y0) // step), -(-(a - x0) // step)
        bot = max(0, -(-(y1 - y0) // step) - t - roi.shape[0])
        rt = max(0, -(-(x1 - x0) // step) - l - roi.shape[1])
        roi = cv2.copyMakeBorder(roi, t, bot, l, rt, cv2.BORDER_REPLICATE)
    if k < 1.0:
        roi = cv2.resize(roi, (max(4, round((x1 - x0) * k)), max(4, round((y1 - y0) * k))), interpolation=cv2.INTER_AREA)
    return roi, (float(x0), float(y0)), (roi.shape[1] / (x1 - x0), roi.shape[0] / (y1 - y0))


def foreground(roi: np.ndarray, likelihood: np.ndarray | None, cue: str) -> np.ndarray:
    """(h, w) float32 foreground evidence of a BGR patch: the gradient magnitude ("edges"),
    the target's colour likelihood ("colour"), or their mean with the edges scaled to [0, 1]
    ("both"; edges alone without a likelihood)."""
    edges = None
    if cue in ("edges", "both") or likelihood is None:
        g = cv2.cvtColor(roi, cv2.COLOR_BGR2GRAY).astype(np.float32)
        edges = cv2.GaussianBlur(np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)), (3, 3), 0)
        if cue == "edges" or likelihood is None:
            return edges
    assert likelihood is not None
    col = likelihood[_bin_index(roi)].astype(np.float32)
    if edges is None:
        return col
    return 0.5 * (col + np.minimum(1.0, edges / (float(np.percentile(edges, 95)) + 1e-3)))


def _upper_quartile(v: np.ndarray) -> float:
    # np.partition, not np.percentile: the same order statistic at a third of the cost here.
    k = (3 * (v.size - 1)) // 4
    return float(np.partition(v, k)[k])


def fit_extent(frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], likelihood: np.ndarray | None, cue: str, padding: float, max_side: int) -> ExtentFit | None:
    """The extent of the foreground segments under the box ``size`` at ``centre`` (full res).

    The window is ``padding`` times the box; the threshold is halfway between the box's and
    the surroundings' (outside 1.5 boxes) upper-quartile foreground; the segments (8-connected)
    holding at least 2 % of the box's pixels give the extent (their union's bounds). None when
    the window is empty or nothing is found."""
    w, h = max(size[0], 1.0), max(size[1], 1.0)
    roi, (x0, y0), (sx, sy) = _window(frame, centre, (w * padding, h * padding), max_side)
    if roi.shape[0] < 4 or roi.shape[1] < 4:
        return None
    f = foreground(roi, likelihood, cue)
    gh, gw = f.shape
    cx, cy, bw, bh = (centre[0] - x0) * sx, (centre[1] - y0) * sy, w * sx, h * sy
    xs, ys = np.arange(gw) + 0.5, np.arange(gh) + 0.5
    inside = (np.abs(xs - cx) <= bw / 2)[None, :] & (np.abs(ys - cy) <= bh / 2)[:, None]
    outer = ~((np.abs(xs - cx) <= 0.75 * bw)[None, :] & (np.abs(ys - cy) <= 0.75 * bh)[:, None])
    n_in = int(inside.sum())
    if n_in < 4 or outer.sum() < 4:
        return None
    fg, bg = _upper_quartile(f[inside]), _upper_quartile(f[outer])
    contrast = (fg - bg) / fg if fg > 1e-6 else 0.0
    mask = (f > 0.5 * (fg + bg)).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    under = np.bincount(lab[inside], minlength=n)
    keep = np.flatnonzero(under >= max(1.0, 0.02 * n_in))
    keep = keep[keep > 0]
    if keep.size == 0:
        return None
    xa, ya = st[keep, 0].min(), st[keep, 1].min()
    xb, yb = (st[keep, 0] + st[keep, 2]).max(), (st[keep, 1] + st[keep, 3]).max()
    touches = bool(xa <= 0 or ya <= 0 or xb >= gw or yb >= gh)
    return ExtentFit(size=(float(xb - xa) / sx, float(yb - ya) / sy), contrast=contrast, touches=touches)


@dataclass(frozen=True)
class ExtentCalibration:
    """Which cue measures this target, and how its extent relates to the reviewer's box."""

    cue: str
    bias: tuple[float, float]  # the fit's (w, h) over the reviewer's box's on the frame it was drawn
    likelihood: np.ndarray | None = field(default=None, repr=False, compare=False)  # the colour cue's table


def calibrate(frame: np.ndarray, box: Box, likelihood: np.ndarray | None, cues: tuple[str, ...], padding: float, max_side: int, tolerance: float, min_contrast: float) -> ExtentCalibration | None:
    """The cue whose fit on the reviewer's own frame comes closest to the reviewer's box, with
    that fit's ratio to it (a shadow, a wake the segment includes); None when no cue's fit is
    within ``tolerance`` (a factor) on both axes, clear of the window's border and at
    ``min_contrast``: the map does
    not show this target's extent, and the box is left to the other stages."""
    best: tuple[float, ExtentCalibration] | None = None
    centre = (box.x + box.w / 2, box.y + box.h / 2)
    for cue in cues:
        if cue != "edges" and likelihood is None:
            continue
        fit = fit_extent(frame, centre, (box.w, box.h), likelihood, cue, padding, max_side)
        if fit is None or fit.touches or not fit.contrast >= min_contrast:
            continue
        bias = (fit.size[0] / box.w, fit.size[1] / box.h)
        errs = [abs(math.log(max(b, 1e-6))) for b in bias]
        if max(errs) <= math.log(tolerance) and (best is None or sum(errs) < best[0]):
            best = (sum(errs), ExtentCalibration(cue=cue, bias=bias, likelihood=None if cue == "edges" else likelihood))
    return None if best is None else best[1]


def pull(size: tuple[float, float], fit: ExtentFit | None, rate: float, min_contrast: float, max_ratio: float, max_step: float, previous: tuple[float, float] | None = None, steady: float = 1.0) -> tuple[float, float]:
    """Per-axis factors (kx, ky) that move ``size`` a ``rate`` share (geometrically) toward the
    fit, each at most ``max_step``; (1, 1) when the fit is missing, unclear (contrast below
    ``min_contrast``), reaches the window's border, or is further than ``max_ratio`` from the
    box on an axis (a neighbour or the background merged into the segment: a jump). A fit
    within ``steady`` of the ``previous`` frame's on both axes is a steady change the box lags
    behind (a car turning faster than ``rate`` follows) and may be up to ``max_ratio`` squared
    from the box."""
    if fit is None or fit.touches or not fit.contrast >= min_contrast:
        return 1.0, 1.0
    held = previous is not None and all(abs(math.log(max(g, 1e-6) / max(q, 1e-6))) <= math.log(max(steady, 1.0)) for g, q in zip(fit.size, previous))
    bound = max_ratio**2 if held else max_ratio
    out = []
    for cur, got in zip(size, fit.size):
        r = got / max(cur, 1e-6)
        if not (1.0 / bound <= r <= bound):
            return 1.0, 1.0
        out.append(min(1.0 + max_step, max(1.0 / (1.0 + max_step), r**rate)))
    return out[0], out[1]


def smoothed(recent: tuple[tuple[float, float], ...], fit: ExtentFit | None, n: int) -> tuple[ExtentFit | None, tuple[tuple[float, float], ...]]:
    """``fit`` with its size replaced by the per-axis median of the last ``n`` usable fits (a
    flap of the wings is one frame's, a real change lasts), and the updated history; a fit
    that touches the border or is missing enters nothing."""
    if fit is None or fit.touches or n <= 1:
        return fit, recent
    recent = (recent + (fit.size,))[-n:]
    med = np.median(np.array(recent), axis=0)
    return ExtentFit(size=(float(med[0]), float(med[1])), contrast=fit.contrast, touches=False), recent
