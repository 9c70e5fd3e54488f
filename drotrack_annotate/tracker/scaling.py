"""Stage 6: relative angular scaling (paper Eq. 8-9).

The motion angle is ``theta = atan2(dy, dx)`` between the previous and the current centre
(image y points down, so theta > 0 is moving *down* the image). Eq. 9's seven cases give an
angular weight in [0, 1] -- how vertical the motion is:

=========================  ===================  ==========================
case                       condition            weight
=========================  ===================  ==========================
``none``                   dx = dy = 0          (keep PRT)
``down`` / ``up``          theta = +pi/2, -pi/2 1
``right-down``/``right-up`` dx > 0             |theta| / (pi/2)
``left-down``/``left-up``  dx < 0               (pi - |theta|) / (pi/2)
=========================  ===================  ==========================

(horizontal motion, theta = 0 or pi, is the limit of the quadrant cases with weight 0.)
The paper writes ``theta/(pi/2)`` for theta < 0 too; we take its magnitude and put the sign
in the direction rule the text states: moving down the image enlarges, moving up shrinks.

**Our reading of "Scale" and "PRT".** PRT is the previous template size (w, h). The paper
says the template scale is "its height over the height of the frame" and "the relative ratio
is the ratio between the current frame y coordinate and the previous one". Taken literally,
``RT = PRT * Scale * weight`` would shrink every box to a few per cent of its size in one frame,
so the product must be read as a *change*. We use the ratio ``Scale = y_cur / y_prev``: in a
drone's oblique view of a ground plane with the horizon at (or above) the top row, an object's
apparent size grows linearly with its image row, so ``y_cur / y_prev`` is the planar-scene
size ratio. The angular weight lets the vertical part of the motion act:
``RT = PRT * (1 + gain * weight * (Scale - 1))``, clamped to ``max_step`` per frame (a bound
on one frame's change, not the authors' +-5 % clamp against the *first* frame, which froze the
size). The authors' additive update with a hidden /5 is not copied.

**Beyond the paper.** With several tracked corners, the ratio of their pairwise distances
after/before measures the size change directly (Median Flow's scale). On our sequences it is
far better than the angular heuristic (synthetic descent: AUC 0.44 -> 0.85; UAV123
wakeboard10: 0.34 -> 0.41), whose premise (size grows with the image row) fails whenever the
camera moves. ``ScalingParams.point_weight`` mixes the two geometrically; the default 1.0
uses the corners' ratio whenever two or more survive and the angular factor otherwise;
``point_weight = 0`` is the paper's angular scaling alone.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from drotrack_annotate.params import ScalingParams
from drotrack_annotate.tracker.diagnostics import ScalingDiagnostics
from drotrack_annotate.tracker.flow import median

HALF_PI = math.pi / 2.0


def angular_weight(dx: float, dy: float, min_motion: float = 0.0) -> tuple[str, float, float]:
    """Eq. 9's case for a motion (dx, dy) -> ``(case, weight in [0, 1], theta)``."""
    if math.hypot(dx, dy) <= min_motion or (dx == 0.0 and dy == 0.0):
        return "none", 0.0, 0.0
    theta = math.atan2(dy, dx)
    if dx == 0.0:
        return ("down" if dy > 0 else "up"), 1.0, theta
    if dx > 0:
        w = abs(theta) / HALF_PI
        case = "right-down" if theta > 0 else ("right-up" if theta < 0 else "horizontal")
    else:
        w = (math.pi - abs(theta)) / HALF_PI
        case = "left-down" if theta > 0 else ("left-up" if theta < 0 else "horizontal")
    return case, min(1.0, max(0.0, w)), theta


def point_scale(old: np.ndarray, new: np.ndarray, min_dist: float = 3.0) -> float:
    """Median ratio of pairwise distances of (N, 2) points after / before; NaN when no pair
    is at least ``min_dist`` apart.

    Not in the paper: with several tracked corners their spread measures the size change
    directly (as Median Flow does); ``ScalingParams.point_weight`` mixes it with the angular
    estimate.
    """
    n = len(old)
    if n < 2:
        return float("nan")
    i, j = _pairs(n)
    d0 = np.linalg.norm(old[i] - old[j], axis=1)
    d1 = np.linalg.norm(new[i] - new[j], axis=1)
    ok = d0 >= min_dist
    if ok.sum() < 1:
        return float("nan")
    return float(median(d1[ok] / d0[ok]))


