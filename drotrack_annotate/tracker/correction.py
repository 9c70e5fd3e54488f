"""Stage 3: optical-flow relative correction (paper Eq. 3-6).

At the frame where the corner(s) were selected (the first frame, or a re-detection), the
offset ``Delta = FF - F`` from each corner to the box centre is fixed. On a later frame the
corrected centre is ``CP = F + Delta * RT_scale_F / RT_scale_FF`` with
``RT_scale = h_RT / h_frame``; the frame height cancels, so the ratio is
``h_prev / h_ref`` (the box height now vs when the offset was fixed). We store
``Delta / h_ref`` per point, so the ratio is applied by multiplying with ``h_prev``.

With several corners each gives its own corrected centre and we take the median (robust to
one point slipping); with one corner it is exactly Eq. 5-6. With correction disabled (the
paper's ablation without "rc") the box is centred on the tracked corner(s): the centre of
their convex hull, as the paper defines CC.
"""

from __future__ import annotations

import cv2
import numpy as np

from drotrack_annotate.tracker.diagnostics import CorrectionDiagnostics
from drotrack_annotate.tracker.flow import median  # np.median bit for bit, without its ~10 us dispatch


def anchor_offsets(points: np.ndarray, centre: tuple[float, float], h_ref: float) -> np.ndarray:
    """Per-point offsets ``(centre - point) / h_ref`` -> (N, 2) float32."""
    c = np.asarray(centre, np.float32).reshape(1, 2)
    return ((c - points.reshape(-1, 2)) / max(h_ref, 1e-6)).astype(np.float32)


def hull_centre(points: np.ndarray) -> tuple[float, float]:
    """Centroid of the convex hull of (N, 2) points (the points' mean for N < 3)."""
    pts = points.reshape(-1, 2).astype(np.float32)
    if len(pts) >= 3:
        hull = cv2.convexHull(pts)
        m = cv2.moments(hull)
        if abs(m["m00"]) > 1e-6:
            return (m["m10"] / m["m00"], m["m01"] / m["m00"])
    c = pts.mean(axis=0)
    return (float(c[0]), float(c[1]))


def corrected_centre(
    points: np.ndarray, offsets: np.ndarray, h_prev: float, h_ref: float, enabled: bool
) -> tuple[tuple[float, float], CorrectionDiagnostics]:
    """The corrected centre from tracked (N, 2) points and their (N, 2) normalised offsets."""
    pts = points.reshape(-1, 2)
    cc = hull_centre(pts)
    if not enabled:
        return cc, CorrectionDiagnostics(enabled=False, offset_x=0.0, offset_y=0.0, ratio=1.0, cx=cc[0], cy=cc[1])
    est = pts + offsets.reshape(-1, 2) * float(h_prev)
    c = median(est, axis=0)
    cx, cy = float(c[0]), float(c[1])
    return (cx, cy), CorrectionDiagnostics(
        enabled=True,
        offset_x=cx - cc[0],
        offset_y=cy - cc[1],
        ratio=float(h_prev) / max(float(h_ref), 1e-6),
        cx=cx,
        cy=cy,
    )
