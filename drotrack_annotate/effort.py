"""Labelling effort: how many boxes a reviewer has to draw with a tracker, and without one.

Two workflows, simulated against the ground truth:

- **Tracker + corrections** (:func:`simulate_corrections`): the tracker runs forward from
  frame 1's box; at the first frame whose proposal has IoU < ``threshold`` (0.5) with the
  ground truth, the reviewer draws the right box there and the tracker re-initialises on it;
  and so on to the end. A lost proposal (``None``) on a frame with the target is a failure
  too. On frames without the target (gt absent) nothing is drawn; a proposal there is one
  "state fix" (the reviewer marks the frame absent), counted apart.
- **Keyframes + linear interpolation** (:func:`interpolation_keyframes`), as in CVAT or Label
  Studio: greedy, from the last keyframe the span is extended as far as interpolating to the
  ground truth at its end keeps every frame at IoU >= ``threshold``, and a keyframe is placed
  there. Interpolation never crosses an absent frame: each visible run is its own track
  segment, and each absent run costs one "outside" keyframe (a state fix).

``corrections`` excludes the first box (drawn in both workflows); ``drawn = corrections + 1``.

Confidence as a failure predictor (:func:`failure_recall`): of the frames where the tracker
failed (IoU < threshold), the fraction that rank among the lowest-confidence ``fraction``
(10 %) of scored frames -- what a review queue sorted by confidence would have shown first.
A tracker without a score gets ``None`` ("n/a"); chance level is ``fraction``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.types import Box

#: IoU below which a reviewer corrects a proposal.
IOU_THRESHOLD = 0.5


@dataclass(frozen=True)
class EffortResult:
    """The reviewer's work on one sequence (or summed over several) with one workflow."""

    workflow: str  # tracker name, or "interpolation"
    frames: int
    corrections: int  # boxes drawn after the first one
    state_fixes: int  # frames marked absent by hand (tracker proposed a box on an absent frame)
    mean_iou: float  # of the final labels against the ground truth, over frames with a target
    failure_recall: float | None  # see failure_recall(); None when the tracker has no confidence
    failures: int = 0  # failure frames behind failure_recall
    sequences: int = 1

    @property
    def drawn(self) -> int:
        return self.corrections + self.sequences

    @property
    def corrections_per_100(self) -> float:
        return 100.0 * self.corrections / self.frames if self.frames else float("nan")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["drawn"] = self.drawn
        d["corrections_per_100"] = self.corrections_per_100
        return d


def _iou1(a: Box | None, b: Box | None) -> float:
    if a is None or b is None:
        return 0.0
    return float(np.nan_to_num(iou(boxes_to_array([a]), boxes_to_array([b]))[0]))


def failure_recall(confidence: Sequence[float | None], ious: Sequence[float], fraction: float = 0.1,
                   threshold: float = IOU_THRESHOLD) -> tuple[float | None, int]:
    """``(recall, failures)``: share of failure frames among the lowest-confidence ``fraction``.

    Frames with confidence ``None`` or NaN (init frames, frames without ground truth: pass NaN
    IoU) are left out. The lowest ``ceil(fraction * n)`` frames are taken by a stable sort, so
    exactly that many are flagged even when scores tie. ``None`` when no frame has a score or
    no frame failed.
    """
    if len(confidence) != len(ious):
        raise InputError(f"{len(confidence)} confidences for {len(ious)} IoUs")
    c = np.array([np.nan if v is None else float(v) for v in confidence], dtype=np.float64)
    o = np.asarray(ious, dtype=np.float64)
    keep = np.isfinite(c) & np.isfinite(o)
    c, o = c[keep], o[keep]
    failed = o < threshold
    if len(c) == 0 or not failed.any():
        return None, int(failed.sum())
    k = max(1, math.ceil(fraction * len(c)))
    flagged = np.zeros(len(c), bool)
    flagged[np.argsort(c, kind="stable")[:k]] = True
    return float((flagged & failed).sum() / failed.sum()), int(failed.sum())


def simulate_corrections(
    tracker_name: str,
    init: Callable[[np.ndarray, Box], None],
    update: Callable[[np.ndarray], Box | None],
    frames: Iterable[tuple[int, np.ndarray]],
    gt: Sequence[Box | None],
    *,
    confidence: Callable[[], float | None] = lambda: None,
    threshold: float = IOU_THRESHOLD,
    progress: Callable[[int, int], None] | None = None,
) -> EffortResult:
    """Run the tracker + reviewer loop (module docstring) over ``frames`` (``(i, BGR frame)``).

    ``init``/``update`` are the tracker's; ``confidence()`` reads its score after an update.
    Re-initialisation happens on the corrected frame with the ground-truth box. After an
    absent stretch the tracker keeps running; if it lost the target, the first frame with the
    target back fails and is corrected.
    """
    n = len(gt)
    labels: list[Box | None] = [None] * n
    confs: list[float | None] = [None] * n
    ious_raw: list[float] = [float("nan")] * n
    corrections = state_fixes = 0
    started = False
    for i, frame in frames:
        if i >= n:
            break
        if progress is not None:
            progress(i + 1, n)
        g = gt[i]
        if not started:
            if g is None:  # nothing to draw yet: the reviewer starts on the first visible frame
                continue
            init(frame, g)
            labels[i], started = g, True
            continue
        pred = update(frame)
        confs[i] = confidence()
        if g is None:
            state_fixes += pred is not None
            labels[i] = None
            continue
        ov = _iou1(pred, g)
        ious_raw[i] = ov
        if ov < threshold:
            corrections += 1
            labels[i] = g
            init(frame, g)
        else:
            labels[i] = pred
    recall, failures = failure_recall(confs, ious_raw, threshold=threshold)
    if all(c is None for c in confs):
        recall = None
    return EffortResult(tracker_name, n, corrections, state_fixes, _mean_label_iou(labels, gt), recall, failures)


