"""Appearance refinement (not in the paper): NCC of the templates around the flow's box.

DroTrack's box follows its corners; on real drone footage the corners of a small target are
mostly its background (truck4_1: an 11x8 truck whose corners are on the palm tree beside it,
the box stays on the tree while the truck drives off), and a fast target or camera leaves LK
behind (wakeboard4 frame 1, car14 frame 267). Every frame, the first-frame template and a
recent confident appearance are matched (grey ``TM_CCOEFF_NORMED``, one scale: the current
size) in a window around the flow's centre; the box moves to the peak when the peak matches
clearly better than the flow's own place, and when the flow has failed the peak carries the
track on (``coast``) instead of declaring the target lost. The NCC of the final place is
also a confidence signal: drift onto the background lowers it whatever the flow says.

Everything is downscaled by one factor so the templates' smaller side is at most
``template_side`` px and the window's longer side at most ``max_side`` px: one search costs
~``max_side**2 * template_side**2 * 2`` multiply-adds whatever the box or frame size.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import RefineParams


@dataclass(frozen=True)
class RefineResult:
    """Peak and flow-place scores of one search; centres in the region's coordinates."""

    peak: tuple[float, float]  # centre of the best match
    peak_ncc: float
    at_ncc: float  # NCC at the given (flow) centre; -1 when outside the score map
    second_ncc: float  # best NCC more than a box away from the peak (a look-alike's)


def search_region(
    centre: tuple[float, float], size: tuple[float, float], frame_size: tuple[int, int], extent: float, min_px: float
) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), clipped: ``extent`` box sides (at least ``min_px``) beyond the box."""
    m = max(extent * max(size), min_px)
    cx, cy = centre
    hw, hh = m + size[0] / 2, m + size[1] / 2
    fw, fh = frame_size
    x0, y0 = max(0, int(np.floor(cx - hw))), max(0, int(np.floor(cy - hh)))
    x1, y1 = min(fw, int(np.ceil(cx + hw))), min(fh, int(np.ceil(cy + hh)))
    return x0, y0, max(x0, x1), max(y0, y1)


def ncc_refine(
    region_gray: np.ndarray,
    templates_gray: list[np.ndarray],
    size: tuple[float, float],
    at: tuple[float, float],
    p: RefineParams,
) -> RefineResult | None:
    """Best match of ``templates_gray`` (any size; resized to ``size`` (w, h)) in
    ``region_gray`` ((H, W) uint8). ``at`` is the flow's centre in region coordinates.
    None when the region is smaller than a template."""
    H, W = region_gray.shape[:2]
    w, h = float(size[0]), float(size[1])
    if H < 3 or W < 3 or w < 1 or h < 1:
        return None
    r = min(1.0, p.max_side / max(H, W), p.template_side / max(min(w, h), 1e-6))
    r = max(r, min(1.0, p.min_template / max(min(w, h), 1e-6)))
    tw, th = max(3, round(w * r)), max(3, round(h * r))
    rw, rh = max(1, round(W * r)), max(1, round(H * r))
    if tw >= rw or th >= rh:
        return None
    region = cv2.resize(region_gray, (rw, rh), interpolation=cv2.INTER_AREA) if r < 1 else region_gray
    score: np.ndarray | None = None
    for t in templates_gray:
        if t.shape[0] < 2 or t.shape[1] < 2:
            continue
        tt = cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA)
        s = cv2.matchTemplate(region, tt, cv2.TM_CCOEFF_NORMED)
        s = np.nan_to_num(s, nan=-1.0, posinf=-1.0, neginf=-1.0)
        score = s if score is None else np.maximum(score, s)
    if score is None:
        return None
    # score[y, x] is the window whose top-left is (x, y) in the small region.
    ax, ay = int(round(at[0] * r - tw / 2)), int(round(at[1] * r - th / 2))
    if p.distance_penalty > 0:
        # A place far from the flow's must match that much better (a look-alike nearby).
        yy, xx = np.mgrid[0 : score.shape[0], 0 : score.shape[1]]
        dist = np.hypot(xx - ax, yy - ay) / max(tw, th)
        ranked = score - p.distance_penalty * dist.astype(np.float32)
    else:
        ranked = score
    _, _, _, (px, py) = cv2.minMaxLoc(ranked)
    mx = float(score[py, px])  # the peak's own NCC: thresholds compare like with like
    inside = 0 <= ay < score.shape[0] and 0 <= ax < score.shape[1]
    at_ncc = float(score[ay, ax]) if inside else -1.0
    masked = score.copy()
    masked[max(0, py - th) : py + th + 1, max(0, px - tw) : px + tw + 1] = -1.0
    second = float(masked.max()) if masked.size else -1.0
    return RefineResult(
        peak=((px + tw / 2) / r, (py + th / 2) / r), peak_ncc=float(mx), at_ncc=at_ncc, second_ncc=second
    )
