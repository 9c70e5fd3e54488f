"""Typed per-stage diagnostics of one tracked frame, and the frame's result.

Every stage returns one of these frozen dataclasses beside its output; :class:`FrameDiagnostics`
gathers them and ``to_dict()`` gives a JSON-ready dict (one level per stage, numbers and short
lists) that the session stores per frame and Foxglove plots. Coordinates are full-resolution
pixels unless a field says otherwise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from drotrack_annotate.types import Box, TrackStatus


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return round(v, 4) if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


class _Diag:
    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


@dataclass(frozen=True)
class CornerDiagnostics(_Diag):
    """Adaptive corner detection (run at init and at every re-detection)."""

    ran: bool = False
    reason: str = ""  # "init", "redetect: <why>", "recover"
    iterations: int = 0  # parameter relaxations tried
    found: int = 0  # Shi-Tomasi corners inside the box at the last iteration
    kept: int = 0  # corners selected (the CC)
    accepted: bool = False  # False: nothing passed alpha/beta, the best candidate was taken
    alpha: float = float("nan")  # histogram similarity of the selected corner(s), Eq. 1
    beta: float = float("nan")  # distance of the selected corner(s) to the box centre, px
    quality: float = float("nan")  # Shi-Tomasi quality level of the accepting iteration
    fallback: str = ""  # "" | "best-candidate" | "box-centre"


@dataclass(frozen=True)
class FlowDiagnostics(_Diag):
    """Pyramidal LK forward and backward on the selected point(s)."""

    tracked: int = 0  # points given to LK
    survived: int = 0  # points passing status, FB and error checks
    status_ok: int = 0  # forward and backward LK status == 1
    fb_error: float = float("nan")  # median forward-backward error of status-ok points, px
    lk_error: float = float("nan")  # median LK error of status-ok points
    dx: float = float("nan")  # median displacement of surviving points, px
    dy: float = float("nan")
    redetected: bool = False
    points: list[list[float]] = field(default_factory=list)  # surviving points [x, y], full-res px (review overlay)


@dataclass(frozen=True)
class CorrectionDiagnostics(_Diag):
    """Optical-flow relative correction (Eq. 3-6)."""

    enabled: bool = True
    offset_x: float = float("nan")  # the applied correction (corrected centre - flow point), px
    offset_y: float = float("nan")
    ratio: float = float("nan")  # RT_scale_F / RT_scale_FF = h_prev / h_ref
    cx: float = float("nan")  # corrected centre
    cy: float = float("nan")


@dataclass(frozen=True)
class FCMDiagnostics(_Diag):
    """FCM segmentation of the search area and the choice among its segments."""

    ran: bool = False
    reason: str = ""  # why it ran, or why not
    iterations: int = 0
    converged: bool = False
    segments: int = 0  # candidate segments after morphology and size filtering
    similarities: list[float] = field(default_factory=list)  # one per candidate segment
    similarity_kind: str = ""  # "cnn" (cosine, Eq. 7) or "hist" (fallback: histogram correlation)
    baseline: float = float("nan")  # the same similarity for the flow box (a segment must beat it)
    chosen: int = -1  # index into similarities, -1 = none
    used: bool = False  # the chosen segment beat the threshold and entered the fused box
    cnn_available: bool = False
    ms_fcm: float = 0.0
    ms_cnn: float = 0.0
    search_area: list[float] = field(default_factory=list)  # [x, y, w, h] full-res px (review overlay)
    segment_box: list[float] = field(default_factory=list)  # chosen segment's window, full-res px


@dataclass(frozen=True)
class ScalingDiagnostics(_Diag):
    """Relative angular scaling (Eq. 8-9)."""

    enabled: bool = True
    case: str = ""  # which of Eq. 9's seven cases
    angle: float = float("nan")  # motion angle, radians, atan2(dy, dx) (image y points down)
    weight: float = float("nan")  # the angular weight in [0, 1]
    ratio: float = float("nan")  # planar-scene size ratio y_cur / y_prev
    angular: float = 1.0  # the angular (Eq. 9) size factor
    points: float = float("nan")  # the tracked corners' spread ratio (not in the paper)
    factor: float = 1.0  # applied size factor (new / previous), after mixing and clamping
    camera: float = float("nan")  # the ground's zoom this frame, when it set the factor (``scaling.camera``)


@dataclass(frozen=True)
class ConfidenceDiagnostics(_Diag):
    """The signals the confidence is made of, each in [0, 1]."""

    survival: float = float("nan")
    fb: float = float("nan")
    lk: float = float("nan")
    hist: float = float("nan")  # histogram correlation of the box vs the template, clipped
    cnn: float = float("nan")  # CNN similarity of the chosen segment, when the CNN ran
    reason: str = ""  # why status is not "tracking"
    ncc: float = float("nan")  # template NCC at the final box (refinement on), in [-1, 1]
    moved: bool = False  # the refinement moved the box to the templates' NCC peak
    psr: float = float("nan")  # the correlation filter's peak-to-sidelobe ratio (dcf on)
    dcf_moved: bool = False  # the correlation filter's peak took the box (dcf on)
    spill: float = float("nan")  # target colour in the box's ring over inside it (extent.py): ~1+ = box too small
    edges: float = float("nan")  # gradient energy in the box's ring over inside it (extent.py): high = target past the box


@dataclass(frozen=True)
class RecoveryDiagnostics(_Diag):
    """Re-detection of a lost (or uncertain) target by template matching in a widening window."""

    ran: bool = False
    reason: str = ""  # why it ran ("lost", "periodic while uncertain")
    frames_lost: int = 0  # frames since the loss (0 while uncertain)
    window: list[float] = field(default_factory=list)  # searched [x, y, w, h], full-res px
    candidates: list[list[float]] = field(default_factory=list)  # verified peaks [x, y, w, h], full-res px
    ncc: list[float] = field(default_factory=list)  # TM_CCOEFF_NORMED of each candidate
    hist: list[float] = field(default_factory=list)  # histogram correlation to the template, each
    psr: list[float] = field(default_factory=list)  # the correlation filter's PSR around each checked (lost, reentry.verify_psr)
    cnn: list[float] = field(default_factory=list)  # CNN cosine similarity to the template, each (CNN on)
    need_hist: float = float("nan")  # the histogram correlation a candidate had to reach
    runner_up: float = float("nan")  # NCC of the second-best place (by shape, the best must beat it)
    chosen: int = -1  # index into candidates, -1 = none
    accepted: bool = False  # the track was re-initialised at the chosen candidate
    ms: float = 0.0


@dataclass(frozen=True)
class TimingDiagnostics(_Diag):
    """Milliseconds per stage of this frame."""

    prepare: float = 0.0  # ROI crop, grey conversion, half-size resize
    corners: float = 0.0
    flow: float = 0.0
    correction: float = 0.0
    fcm: float = 0.0
    cnn: float = 0.0
    scaling: float = 0.0
    confidence: float = 0.0
    recovery: float = 0.0
    refine: float = 0.0
    camera: float = 0.0
    dcf: float = 0.0
    total: float = 0.0


@dataclass(frozen=True)
class FrameDiagnostics:
    """Everything the tracker measured on one frame."""

    frame: int  # frames since init (init frame = 0)
    corners: CornerDiagnostics = field(default_factory=CornerDiagnostics)
    flow: FlowDiagnostics = field(default_factory=FlowDiagnostics)
    correction: CorrectionDiagnostics = field(default_factory=CorrectionDiagnostics)
    fcm: FCMDiagnostics = field(default_factory=FCMDiagnostics)
    scaling: ScalingDiagnostics = field(default_factory=ScalingDiagnostics)
    confidence: ConfidenceDiagnostics = field(default_factory=ConfidenceDiagnostics)
    recovery: RecoveryDiagnostics = field(default_factory=RecoveryDiagnostics)
    timing: TimingDiagnostics = field(default_factory=TimingDiagnostics)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"frame": self.frame}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Diag):
                out[f.name] = v.to_dict()
        return out


@dataclass(frozen=True)
class FrameResult:
    """The tracker's answer for one frame.

    ``box`` is ``None`` when ``status`` is LOST (the tracker does not guess); otherwise a
    full-resolution :class:`Box`. ``confidence`` in [0, 1]: low values predict failure.
    """

    box: Box | None
    status: TrackStatus
    confidence: float
    diagnostics: FrameDiagnostics
