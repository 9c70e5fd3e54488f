"""The DroTrack tracker (Hamdi, Salim, Kim, FUZZ-IEEE 2020): one module per stage.

``corners`` (adaptive corner detection) -> ``flow`` (pyramidal LK + forward-backward) ->
``correction`` (relative correction) -> ``fcm`` (spatial intuitionistic FCM) + ``features``
(VGG16 similarity) -> ``scaling`` (relative angular scaling) -> ``drotrack`` (fusion, status,
confidence). ``run.track_sequence`` is the frame loop shared by the CLI, the session and the UI.
"""

from drotrack_annotate.tracker.diagnostics import (
    ConfidenceDiagnostics,
    CornerDiagnostics,
    CorrectionDiagnostics,
    FCMDiagnostics,
    FlowDiagnostics,
    FrameDiagnostics,
    FrameResult,
    RecoveryDiagnostics,
    ScalingDiagnostics,
    TimingDiagnostics,
)
from drotrack_annotate.tracker.drotrack import DroTrack

__all__ = [
    "DroTrack",
    "FrameResult",
    "FrameDiagnostics",
    "CornerDiagnostics",
    "FlowDiagnostics",
    "CorrectionDiagnostics",
    "FCMDiagnostics",
    "ScalingDiagnostics",
    "ConfidenceDiagnostics",
    "RecoveryDiagnostics",
    "TimingDiagnostics",
]
