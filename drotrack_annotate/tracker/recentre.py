"""Keeping the box on the target's pixels, not on background it overlaps (not in the paper).

DroTrack's corners are Shi-Tomasi corners near the box centre, and LK tracks them with a window
of up to the box's smaller side. On a small target against structured background (truck4_1's
11x8 px truck between palm trees, a rider in spray) the corners and their windows are mostly
background: they track it perfectly (FB error 0.01 px) and the target slides out of the box.
No motion or template cue of the box sees it (the template and the filter learnt the same
background); what does is colour. The reviewer's box against its own surroundings gives a
per-colour target likelihood ``P(target | colour)`` (DAT's colour model, built once by
:func:`~drotrack_annotate.tracker.extent.target_likelihood`); inside the tracked box the pixels
of the target's colours lie off-centre when the box slid. One mean-shift step moves the box's
centre to their likelihood-weighted centroid (weights: likelihood above ``base``, so colours
as common around the target as on it pull nothing).

Measured offline on the six shared sequences (ground-truth boxes displaced by 0.3 box sides in
a random direction, every 3rd frame): one step brings the centre error down on all six (0.30
to 0.15-0.26 box sides, closer in 57-99 % of the frames); iterating to the mode does not (the
colour mode of Gull2 and wakeboard4 sits 0.3 box sides off the centre). Hence one step, a
share of the way (``blend``), and only while the box's colours are distinct from its
surroundings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.tracker.extent import _bin_index
from drotrack_annotate.tracker.flow import displacement, median, row_norm

#: At most about this many pixels of the box are weighed (strided on a large box).
MAX_SAMPLES = 4096


@dataclass(frozen=True)
class Shift:
    """One mean-shift step: the target-coloured pixels' centroid and how much of the box they are."""

    cx: float
    cy: float
    mass: float  # share of the box's pixels weighed, times their mean weight (0..1-base)
    mean_likelihood: float  # the box's mean target likelihood


