"""Re-track planning and blending: pure functions behind :meth:`Session.retrack`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from drotrack_annotate.session_model import lerp_box

# --------------------------------------------------------------------------------------------
# Retrack planning and blending (pure)
# --------------------------------------------------------------------------------------------
#: Confidence given to frames the tracker reports LOST (so they head the review queue).
LOST_CONFIDENCE = 0.1
#: Two passes agree when their boxes overlap at least this much (a crossover between them).
AGREE_IOU = 0.5
#: Two passes' boxes overlapping this much are on the same target, a few pixels apart (on a
#: 13x10 px truck, 3 px is IoU 0.45): they are averaged, which beats keeping either one.
SAME_TARGET_IOU = 0.35


@dataclass(frozen=True, slots=True)
class Pass:
    """One tracker pass: init on ``init_frame``'s ``init_box``, then ``frames`` in order."""

    direction: str  # "forward" | "backward"
    init_frame: int
    init_box: Box
    frames: tuple[int, ...]
    partner: int | None = None  # index of the other pass over the same span, if any


def plan_passes(n: int, from_frame: int, box: Box, keys: Sequence[int], key_boxes: dict[int, Box | None], direction: str) -> list[Pass]:
    """The passes of a retrack (see :meth:`Session.retrack`); ``keys`` sorted keyframes.
    ``between``: only the span up to the next keyframe, forward from ``from_frame`` and backward
    from that keyframe, blended (``both`` does that on each side of ``from_frame``)."""
    nxt = next((k for k in keys if k > from_frame), None)
    prv = next((k for k in reversed(keys) if k < from_frame), None)
    after = tuple(range(from_frame + 1, nxt if nxt is not None else n))
    before = tuple(range(from_frame - 1, prv if prv is not None else -1, -1))
    out: list[Pass] = []
    if direction in ("forward", "both", "between") and after:
        out.append(Pass("forward", from_frame, box, after))
        if direction in ("both", "between") and nxt is not None and key_boxes.get(nxt) is not None:
            out[-1] = Pass("forward", from_frame, box, after, partner=len(out))
            out.append(Pass("backward", nxt, key_boxes[nxt], tuple(reversed(after)), partner=len(out) - 1))  # type: ignore[arg-type]
    if direction in ("backward", "both") and before:
        out.append(Pass("backward", from_frame, box, before))
        if direction == "both" and prv is not None and key_boxes.get(prv) is not None:
            out[-1] = Pass("backward", from_frame, box, before, partner=len(out))
            out.append(Pass("forward", prv, key_boxes[prv], tuple(reversed(before)), partner=len(out) - 1))  # type: ignore[arg-type]
    return out


def drop_beyond_new_keys(
    passes: Sequence[Pass], raw: Sequence[dict[int, FrameLabel]], finals: dict[int, FrameLabel], keys: set[int]
) -> dict[int, FrameLabel]:
    """``finals`` without the frames every pass reached only through a keyframe made during
    the run (``keys``: the keyframes now; a pass's frames held none when it was planned).
    A blended frame whose partner pass went through such a keyframe keeps its own pass's label."""
    valid: list[set[int]] = []
    for p in passes:
        ok: set[int] = set()
        for f in p.frames:
            if f in keys:
                break
            ok.add(f)
        valid.append(ok)
    out: dict[int, FrameLabel] = {}
    for f, lab in finals.items():
        ok_passes = [pi for pi, v in enumerate(valid) if f in v]
        if not ok_passes:
            continue
        if len(ok_passes) == 1 and passes[ok_passes[0]].partner is not None:
            own = raw[ok_passes[0]].get(f)
            if own is None:  # that pass never got here (cancelled): only the void one did
                continue
            lab = own
        out[f] = lab
    return out


def result_label(frame: int, res: Any, width: int, height: int, reviewer: str, now: float, run_id: str) -> FrameLabel:
    """A tracker FrameResult as a proposal. LOST (or no box) -> ABSENT, LOST, no box, low conf;
    a box that left the image -> OUT_OF_VIEW."""
    conf = float(res.confidence) if res.confidence is not None and math.isfinite(res.confidence) else 0.0
    status = TrackStatus(res.status)
    if status is TrackStatus.LOST or res.box is None:
        return FrameLabel(frame, None, FrameState.ABSENT, BoxSource.PROPOSAL, reviewer, now, min(conf, LOST_CONFIDENCE), TrackStatus.LOST, run_id)
    box = res.box.clipped(width, height)
    if box.is_empty():
        return FrameLabel(frame, None, FrameState.OUT_OF_VIEW, BoxSource.PROPOSAL, reviewer, now, min(conf, LOST_CONFIDENCE), status, run_id)
    return FrameLabel(frame, box, FrameState.PRESENT, BoxSource.PROPOSAL, reviewer, now, conf, status, run_id)


def _pass_weights(a_anchor: int, b_anchor: int, frame: int) -> tuple[float, float]:
    """Each pass's closeness to its own anchor, summing to 1 (linear interpolation's weights)."""
    da, db = abs(frame - a_anchor), abs(frame - b_anchor)
    return (db / (da + db), da / (da + db)) if da + db > 0 else (0.5, 0.5)


