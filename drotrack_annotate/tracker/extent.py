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

Diagnostics only: the spill never moves a box (the queue and the reviewer read it).
"""

from __future__ import annotations

import math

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
    ys = np.arange(y0, y1, step)[:, None]
    xs = np.arange(x0, x1, step)[None, :]
    inside = (xs >= box.x) & (xs < box.x2) & (ys >= box.y) & (ys < box.y2)
    idx = _bin_index(big)
    if not inside.any() or inside.all():
        return None
    return idx[inside], idx[~inside]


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
    ys = y0 + (np.arange(mag.shape[0])[:, None] + 0.5) * (y1 - y0) / mag.shape[0] - 0.5
    xs = x0 + (np.arange(mag.shape[1])[None, :] + 0.5) * (x1 - x0) / mag.shape[1] - 0.5
    inside = (xs >= box.x) & (xs < box.x2) & (ys >= box.y) & (ys < box.y2)
    if not inside.any() or inside.all():
        return float("nan")
    m_in = float(mag[inside].mean())
    return float(mag[~inside].mean()) / m_in if m_in > 1e-3 else float("nan")
