"""The review queue: frames ranked by how likely their proposal is wrong (worst first).

Pure functions over resolved labels and per-frame tracker figures, so the ranking is
testable without a session. Each signal adds to a frame's score and names itself in
``reasons`` so a reviewer sees *why* a frame is queued:

* low tracker confidence, status uncertain / lost;
* a large forward-backward LK error (``diagnostics.flow.fb_error``);
* forward and backward passes that disagree where they meet (``fb_iou`` of a ``both`` run);
* an abrupt jump of scale or centre relative to the previous frame;
* disagreement with linear interpolation between the surrounding keyframes;
* an imported (ground-truth) box that a confident tracker proposal disagrees with: imported
  labels are often wrong in exactly the frames a tracker finds hard to believe.

Keyframes (reviewed frames) never enter the queue; frames with nothing proposed neither.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus

#: Frames scoring below this are not worth a reviewer's look.
MIN_SCORE = 0.15
#: Signal thresholds: beyond these a frame's change is abrupt for a drone clip.
SCALE_JUMP = math.log(1.25)
CENTRE_JUMP = 0.35  # centre moved by more than this many box diagonals in one frame
FB_ERROR_PX = 1.0
LOW_CONFIDENCE = 0.5
INTERP_MAX_GAP = 100  # frames: beyond this, interpolation says little about the truth
#: Interpolation is a weak prior (drones turn): its disagreement counts less than the tracker's.
INTERP_WEIGHT = 0.5


@dataclass(frozen=True, slots=True)
class QueueItem:
    """A frame to review: higher ``score`` = more likely wrong; ``reasons`` say why."""

    frame: int
    score: float
    reasons: tuple[str, ...]
    track_id: int = 0


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes (0 when either is empty)."""
    iw = min(a.x2, b.x2) - max(a.x, b.x)
    ih = min(a.y2, b.y2) - max(a.y, b.y)
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = a.area + b.area - inter
    return inter / union if union > 0 else 0.0


def _lerp(a: Box, b: Box, t: float) -> Box:
    return Box(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.w + (b.w - a.w) * t, a.h + (b.h - a.h) * t)


def find_fb_error(diag: Mapping | None) -> float | None:
    """The median forward-backward error (px) in a diagnostics dict (``flow.fb_error``)."""
    if not diag:
        return None
    flow = diag.get("flow")
    v = flow.get("fb_error") if isinstance(flow, Mapping) else diag.get("fb_error")
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def score_frames(
    labels: Sequence[FrameLabel],
    extras: Mapping[int, Mapping[str, float]] | None = None,
    track_id: int = 0,
) -> list[QueueItem]:
    """Score every proposed, unreviewed frame of one track; unsorted, ``score > 0`` only.

    ``labels``: one resolved label per frame (index = frame). ``extras``: per frame optional
    ``fb_error`` (px), ``fb_iou`` (forward/backward agreement of a two-way run) with ``fb_amb``
    (0 next to an anchor keyframe, 1 half-way) and, for
    imported labels, ``prop_iou`` / ``prop_conf`` (overlap with the tracker's proposal under it
    and that proposal's confidence).
    """
    extras = extras or {}
    keys = [i for i, lab in enumerate(labels) if lab.is_keyframe]
    out = []
    ki = 0
    for f, lab in enumerate(labels):
        if lab.is_keyframe or lab.source is BoxSource.NONE:
            continue
        while ki < len(keys) and keys[ki] < f:
            ki += 1
        score = 0.0
        reasons: list[str] = []
        if lab.status is TrackStatus.LOST:
            score += 1.0
            reasons.append("tracker lost the target")
        elif lab.status is TrackStatus.UNCERTAIN:
            score += 0.5
            reasons.append("tracker uncertain")
        if lab.confidence is not None:
            score += 1.0 - lab.confidence
            if lab.confidence < LOW_CONFIDENCE:
                reasons.append(f"low confidence {lab.confidence:.2f}")
        ex = extras.get(f, {})
        fb = ex.get("fb_error")
        if fb is not None and fb > FB_ERROR_PX:
            score += 0.5 * min(fb / (4 * FB_ERROR_PX), 1.0)
            reasons.append(f"forward-backward error {fb:.1f} px")
        fbiou = ex.get("fb_iou")
        if fbiou is not None and fbiou < 0.5:
            # Weighed by how far the frame is from both anchors: next to a keyframe its own
            # pass is right whatever the far pass says.
            s_fb = (1.0 - fbiou) * float(ex.get("fb_amb", 1.0))
            score += s_fb
            if s_fb > 0.15:
                reasons.append(f"forward and backward passes disagree (IoU {fbiou:.2f})")
        piou = ex.get("prop_iou")
        if lab.source is BoxSource.IMPORTED and piou is not None and piou < 0.5:
            pconf = float(ex.get("prop_conf", 0.5))
            score += (1.0 - piou) * pconf * 1.5
            reasons.append(f"imported box disagrees with the tracker (IoU {piou:.2f}, tracker confidence {pconf:.2f})")
        prev = labels[f - 1] if f > 0 else None
        # A jump back to where the frame before last was is the previous frame's outlier, not
        # this frame's fault: blame only the outlier.
        before_prev = labels[f - 2].box if f > 1 else None
        back = before_prev is not None and lab.box is not None and box_iou(before_prev, lab.box) >= 0.5
        if not back and lab.box is not None and prev is not None and prev.box is not None and prev.box.area > 0 and lab.box.area > 0:
            ratio = lab.box.area / prev.box.area
            if abs(math.log(ratio)) > SCALE_JUMP:
                score += 0.8 * min(abs(math.log(ratio)) / math.log(2.0), 1.0)
                reasons.append(f"scale jump x{math.sqrt(ratio):.2f}")
            diag = math.hypot(prev.box.w, prev.box.h)
            d = math.hypot(lab.box.cx - prev.box.cx, lab.box.cy - prev.box.cy) / diag
            if d > CENTRE_JUMP:
                score += 0.8 * min(d / (3 * CENTRE_JUMP), 1.0)
                reasons.append(f"centre jump {d:.2f} box diagonals")
        if lab.box is not None and 0 < ki <= len(keys) - 1:
            a, b = keys[ki - 1], keys[ki]
            la, lb = labels[a], labels[b]
            if la.box is not None and lb.box is not None and b - a < INTERP_MAX_GAP:
                iou = box_iou(lab.box, _lerp(la.box, lb.box, (f - a) / (b - a)))
                if iou < 0.5:
                    score += INTERP_WEIGHT * (1.0 - iou) * (1.0 - (b - a) / INTERP_MAX_GAP)
                    reasons.append(f"disagrees with interpolation between keyframes {a} and {b} (IoU {iou:.2f})")
        if score > 0 and not reasons and lab.confidence is not None:
            reasons.append(f"confidence {lab.confidence:.2f}")
        if score > 0:
            out.append(QueueItem(f, round(score, 4), tuple(reasons), track_id))
    return out


def rank(items: Sequence[QueueItem], n: int | None = 20, min_score: float = MIN_SCORE) -> list[QueueItem]:
    """The ``n`` worst items (all when ``n`` is None), highest score first, ties by frame."""
    kept = sorted((it for it in items if it.score >= min_score), key=lambda it: (-it.score, it.track_id, it.frame))
    return kept if n is None else kept[: max(0, int(n))]
