"""Stage 2: pyramidal Lucas-Kanade on the selected corner(s), with a forward-backward check.

The authors' code ignored LK's status and error; here a point counts only when forward and
backward LK both succeed, it returns within ``fb_threshold`` px of where it started (Kalal et
al.'s forward-backward error) and its LK patch error is below ``err_threshold``. A lost point
is dropped, never followed.

Both images are regions of interest (ROI) of consecutive frames at the *same* frame
coordinates, so only the pixels around the target are converted and pyramided.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from drotrack_annotate.params import FlowParams
from drotrack_annotate.tracker.diagnostics import FlowDiagnostics


def median(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """``np.median(values, axis)`` for the few points a frame tracks, bit for bit, at a fraction
    of its overhead (np.median's machinery costs ~10 us a call, and a frame makes about eight):
    the middle of a sort, the two middles' mean (summed in the array's dtype, then halved, as
    np.mean does) for an even count, NaN where NaN is present. ``axis`` None: the flattened
    array. Returns a numpy scalar or array of ``values``' dtype, as np.median does."""
    a = np.sort(values, axis=axis)  # flattened when axis is None; NaNs sort last
    a = np.moveaxis(a, axis, 0) if axis not in (None, 0) else a
    n = a.shape[0]
    if n == 0:
        return np.median(values, axis=axis)  # its NaN and warning for an empty input
    k = n // 2
    m = a[k] if n % 2 else (a[k - 1] + a[k]) / 2
    if a.dtype.kind in "fc":
        nan = np.isnan(a[-1])
        if np.ndim(m) == 0:
            return a[-1] if nan else m
        if nan.any():
            m = np.where(nan, a[-1], m)
    return m


