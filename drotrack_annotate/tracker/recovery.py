"""Re-detection of a lost target (not in the paper): NCC template matching in a widening window.

DroTrack's flow follows the target frame to frame; once the points are lost nothing in the
paper looks for it again. Here, while lost, a window around the last box is searched with
normalised cross-correlation (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``) of the
first-frame template and of a recent confident appearance, at a few scales around the last
size. The window grows with the frames since the loss (a target moves on while it is hidden),
up to a bound; it is downscaled so its longer side is at most ``max_side`` px, which bounds
the cost of one search whatever the frame or box size. The peaks found here are only
*candidates*: the tracker verifies them with its appearance tests before resuming.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import RecoveryParams


@dataclass(frozen=True)
class Candidate:
    """A template-matching peak: box (x, y, w, h) in the coordinates given to the search."""

    box: tuple[float, float, float, float]
    ncc: float


def search_window(
    centre: tuple[float, float], size: tuple[float, float], frames_lost: int, frame_size: tuple[int, int], p: RecoveryParams
) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the search window, clipped to ``frame_size`` (w, h): a square-ish area
    of half-side ``min(start + growth * frames_lost, max_extent) * max(w, h)`` (plus half a box)."""
    ext = min(p.start + p.growth * max(0, frames_lost), p.max_extent) * max(size)
    cx, cy = centre
    hw, hh = ext + size[0] / 2, ext + size[1] / 2
    fw, fh = frame_size
    x0, y0 = max(0, int(np.floor(cx - hw))), max(0, int(np.floor(cy - hh)))
    x1, y1 = min(fw, int(np.ceil(cx + hw))), min(fh, int(np.ceil(cy + hh)))
    return x0, y0, max(x0, x1), max(y0, y1)


def _peaks(score: np.ndarray, k: int, rx: int, ry: int) -> list[tuple[int, int, float]]:
    """The k best local maxima of a (H, W) float32 score map, at least (rx, ry) apart."""
    s = score.copy()
    out: list[tuple[int, int, float]] = []
    for _ in range(k):
        _, mx, _, (x, y) = cv2.minMaxLoc(s)
        if not np.isfinite(mx) or mx <= -1.0:
            break
        out.append((x, y, float(mx)))
        s[max(0, y - ry) : y + ry + 1, max(0, x - rx) : x + rx + 1] = -2.0
    return out


def match_candidates(
    region_bgr: np.ndarray, templates: list[np.ndarray], size: tuple[float, float], p: RecoveryParams
) -> list[Candidate]:
    """Best NCC peaks (on grey) of ``templates`` ((h, w, 3) uint8 each) in ``region_bgr`` ((H, W, 3) uint8).

    Every template is resized to ``size`` (w, h) times ``scale_step**k`` for the ``n_scales``
    scales, and everything is downscaled by one factor so the region's longer side is at most
    ``max_side`` and the templates' smaller side at most ``template_side`` (but no template
    side under ``min_template``). Returns at most
    ``p.candidates`` peaks, best first, more than half a box apart, in region coordinates.
    """
    H, W = region_bgr.shape[:2]
    w, h = float(size[0]), float(size[1])
    if H < 2 or W < 2 or w < 1 or h < 1 or not templates:
        return []
    smallest = min(w, h) * p.scale_step ** -(p.n_scales // 2)
    r = min(1.0, p.max_side / max(H, W), p.template_side / max(min(w, h), 1e-6))
    r = max(r, min(1.0, p.min_template / max(smallest, 1e-6)))
    region = cv2.resize(region_bgr, (max(1, round(W * r)), max(1, round(H * r))), interpolation=cv2.INTER_AREA) if r < 1 else region_bgr
    # Grey: a third of the cost of colour NCC, and colour is what the histogram test checks.
    region = cv2.cvtColor(region, cv2.COLOR_BGR2GRAY)
    found: list[Candidate] = []
    for k in range(-(p.n_scales // 2), p.n_scales // 2 + 1):
        sw, sh = w * p.scale_step**k, h * p.scale_step**k
        tw, th = max(3, round(sw * r)), max(3, round(sh * r))
        if tw > region.shape[1] or th > region.shape[0]:
            continue
        for t in templates:
            if t.shape[0] < 2 or t.shape[1] < 2:
                continue
            tt = cv2.cvtColor(cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY)
            score = cv2.matchTemplate(region, tt, cv2.TM_CCOEFF_NORMED)
            # A flat template or window gives NaN/inf scores: never a match.
            score = np.nan_to_num(score, nan=-1.0, posinf=-1.0, neginf=-1.0)
            for x, y, v in _peaks(score, p.candidates, max(1, tw // 2), max(1, th // 2)):
                found.append(Candidate((x / r, y / r, sw, sh), v))
    found.sort(key=lambda c: -c.ncc)
    # One candidate per place: the best scale/template there.
    out: list[Candidate] = []
    for c in found:
        cx, cy = c.box[0] + c.box[2] / 2, c.box[1] + c.box[3] / 2
        if all(abs(cx - (o.box[0] + o.box[2] / 2)) > w / 2 or abs(cy - (o.box[1] + o.box[3] / 2)) > h / 2 for o in out):
            out.append(c)
        if len(out) >= p.candidates:
            break
    return out
