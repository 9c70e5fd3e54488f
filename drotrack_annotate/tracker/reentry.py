"""Where a lost target is now (not in the paper): its last box carried by the camera's motion.

Drone video is dominated by the camera's motion. A target that left the view or vanished
behind something stays where it was *on the ground*, or close to it, while the drone pans,
tilts and zooms: the place to look for it when it comes back is its last box moved by
everything the camera did since. car14 (UAV123) is the case: the car leaves through the top
at frame 271 while the drone turns; at 298 it comes back ~380 px left of where it left, and
the last box carried by the frames' motion lands within ~50 px of it (the car drove a little
meanwhile), where the still last box is 380 px off, far outside any search window that
could still verify a candidate.

The camera's motion between two frames is one homography of the whole frame, downscaled (``ReentryParams.side`` px on its longer side): LK on a regular grid of
points (a drone's ground is textured nearly everywhere; a grid needs no corner detection),
fitted with RANSAC.
The target itself is a handful of the grid's points at most, so it never drives the fit.
Only a lost tracker runs this, once per lost frame (about 1-2 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import ReentryParams


@dataclass(frozen=True)
class Small:
    """A frame shrunk for the global motion: grey ``(h, w)`` uint8 and its factor (small / full)."""

    gray: np.ndarray
    k: float


def shrink(frame_bgr: np.ndarray, p: ReentryParams) -> Small:
    """``frame_bgr`` (full resolution) as a grey image whose longer side is ``p.side`` px."""
    fh, fw = frame_bgr.shape[:2]
    k = min(1.0, p.side / max(fh, fw))
    out = (max(8, round(fw * k)), max(8, round(fh * k)))
    step = int(1 / (2 * k))
    # Subsampled to about twice the output first: INTER_AREA over a whole 1280x720 frame costs
    # more than the motion estimate itself, and LK on a 160-px frame needs no finer average.
    src = frame_bgr[::step, ::step] if step >= 2 else frame_bgr
    small = cv2.resize(src, out, interpolation=cv2.INTER_AREA) if k < 1 else frame_bgr
    return Small(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY), out[0] / fw)


def camera_homography(prev: Small, cur: Small, p: ReentryParams) -> np.ndarray | None:
    """The camera's motion as a 3x3 homography (full-resolution px) mapping ``prev``'s points onto ``cur``'s, or None
    when too few grid points track (a cut, a blank frame) or RANSAC keeps too few of them."""
    if prev.gray.shape != cur.gray.shape or prev.k != cur.k:
        return None
    h, w = prev.gray.shape
    m = 8
    step = max(4, int(min(h, w) / p.grid))
    ys, xs = np.mgrid[m : h - m : step, m : w - m : step]
    pts = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)[:, None]
    if len(pts) < p.min_inliers:
        return None
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev.gray, cur.gray, pts, None, winSize=(15, 15), maxLevel=3)
    ok = st.reshape(-1) == 1
    if int(ok.sum()) < p.min_inliers:
        return None
    # A homography, not a similarity: a drone tilting as it turns (car14 271-298) moves the
    # ground in perspective, and the similarity put the re-entered car 110 px off where the
    # homography is 30 px off. Its area change is no size estimate, though (see carry()).
    hm, inl = cv2.findHomography(pts[ok], nxt[ok], cv2.RANSAC, p.ransac_px)
    if hm is None or inl is None or int(inl.sum()) < max(p.min_inliers, p.min_inlier_share * len(pts)):
        return None
    s = np.diag([prev.k, prev.k, 1.0])
    return np.linalg.inv(s) @ hm @ s


def carry(centre: tuple[float, float], size: tuple[float, float], hm: np.ndarray) -> tuple[tuple[float, float], float]:
    """``centre`` (full-res px) moved by ``hm`` and the local scale there (the square root of the
    homography's area change at that point: a zoom of the camera grows the target with it).
    Fitted on a small frame and compounded over many frames, the scale drifts (-1 % a frame on
    a pure pan of real footage): ``ReentryParams.scale`` is off."""
    x, y = centre
    q = hm @ np.array([x, y, 1.0])
    if abs(q[2]) < 1e-9:
        return centre, 1.0
    nx, ny = float(q[0] / q[2]), float(q[1] / q[2])
    # The Jacobian at the point from two nearby offsets (half a box): the local area change.
    dx, dy = max(1.0, size[0] / 2), max(1.0, size[1] / 2)
    a = hm @ np.array([x + dx, y, 1.0])
    b = hm @ np.array([x, y + dy, 1.0])
    if abs(a[2]) < 1e-9 or abs(b[2]) < 1e-9:
        return (nx, ny), 1.0
    ax, ay = a[0] / a[2] - nx, a[1] / a[2] - ny
    bx, by = b[0] / b[2] - nx, b[1] / b[2] - ny
    det = abs(ax * by - ay * bx) / (dx * dy)
    return (nx, ny), float(np.sqrt(det)) if np.isfinite(det) and det > 0 else 1.0