def row_norm(d: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(d, axis=1)`` of (N, 2) displacements, bit for bit (the same squares,
    one sum of the two in the array's dtype, one sqrt), without its dispatch: ~8 us a call,
    three or four a frame."""
    x, y = d[:, 0], d[:, 1]
    return np.sqrt(x * x + y * y)


def roi_around(
    box: tuple[float, float, float, float], frame_w: int, frame_h: int, params: FlowParams
) -> tuple[int, int, int, int]:
    """The integer ROI ``(x0, y0, x1, y1)`` around ``box`` (x, y, w, h), clipped to the frame.

    The margin bounds how far the target can move between frames and still be found (LK's
    pyramid reaches about ``win_size * 2**max_level / 2`` px anyway).
    """
    x, y, w, h = box
    # LK's pyramid cannot follow a jump much beyond win_size * 2**max_level / 2 px anyway, so
    # a large target's ROI need not grow with it.
    m = min(max(float(params.roi_margin_min), params.roi_margin * max(w, h)), float(params.roi_margin_max))
    x0 = max(0, int(math.floor(x - m)))
    y0 = max(0, int(math.floor(y - m)))
    x1 = min(frame_w, int(math.ceil(x + w + m)))
    y1 = min(frame_h, int(math.ceil(y + h + m)))
    if x1 <= x0 or y1 <= y0:  # box entirely outside: an empty ROI the caller treats as lost
        return (0, 0, 0, 0)
    return (x0, y0, x1, y1)


def window_for(box_w: float, box_h: float, params: FlowParams) -> int:
    """LK window side: ``win_size`` at most, but no larger than the target's smaller side
    (odd, >= ``win_min``) -- a window wider than the target tracks its background."""
    side = int(round(params.win_fraction * min(box_w, box_h)))
    side = max(params.win_min, min(params.win_size, side))
    return side | 1


def track_points(
    prev_gray: np.ndarray,
    cur_gray: np.ndarray,
    points: np.ndarray,
    params: FlowParams,
    win: int | None = None,
    guess: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, FlowDiagnostics]:
    """Track (N, 2) float32 points from ``prev_gray`` to ``cur_gray`` ((H, W) uint8, same size).

    ``win`` is the LK window side (default ``params.win_size``; see :func:`window_for`).
    ``guess`` is a predicted displacement (dx, dy) LK starts from (the target's recent
    velocity): a fast target then stays inside LK's reach.

    Returns ``(new_points (N, 2) float32, good (N,) bool, diagnostics)``; ``new_points`` of
    bad points are meaningless.
    """
    new, good, diag, _, _ = track_points_with(prev_gray, cur_gray, points, None, params, win, guess)
    return new, good, diag


def track_points_with(
    prev_gray: np.ndarray,
    cur_gray: np.ndarray,
    points: np.ndarray,
    extra: np.ndarray | None,
    params: FlowParams,
    win: int | None = None,
    guess: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, FlowDiagnostics, np.ndarray | None, np.ndarray | None]:
    """:func:`track_points`, and ``extra`` (M, 2) points (the background's, for the camera's
    motion) in the same forward LK call: LK's cost is mostly building the two pyramids, so a
    second estimator's points cost little here and a whole call of their own. Each point is
    tracked on its own, so the target's results are those of :func:`track_points` whatever
    ``extra`` holds; the extra points start where they are (no ``guess``) and get no backward
    check. Returns track_points' three values, then the extra points' (M, 1, 2) float32 new
    positions and (M,) status (None without ``extra``)."""
    n = len(points)
    m = 0 if extra is None else len(extra)
    if n == 0 or prev_gray.size == 0 or prev_gray.shape != cur_gray.shape:
        fail = np.zeros((m, 1), np.uint8) if m else None
        return np.zeros((n, 2), np.float32), np.zeros(n, bool), FlowDiagnostics(tracked=n), (None if not m else extra.reshape(-1, 1, 2).astype(np.float32)), fail
    p0 = points.reshape(-1, 1, 2).astype(np.float32)
    e0 = extra.reshape(-1, 1, 2).astype(np.float32) if m else None
    lk = dict(
        winSize=(win or params.win_size, win or params.win_size),
        maxLevel=params.max_level,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon),
        minEigThreshold=params.min_eig_threshold,
    )
    if guess is not None and (guess[0] or guess[1]):
        init = (p0 + np.array(guess, np.float32).reshape(1, 1, 2)).astype(np.float32)
        if m:
            init = np.concatenate([init, e0])
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(prev_gray, cur_gray, p0 if not m else np.concatenate([p0, e0]), init, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        e1, est = (p1[n:], st1[n:]) if m else (None, None)
        p1, st1, err1 = p1[:n], st1[:n], err1[:n]
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(cur_gray, prev_gray, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    else:
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(prev_gray, cur_gray, p0 if not m else np.concatenate([p0, e0]), None, **lk)
        e1, est = (p1[n:], st1[n:]) if m else (None, None)
        p1, st1, err1 = p1[:n], st1[:n], err1[:n]
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(cur_gray, prev_gray, p1, None, **lk)
    p1 = p1.reshape(-1, 2)
    fb = row_norm(p0r.reshape(-1, 2) - points.reshape(-1, 2))
    err = err1.reshape(-1)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1)
    hh, ww = cur_gray.shape[:2]
    inside = (p1[:, 0] >= 0) & (p1[:, 0] < ww) & (p1[:, 1] >= 0) & (p1[:, 1] < hh)
    good = ok & inside & (fb < params.fb_threshold) & (err < params.err_threshold)
    d = p1[good] - points.reshape(-1, 2)[good]
    return p1.astype(np.float32), good, FlowDiagnostics(
        tracked=n,
        survived=int(good.sum()),
        status_ok=int(ok.sum()),
        fb_error=float(median(fb[ok])) if ok.any() else float("nan"),
        lk_error=float(median(err[ok])) if ok.any() else float("nan"),
        dx=float(median(d[:, 0])) if len(d) else float("nan"),
        dy=float(median(d[:, 1])) if len(d) else float("nan"),
    ), e1, est


def grid_points(box: tuple[float, float, float, float], n: int, inset: float = 0.1) -> np.ndarray:
    """An n x n grid of (n*n, 2) float32 points over ``box`` (x, y, w, h), ``inset`` of each side kept clear."""
    x, y, w, h = box
    xs = np.linspace(x + inset * w, x + (1 - inset) * w, n, dtype=np.float32)
    ys = np.linspace(y + inset * h, y + (1 - inset) * h, n, dtype=np.float32)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)


def median_flow(
    prev_gray: np.ndarray,
    cur_gray: np.ndarray,
    box: tuple[float, float, float, float],
    n: int,
    params: FlowParams,
    win: int,
) -> tuple[float, float, float, int, float] | None:
    """Median Flow (Kalal et al. 2010) on an n x n grid over ``box`` (ROI coordinates).

    Not in the paper: DroTrack follows a few corners near the centre, which slide onto the
    background together; a grid re-seeded every frame, filtered to the better half by
    forward-backward error, does not accumulate that drift. Returns ``(dx, dy, scale,
    points kept, median FB error)`` or None when fewer than 4 points survive.
    """
    pts = grid_points(box, n)
    hh, ww = prev_gray.shape[:2]
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < ww) & (pts[:, 1] >= 0) & (pts[:, 1] < hh)
    pts = pts[inside]
    if len(pts) < 4 or prev_gray.size == 0 or prev_gray.shape != cur_gray.shape:
        return None
    lk = dict(
        winSize=(win, win),
        maxLevel=params.max_level,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon),
        minEigThreshold=params.min_eig_threshold,
    )
    p0 = pts.reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev_gray, cur_gray, p0, None, **lk)
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(cur_gray, prev_gray, p1, None, **lk)
    p1 = p1.reshape(-1, 2)
    fb = np.linalg.norm(p0r.reshape(-1, 2) - pts, axis=1)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & np.isfinite(fb)
    if ok.sum() < 4:
        return None
    med = float(median(fb[ok]))
    good = ok & (fb <= med) & (fb < params.fb_threshold * 2)
    if good.sum() < 4:
        return None
    d = p1[good] - pts[good]
    dx, dy = float(median(d[:, 0])), float(median(d[:, 1]))
    a, b = pts[good], p1[good]
    i, j = np.triu_indices(len(a), 1)
    d0 = np.linalg.norm(a[i] - a[j], axis=1)
    d1 = np.linalg.norm(b[i] - b[j], axis=1)
    keep = d0 > 1.0
    scale = float(median(d1[keep] / d0[keep])) if keep.any() else 1.0
    return dx, dy, scale, int(good.sum()), med


def camera_motion(
    prev_gray: np.ndarray,
    cur_gray: np.ndarray,
    box: tuple[float, float, float, float],
    params: FlowParams,
    n: int = 40,
    max_side: int = 0,
) -> tuple[float, float] | None:
    """The background's displacement (dx, dy) around ``box`` (ROI coordinates), or None.

    Not in the paper: drone video is dominated by the camera's motion. The displacement of
    :func:`camera_transform` at the box centre is the camera's there.
    """
    m = camera_transform(prev_gray, cur_gray, box, params, n, max_side)
    return None if m is None else displacement(m, box, (0, 0))


def displacement(m: np.ndarray, box: tuple[float, float, float, float], org: tuple[int, int]) -> tuple[float, float]:
    """(dx, dy) that the 2x3 ROI-coordinate motion ``m`` gives the centre of ``box`` (x, y, w,
    h, frame coordinates; the ROI's origin ``org``)."""
    x, y, w, h = box
    c = np.array([x + w / 2 - org[0], y + h / 2 - org[1], 1.0])
    moved = m @ c
    return float(moved[0] - c[0]), float(moved[1] - c[1])


def camera_transform(
    prev_gray: np.ndarray,
    cur_gray: np.ndarray,
    box: tuple[float, float, float, float],
    params: FlowParams,
    n: int = 40,
    max_side: int = 0,
) -> np.ndarray | None:
    """The background's motion around ``box`` (ROI coordinates) as a 2x3 similarity, or None.

    Shi-Tomasi corners of the ROI outside the box (grown by half its size) are tracked by LK
    and a similarity transform is fitted with RANSAC (``cv2.estimateAffinePartial2D``). None
    with fewer than 6 inliers. ``max_side`` > 0: the ROI is first shrunk so its longer side
    is at most that (boat1's 521x411 ROI cost 8 ms a frame at full size); the transform comes
    back in the ROI's own coordinates.
    """
    if prev_gray.size == 0 or prev_gray.shape != cur_gray.shape:
        return None
    k = min(1.0, max_side / max(prev_gray.shape[:2])) if max_side > 0 else 1.0
    if k < 1.0:
        size = (max(8, round(prev_gray.shape[1] * k)), max(8, round(prev_gray.shape[0] * k)))
        kx, ky = size[0] / prev_gray.shape[1], size[1] / prev_gray.shape[0]
        small = camera_transform(
            cv2.resize(prev_gray, size, interpolation=cv2.INTER_AREA),
            cv2.resize(cur_gray, size, interpolation=cv2.INTER_AREA),
            (box[0] * kx, box[1] * ky, box[2] * kx, box[3] * ky),
            params,
            n,
        )
        if small is None:
            return None
        # p_small = K p: M_small K p = A K p + t, so in ROI pixels A' = K^-1 A K, t' = K^-1 t.
        kk = np.diag([kx, ky])
        inv = np.diag([1 / kx, 1 / ky])
        return np.hstack([inv @ small[:, :2] @ kk, (inv @ small[:, 2]).reshape(2, 1)])
    hh, ww = prev_gray.shape[:2]
    x, y, w, h = box
    mask = np.full((hh, ww), 255, np.uint8)
    x0, y0 = max(0, int(x - w / 2)), max(0, int(y - h / 2))
    x1, y1 = min(ww, int(x + 1.5 * w) + 1), min(hh, int(y + 1.5 * h) + 1)
    mask[y0:y1, x0:x1] = 0
    pts = cv2.goodFeaturesToTrack(prev_gray, maxCorners=n, qualityLevel=0.01, minDistance=8, blockSize=5, mask=mask)
    if pts is None or len(pts) < 6:
        return None
    lk = dict(
        winSize=(15, 15),
        maxLevel=params.max_level,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon),
    )
    p1, st, _ = cv2.calcOpticalFlowPyrLK(prev_gray, cur_gray, pts, None, **lk)
    ok = st.reshape(-1) == 1
    if ok.sum() < 6:
        return None
    m, inl = cv2.estimateAffinePartial2D(pts[ok], p1[ok], method=cv2.RANSAC, ransacReprojThreshold=1.5)
    if m is None or inl is None or int(inl.sum()) < 6:
        return None
    return m