def colour_shift(
    frame: np.ndarray,
    likelihood: np.ndarray,
    centre: tuple[float, float],
    size: tuple[float, float],
    base: float,
) -> Shift | None:
    """The likelihood-weighted centroid of the box at ``centre`` (full-resolution pixels) on
    ``frame``; None when the box is (nearly) outside the frame or holds no target colour."""
    fh, fw = frame.shape[:2]
    cx, cy = centre
    w, h = size
    x0, y0 = max(0, int(round(cx - w / 2))), max(0, int(round(cy - h / 2)))
    x1, y1 = min(fw, int(round(cx + w / 2))), min(fh, int(round(cy + h / 2)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    step = max(1, int(math.sqrt((x1 - x0) * (y1 - y0) / MAX_SAMPLES)))
    lik = likelihood[_bin_index(frame[y0:y1:step, x0:x1:step])]
    wgt = np.clip(lik - base, 0.0, None)
    total = float(wgt.sum())
    if total <= 1e-6:
        return None
    ys = (y0 + np.arange(lik.shape[0]) * step + 0.5)[:, None]
    xs = (x0 + np.arange(lik.shape[1]) * step + 0.5)[None, :]
    return Shift(
        cx=float((wgt * xs).sum() / total),
        cy=float((wgt * ys).sum() / total),
        mass=total / wgt.size,
        mean_likelihood=float(lik.mean()),
    )


class BackgroundLock:
    """Does the box move like the background around it? The box's displacement minus the
    camera's at the box (:func:`~drotrack_annotate.tracker.flow.camera_motion`), summed over
    the last ``window`` frames: a target moving 0.3 px/frame against the background is lost in
    one frame's noise but is 3 px over ten; a box whose points are the background's stays
    within ``tol`` px of it. A frame without a camera estimate (a sky, open water: too few
    background corners) breaks the run: no lock is claimed on what was not measured.
    """

    def __init__(self, window: int, tol: float) -> None:
        self.window = window
        self.tol = tol
        self.frame = 0  # the frame the last residual was pushed on (the caller's count)
        self._res: list[tuple[float, float]] = []

    def push(self, residual: tuple[float, float] | None) -> None:
        if residual is None:
            self._res = []
            return
        self._res.append(residual)
        if len(self._res) > self.window:
            del self._res[0]

    def reset(self) -> None:
        self._res = []

    @property
    def drift(self) -> float:
        """|sum of the residuals| over the window (px), NaN until the window is full."""
        if len(self._res) < self.window:
            return float("nan")
        return math.hypot(sum(r[0] for r in self._res), sum(r[1] for r in self._res))

    @property
    def locked(self) -> bool:
        d = self.drift
        return math.isfinite(d) and d <= self.tol


def background_points(
    acc: np.ndarray, age: np.ndarray, min_age: int, tol: float, target_motion: float
) -> np.ndarray:
    """Which tracked points move like the background: (N,) bool.

    ``acc`` (N, 2) is each point's displacement minus the camera's prediction at it, summed
    since the point was selected (``age`` frames, (N,)). A point is the background's when it
    has been followed ``min_age`` frames, its sum stays within ``tol`` px, and the other
    points of the box have moved against the background by ``target_motion`` px (median): a
    box of points that all move like the background (a parked car, a target the camera
    follows at rest) is left alone, only a box that holds both is cleaned.
    """
    n = len(acc)
    bg = np.zeros(n, bool)
    if n < 2:
        return bg
    mag = np.hypot(acc[:, 0], acc[:, 1])
    judged = age >= min_age
    cand = judged & (mag <= tol)
    others = judged & ~cand
    if not cand.any() or not others.any() or float(np.median(mag[others])) < target_motion:
        return bg
    return cand


class CameraTracker:
    """The background's displacement at the box, frame to frame, cheaply: corners of the ROI
    outside the box are detected every ``redetect`` frames (or when fewer than ``min_points``
    are left) and otherwise only followed by one forward LK call; a RANSAC similarity over
    them gives the camera's motion at the box centre, when the background moves as one
    (the inliers' median residual within ``rigid`` px). Detecting every frame
    (:func:`~drotrack_annotate.tracker.flow.camera_motion`) cost 0.4-1.9 ms a frame on the six
    sequences, a fifth of the tracker's time; following costs a few LK points.
    """

    #: Corners are detected on the ROI shrunk to this longer side (their positions need no
    #: precision: LK follows whatever texture they sit on); boat1's 521x411 ROI cost 8 ms.
    DETECT_SIDE = 128
    #: After a frame without a camera (no corners, no fit, a background that is not rigid),
    #: this many frames are skipped: the box's comparison restarts anyway, and water or sky
    #: would otherwise pay a detection every frame.
    COOLDOWN = 5

    def __init__(self, n: int = 24, redetect: int = 10, min_points: int = 8, rigid: float = math.inf, cooldown_max: int = COOLDOWN) -> None:
        """``cooldown_max`` > ``COOLDOWN``: the cool-down doubles after each failed fit in a row
        (5, 10, 20, ... frames, at most ``cooldown_max``; ``recentre.cooldown_max``), back to
        ``COOLDOWN`` after a fit."""
        self.n, self.redetect, self.min_points, self.rigid = n, redetect, min_points, rigid
        self.cooldown_max = max(cooldown_max, self.COOLDOWN)
        self._pts: np.ndarray | None = None  # (K, 1, 2) float32, frame (work-res) coordinates
        self._age = 0
        self._cooldown = 0
        self._fails = 0  # failed fits (or detections) since the last fit

    def reset(self) -> None:
        self._pts = None

    def _fail(self) -> None:
        self._pts = None
        self._cooldown = min(self.COOLDOWN << min(self._fails, 16), self.cooldown_max)
        self._fails += 1

    def step(
        self, prev_gray: np.ndarray, cur_gray: np.ndarray, org: tuple[int, int], box: tuple[float, float, float, float]
    ) -> tuple[float, float] | None:
        """(dx, dy) of the background at the centre of ``box`` (x, y, w, h, frame coordinates)
        between the two ROIs (the same frame region, origin ``org``), or None. Its own LK call;
        the tracker instead has :meth:`prepare`'s points ride along the target's (one pyramid)."""
        p0 = self.prepare(prev_gray, cur_gray, org, box)
        if p0 is None:
            return None
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev_gray, cur_gray, p0, None, winSize=(11, 11), maxLevel=3,
                                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03))
        m = self.finish(p0, p1, st, org)
        return None if m is None else displacement(m, box, org)

    def prepare(
        self, prev_gray: np.ndarray, cur_gray: np.ndarray, org: tuple[int, int], box: tuple[float, float, float, float]
    ) -> np.ndarray | None:
        """The background points to follow from ``prev_gray`` into ``cur_gray`` (ROIs of the same
        frame region, origin ``org``; ``box`` x, y, w, h in frame coordinates): (K, 1, 2) float32
        in ROI coordinates, or None (cooling down, nothing to follow). Pass their LK result to
        :meth:`finish`."""
        if self._cooldown > 0:
            self._cooldown -= 1
            return None
        if prev_gray.size == 0 or prev_gray.shape != cur_gray.shape:
            self._pts = None
            return None
        hh, ww = prev_gray.shape[:2]
        o = np.array(org, np.float32).reshape(1, 1, 2)
        x, y, w, h = box
        if self._pts is not None:
            p = self._pts - o
            inside = (p[:, 0, 0] >= 0) & (p[:, 0, 0] < ww) & (p[:, 0, 1] >= 0) & (p[:, 0, 1] < hh)
            # A corner the box has moved over is no longer the background's.
            bx, by = p[:, 0, 0] + org[0], p[:, 0, 1] + org[1]
            clear = (bx < x - w / 2) | (bx > x + 1.5 * w) | (by < y - h / 2) | (by > y + 1.5 * h)
            self._pts = self._pts[inside & clear]
        if self._pts is None or len(self._pts) < self.min_points or self._age >= self.redetect:
            mask = np.full((hh, ww), 255, np.uint8)
            mx0, my0 = max(0, int(x - w / 2 - org[0])), max(0, int(y - h / 2 - org[1]))
            mx1, my1 = min(ww, int(x + 1.5 * w - org[0]) + 1), min(hh, int(y + 1.5 * h - org[1]) + 1)
            mask[my0:my1, mx0:mx1] = 0
            k = min(1.0, self.DETECT_SIDE / max(hh, ww))
            if k < 1.0:
                size = (max(8, round(ww * k)), max(8, round(hh * k)))
                img = cv2.resize(prev_gray, size, interpolation=cv2.INTER_AREA)
                mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
            else:
                img = prev_gray
            found = cv2.goodFeaturesToTrack(img, maxCorners=self.n, qualityLevel=0.01, minDistance=6, blockSize=5, mask=mask)
            if found is not None and k < 1.0:
                found = found * np.array([ww / img.shape[1], hh / img.shape[0]], np.float32).reshape(1, 1, 2)
            self._pts = None if found is None else (found.astype(np.float32) + o)
            self._age = 0
        if self._pts is None or len(self._pts) < 6:
            self._fail()
            return None
        self._age += 1
        return (self._pts - o).astype(np.float32)

    def finish(self, p0: np.ndarray, p1: np.ndarray, st: np.ndarray, org: tuple[int, int]) -> np.ndarray | None:
        """The camera's motion as a 2x3 similarity (ROI coordinates, prev -> cur) from
        :meth:`prepare`'s points ``p0`` and where LK took them (``p1``, status ``st``), or None
        when too few track, RANSAC keeps too few or the background does not move as one."""
        o = np.array(org, np.float32).reshape(1, 1, 2)
        p0, p1 = p0.reshape(-1, 1, 2), p1.reshape(-1, 1, 2)
        ok = st.reshape(-1) == 1
        if ok.sum() < 6:
            self._fail()
            return None
        m, inl = cv2.estimateAffinePartial2D(p0[ok], p1[ok], method=cv2.RANSAC, ransacReprojThreshold=1.5)
        if m is None or inl is None or int(inl.sum()) < 6:
            self._fail()
            return None
        # The followed corners move on with the frame (the RANSAC outliers are dropped).
        keep = np.flatnonzero(ok)[inl.reshape(-1) == 1]
        self._pts = (p1[keep] + o).astype(np.float32)
        a, b = p0[keep].reshape(-1, 2), p1[keep].reshape(-1, 2)
        if float(median(row_norm(a @ m[:, :2].T + m[:, 2] - b))) > self.rigid:
            # A background that does not move as one (waves, spray): no camera to compare with.
            self._fail()
            return None
        self._fails = 0
        return m