def _mean_label_iou(labels: Sequence[Box | None], gt: Sequence[Box | None]) -> float:
    vals = [_iou1(lab, g) for lab, g in zip(labels, gt) if g is not None]
    return float(np.mean(vals)) if vals else float("nan")


def lerp_box(a: Box, b: Box, t: float) -> Box:
    """Linear interpolation of x, y, w, h between two keyframe boxes (CVAT's rectangles)."""
    return Box(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.w + (b.w - a.w) * t, a.h + (b.h - a.h) * t)


def _span_ok(gt_arr: np.ndarray, k: int, e: int, threshold: float) -> bool:
    """True when interpolating gt[k] -> gt[e] keeps every frame in between at IoU >= threshold."""
    if e - k < 2:
        return True
    t = (np.arange(k + 1, e) - k) / (e - k)
    interp = gt_arr[k] + (gt_arr[e] - gt_arr[k]) * t[:, None]
    return bool((iou(interp, gt_arr[k + 1:e]) >= threshold).all())


def interpolation_keyframes(gt: Sequence[Box | None], threshold: float = IOU_THRESHOLD) -> list[int]:
    """Frames a reviewer places keyframes on with linear interpolation (greedy, see module doc).

    Each visible run gets its first frame, its last frame and what lies between as needed.
    """
    arr = boxes_to_array(gt)
    present = ~np.isnan(arr).any(axis=1)
    keys: list[int] = []
    i, n = 0, len(gt)
    while i < n:
        if not present[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and present[j + 1]:
            j += 1
        # visible run i..j
        k = i
        keys.append(k)
        while k < j:
            e = k + 1
            while e + 1 <= j and _span_ok(arr, k, e + 1, threshold):
                e += 1
            keys.append(e)
            k = e
        i = j + 1
    return keys


def interpolated_labels(gt: Sequence[Box | None], keys: Sequence[int]) -> list[Box | None]:
    """The labels interpolation produces from keyframes ``keys`` (boxes copied from ``gt``)."""
    out: list[Box | None] = [None] * len(gt)
    ks = sorted(keys)
    for a, b in zip(ks, ks[1:]):
        ga, gb = gt[a], gt[b]
        out[a], out[b] = ga, gb
        if ga is None or gb is None or any(gt[f] is None for f in range(a + 1, b)):
            continue
        for f in range(a + 1, b):
            out[f] = lerp_box(ga, gb, (f - a) / (b - a))
    for k in ks:
        out[k] = gt[k]
    return out


def simulate_interpolation(gt: Sequence[Box | None], threshold: float = IOU_THRESHOLD) -> EffortResult:
    """The keyframe + interpolation workflow's effort on one sequence."""
    keys = interpolation_keyframes(gt, threshold)
    labels = interpolated_labels(gt, keys)
    arr = boxes_to_array(gt)
    present = ~np.isnan(arr).any(axis=1)
    # one "outside" keyframe per absent run that follows a visible frame
    outside = int(sum(1 for f in range(1, len(gt)) if not present[f] and present[f - 1]))
    return EffortResult("interpolation", len(gt), max(0, len(keys) - 1), outside,
                        _mean_label_iou(labels, gt), None, 0)


def sum_efforts(results: Sequence[EffortResult]) -> EffortResult:
    """Totals over sequences (corrections per 100 frames then weighs by frames, as work does);
    mean IoU and failure recall are unweighted means over the sequences that have them."""
    if not results:
        raise InputError("no effort results to sum")
    ious = [r.mean_iou for r in results if np.isfinite(r.mean_iou)]
    recalls = [r.failure_recall for r in results if r.failure_recall is not None]
    return EffortResult(
        workflow=results[0].workflow,
        frames=sum(r.frames for r in results),
        corrections=sum(r.corrections for r in results),
        state_fixes=sum(r.state_fixes for r in results),
        mean_iou=float(np.mean(ious)) if ious else float("nan"),
        failure_recall=float(np.mean(recalls)) if recalls else None,
        failures=sum(r.failures for r in results),
        sequences=sum(r.sequences for r in results),
    )