def blend_passes(a: FrameLabel, a_anchor: int, b: FrameLabel, b_anchor: int, frame: int, keep: str | None = None
                 ) -> tuple[FrameLabel, float | None]:
    """Combine two passes' proposals for ``frame`` (started at ``a_anchor`` / ``b_anchor``).

    Each pass is weighted by its closeness to its own anchor times its confidence. Boxes on
    the same target (IoU >= SAME_TARGET_IOU) are averaged with those weights -- with equal
    confidences this is exactly linear interpolation between the anchors -- except that
    below AGREE_IOU pass ``keep`` (``"a"`` or ``"b"``: :func:`blend_span` decides it for a
    whole span) weighs at least half; boxes further apart keep pass ``keep``, or without it
    the better-weighted one. Below AGREE_IOU the confidence is lowered (and the status
    UNCERTAIN) in proportion to how far from both anchors the frame is and how little the
    passes overlap. With ``keep``, a frame only one pass has a box on takes the kept pass's
    label, box or not.
    Returns the label and the two passes' IoU (None when either had no box).
    """
    wa, wb = _pass_weights(a_anchor, b_anchor, frame)
    ca = a.confidence if a.confidence is not None else 0.5
    cb = b.confidence if b.confidence is not None else 0.5
    if a.box is None and b.box is None:
        return (a if (keep == "a" if keep else wa * ca >= wb * cb) else b), None
    if a.box is None or b.box is None:
        if keep:
            return (a if keep == "a" else b), None
        return (b if a.box is None else a), None
    iou = box_iou(a.box, b.box)
    sa, sb = wa * ca, wb * cb
    # Near an anchor its own pass is trustworthy whatever the far pass says; the disagreement
    # counts most half-way, where neither pass has the better claim.
    penalty = pass_ambiguity(a_anchor, b_anchor, frame) * max(0.0, AGREE_IOU - iou)
    if iou >= SAME_TARGET_IOU:
        if sa + sb <= 0:
            sa, sb = wa, wb
        k = sb / (sa + sb)
        if keep and iou < AGREE_IOU:  # the same target, not agreeing: the kept pass leads
            k = min(k, 0.5) if keep == "a" else max(k, 0.5)
        box = lerp_box(a.box, b.box, k)
        conf = (sa * ca + sb * cb) / (sa + sb) if sa + sb > 0 else min(ca, cb)
        worst = TrackStatus.TRACKING if a.status is b.status is TrackStatus.TRACKING and penalty <= 0.1 else TrackStatus.UNCERTAIN
        base = a if sa >= sb else b
        return FrameLabel(frame, box, FrameState.PRESENT, BoxSource.PROPOSAL, base.reviewer, base.time, conf * (1.0 - penalty), worst,
                          base.run_id), iou
    best = (a if keep == "a" else b) if keep else (a if sa >= sb else b)
    conf = (best.confidence if best.confidence is not None else 0.5) * (1.0 - penalty)
    status = TrackStatus.UNCERTAIN if penalty > 0.1 else best.status
    return FrameLabel(frame, best.box, best.state, BoxSource.PROPOSAL, best.reviewer, best.time, conf, status, best.run_id), iou


def blend_span(a: Mapping[int, FrameLabel], a_anchor: int, b: Mapping[int, FrameLabel], b_anchor: int
               ) -> dict[int, tuple[FrameLabel, float | None]]:
    """Blend two passes over one span (``a`` tracked from keyframe ``a_anchor``, ``b`` from
    ``b_anchor``; frame -> proposal) on the frames both reached: ``(label, passes' IoU)``.

    A tracker that has lost the target rarely finds its way back, so each pass is right from
    its own keyframe up to where it fails, and where both are right they agree. So each pass
    is kept from its own keyframe up to one crossover frame, and the other pass beyond it;
    the crossover is a frame where the two agree (IoU >= AGREE_IOU) whenever there is one
    (else where they overlap most) -- then a pass that failed (lost, or confidently on the
    wrong thing) half-way is cut off before it fails and a frame either pass had right stays
    right. Among the admissible crossovers the one with the most support wins: the sum, over
    the frames each pass keeps, of its confidence times its closeness to its keyframe. Boxes
    on the same target are averaged (:func:`blend_passes`, the kept pass leading). A
    per-frame choice would instead hand frames to whichever pass reports the higher
    confidence there, and a tracker's confidence is least trustworthy exactly where it has
    drifted.
    """
    frames = sorted(set(a) & set(b), key=lambda f: abs(f - a_anchor))
    n = len(frames)
    if n == 0:
        return {}

    def support(lab: FrameLabel, w: float) -> float:
        return w * (lab.confidence if lab.confidence is not None else 0.5) if lab.box is not None else 0.0

    sa, sb, overlap = [], [], []
    for f in frames:
        wa, wb = _pass_weights(a_anchor, b_anchor, f)
        sa.append(support(a[f], wa))
        sb.append(support(b[f], wb))
        la, lb = a[f].box, b[f].box
        overlap.append(box_iou(la, lb) if la is not None and lb is not None else 0.0)
    best = max(overlap)
    agree = [i for i, v in enumerate(overlap) if v >= min(AGREE_IOU, best)] if best > 0 else []
    # score(k): pass a keeps frames[:k + 1], pass b the rest
    total_b = sum(sb)
    scores, acc_a, acc_b = [total_b], 0.0, total_b
    for i in range(n):
        acc_a += sa[i]
        acc_b -= sb[i]
        scores.append(acc_a + acc_b)
    candidates = agree if agree else range(-1, n)
    k = max(candidates, key=lambda c: (scores[c + 1], -abs(2 * c + 1 - n)))  # ties: nearer the middle
    return {f: blend_passes(a[f], a_anchor, b[f], b_anchor, f, keep="a" if i <= k else "b") for i, f in enumerate(frames)}


def pass_ambiguity(a_anchor: int, b_anchor: int, frame: int) -> float:
    """0 on either anchor, 1 half-way between: how little either pass's claim outweighs the other's."""
    da, db = abs(frame - a_anchor), abs(frame - b_anchor)
    return 2.0 * min(da, db) / (da + db) if da + db > 0 else 0.0


