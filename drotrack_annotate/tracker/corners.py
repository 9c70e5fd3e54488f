"""Stage 1: adaptive corner detection (paper: Adaptive Corner Detection Algorithm, Eq. 1-3).

Shi-Tomasi corners inside the reference template (RT); the corner(s) closest to the RT centre
are kept when a same-size test template centred on the corner has a colour-histogram
correlation >= alpha with the RT (Eq. 1, OpenCV ``HISTCMP_CORREL``) and the corner lies
within beta * (w + h) of the centre (Eq. 2-3). Otherwise the Shi-Tomasi parameters are
relaxed (lower quality, more corners, larger minDistance and blockSize) for a bounded number
of iterations; when nothing passes, the best candidate is taken and the diagnostics say so.

The paper leaves the histogram unspecified: we use a 3-D BGR histogram with ``hist_bins``
bins per channel (colour, as the paper says; 8^3 bins is coarse enough for 20-px templates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from drotrack_annotate.params import CornerParams
from drotrack_annotate.tracker.diagnostics import CornerDiagnostics


def color_hist(patch_bgr: np.ndarray, bins: int) -> np.ndarray:
    """Normalised 3-D BGR histogram of a (H, W, 3) uint8 patch -> (bins**3,) float32."""
    if patch_bgr.size == 0:
        return np.zeros(bins**3, np.float32)
    h = cv2.calcHist([patch_bgr], [0, 1, 2], None, [bins] * 3, [0, 256] * 3).reshape(-1)
    s = float(h.sum())
    return h / s if s > 0 else h


def hist_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Histogram correlation (Eq. 1, ``HISTCMP_CORREL``) in [-1, 1]; 0 when one is flat."""
    # asarray: no copy of a float32 histogram (astype copied both on every call).
    v = float(cv2.compareHist(np.asarray(a, np.float32), np.asarray(b, np.float32), cv2.HISTCMP_CORREL))
    # compareHist gives 1.0 for two constant histograms and may give nan-ish for flat ones.
    return v if math.isfinite(v) else 0.0


def crop(img: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The part of ``img`` inside ``[x0, x1) x [y0, y1)`` (rounded, clipped); may be empty."""
    h, w = img.shape[:2]
    a = max(0, min(w, int(round(x0))))
    b = max(0, min(h, int(round(y0))))
    c = max(0, min(w, int(round(x1))))
    d = max(0, min(h, int(round(y1))))
    return img[b:d, a:c]


def shi_tomasi(
    gray: np.ndarray, max_corners: int, quality: float, min_distance: int, block_size: int
) -> np.ndarray:
    """Shi-Tomasi corners of a (H, W) uint8 image -> (N, 2) float32 (x, y)."""
    if gray.shape[0] < 3 or gray.shape[1] < 3:
        return np.zeros((0, 2), np.float32)
    pts = cv2.goodFeaturesToTrack(
        gray, maxCorners=max_corners, qualityLevel=quality, minDistance=min_distance, blockSize=block_size
    )
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)


@dataclass(frozen=True)
class CornerSelection:
    """The selected corner(s) CC, (K, 2) float32 in the coordinates of the given image."""

    points: np.ndarray
    accepted: bool


def select_corners(
    image_bgr: np.ndarray,
    box: tuple[float, float, float, float],
    params: CornerParams,
    references: list[np.ndarray] | None = None,
) -> tuple[CornerSelection, CornerDiagnostics]:
    """Adaptive search for the corner(s) closest to the centre of ``box`` (x, y, w, h).

    ``image_bgr`` is a (H, W, 3) uint8 image holding the box and, ideally, half a box of
    context around it (test templates are centred on corners). ``references`` are the
    reference histograms (the best correlation counts: the first-frame RT and a recent
    appearance); by default the histogram of the box itself (the RT).
    """
    x, y, w, h = box
    cx, cy = x + w / 2.0, y + h / 2.0
    refs = references or [color_hist(crop(image_bgr, x, y, x + w, y + h), params.hist_bins)]
    beta_px = params.beta * (w + h)
    # Detect on the box plus a small margin so corners on the box border are found, then keep
    # those inside the box.
    pad = params.block_size_start + params.max_iterations
    ox, oy = max(0, int(math.floor(x)) - pad), max(0, int(math.floor(y)) - pad)
    gray = cv2.cvtColor(crop(image_bgr, ox, oy, x + w + pad, y + h + pad), cv2.COLOR_BGR2GRAY)

    best: tuple[float, np.ndarray, float] | None = None  # (sim, point, dist)
    found = 0
    sim_cache: dict[tuple[int, int], float] = {}
    found_set: tuple[np.ndarray, CornerDiagnostics] | None = None
    it = 0

    def similarity(px: float, py: float) -> float:
        key = (int(round(px)), int(round(py)))
        if key not in sim_cache:
            test = crop(image_bgr, px - w / 2.0, py - h / 2.0, px + w / 2.0, py + h / 2.0)
            th = color_hist(test, params.hist_bins)
            sim_cache[key] = max(hist_similarity(r, th) for r in refs)
        return sim_cache[key]

    for it in range(params.max_iterations):
        quality = max(params.quality_min, params.quality_start * params.quality_decay**it)
        pts = shi_tomasi(
            gray,
            params.max_corners_start + params.max_corners_step * it,
            quality,
            params.min_distance_start + it,
            params.block_size_start + it,
        )
        if len(pts):
            pts = pts + np.array([ox, oy], np.float32)
            inside = (pts[:, 0] >= x) & (pts[:, 0] < x + w) & (pts[:, 1] >= y) & (pts[:, 1] < y + h)
            pts = pts[inside]
        found = len(pts)
        if not found:
            continue
        dist = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
        order = np.argsort(dist, kind="stable")
        accepted: list[int] = []
        # Only the closest few need the (comparatively costly) histogram test.
        for i in order[: 3 * params.n_points]:
            s = similarity(float(pts[i, 0]), float(pts[i, 1]))
            if best is None or s > best[0]:
                best = (s, pts[i], float(dist[i]))
            if s >= params.alpha and dist[i] <= beta_px:
                accepted.append(int(i))
            if len(accepted) >= params.n_points:
                break
        if accepted and (found_set is None or len(accepted) > len(found_set[0])):
            sel = pts[accepted]
            sims = [similarity(float(p[0]), float(p[1])) for p in sel]
            found_set = (sel, CornerDiagnostics(
                ran=True,
                iterations=it + 1,
                found=found,
                kept=len(sel),
                accepted=True,
                alpha=float(np.mean(sims)),
                beta=float(np.mean(dist[accepted])),
                quality=quality,
            ))
        # Relax further only while fewer than n_points corners pass: the strict settings
        # find the strongest corners, the relaxed ones add support points.
        if found_set is not None and len(found_set[0]) >= params.n_points:
            break
    if found_set is not None:
        return CornerSelection(found_set[0].astype(np.float32), True), replace(found_set[1], iterations=it + 1)
    if best is not None:
        return CornerSelection(best[1].reshape(1, 2).astype(np.float32), False), CornerDiagnostics(
            ran=True,
            iterations=it + 1,
            found=found,
            kept=1,
            accepted=False,
            alpha=best[0],
            beta=best[2],
            fallback="best-candidate",
        )
    # A textureless box: track its centre and let the flow checks decide.
    return CornerSelection(np.array([[cx, cy]], np.float32), False), CornerDiagnostics(
        ran=True, iterations=params.max_iterations, found=0, kept=1, accepted=False, beta=0.0, fallback="box-centre"
    )