@functools.lru_cache(maxsize=128)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    # np.triu_indices costs more than the rest of point_scale; n is the few tracked corners.
    return np.triu_indices(n, 1)


def point_scale_xy(old: np.ndarray, new: np.ndarray, min_dist: float = 3.0) -> tuple[float, float]:
    """Median ratios of the pairwise |dx| and |dy| of (N, 2) points after / before (pairs at
    least ``min_dist`` apart on that axis); NaN for an axis without such a pair. Not in the
    paper: their quotient is the change of the box's aspect (``ScalingParams.aspect``)."""
    n = len(old)
    if n < 2:
        return float("nan"), float("nan")
    i, j = np.triu_indices(n, 1)
    out = []
    for a in (0, 1):
        d0 = np.abs(old[i, a] - old[j, a])
        d1 = np.abs(new[i, a] - new[j, a])
        ok = d0 >= min_dist
        out.append(float(np.median(d1[ok] / d0[ok])) if ok.any() else float("nan"))
    return out[0], out[1]


def angular_scale(
    prev_centre: tuple[float, float],
    centre: tuple[float, float],
    prev_size: tuple[float, float],
    frame_size: tuple[int, int],
    params: ScalingParams,
    min_size: float,
    points_factor: float = float("nan"),
) -> tuple[tuple[float, float], ScalingDiagnostics]:
    """New (w, h) from the previous size and the motion prev_centre -> centre.

    ``frame_size`` is (W, H) in the same coordinates; ``min_size`` the smallest side in px;
    ``points_factor`` the tracked corners' spread ratio (:func:`point_scale`), mixed in with
    ``params.point_weight`` when finite.
    """
    pw, ph = prev_size
    if not params.enabled:
        return (pw, ph), ScalingDiagnostics(enabled=False, case="off", factor=1.0)
    dx, dy = centre[0] - prev_centre[0], centre[1] - prev_centre[1]
    case, weight, theta = angular_weight(dx, dy, params.min_motion)
    ratio = 1.0
    factor = 1.0
    if case != "none":
        # Near the top row y_prev -> 0 and the ratio explodes; an object is at least its own
        # height below the horizon.
        y_prev = max(prev_centre[1], ph, 1.0)
        y_cur = max(y_prev + dy, 1.0)
        ratio = y_cur / y_prev
        factor = 1.0 + params.gain * weight * (ratio - 1.0)
    angular = factor
    if params.point_weight > 0 and math.isfinite(points_factor) and points_factor > 0:
        factor = (factor ** (1.0 - params.point_weight)) * (points_factor**params.point_weight)
    factor = min(1.0 + params.max_step, max(1.0 - params.max_step, factor))
    # Never below min_size and never larger than the frame.
    fw, fh = frame_size
    k_lo = max(min_size / max(pw, 1e-6), min_size / max(ph, 1e-6))
    k_hi = min(fw / max(pw, 1e-6), fh / max(ph, 1e-6))
    factor = min(max(factor, min(k_lo, 1.0)), max(k_hi, 1.0))
    return (pw * factor, ph * factor), ScalingDiagnostics(
        enabled=True, case=case, angle=theta, weight=weight, ratio=ratio, angular=angular,
        points=points_factor, factor=factor,
    )


def camera_zoom(m: np.ndarray | None) -> float:
    """The scale of a 2x3 similarity (the camera's motion of the background, prev -> cur):
    ``sqrt(|det|)`` of its linear part; NaN without one or for a degenerate one."""
    if m is None:
        return float("nan")
    k = math.sqrt(abs(float(m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0])))
    return k if math.isfinite(k) and k > 0 else float("nan")


def about_camera(factor: float, zoom: float, band: float, max_step: float) -> float:
    """The size factor kept within ``band`` of the ground's ``zoom`` (ratio, geometric: a
    factor between ``zoom / (1 + band)`` and ``zoom * (1 + band)``), then within ``max_step``
    of 1; ``factor`` unchanged when ``zoom`` is not finite (no camera measured).

    Not in the paper (``ScalingParams.camera``): a target on the ground scales with the ground
    around it; the corners' spread only says how the target's own size departs from that,
    and it drifts (two motion layers: truck4_1's truck and road; a smear under blur; a
    magnified blob), so its departure is bounded a frame. ``band`` 0 follows the zoom alone.
    """
    if not math.isfinite(zoom):
        return factor
    k = min(zoom * (1.0 + band), max(zoom / (1.0 + band), factor))
    return min(1.0 + max_step, max(1.0 - max_step, k))
