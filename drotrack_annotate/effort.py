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
from typing import Any

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState

#: IoU below which a reviewer corrects a proposal.
IOU_THRESHOLD = 0.5


class _Counted:
    """What every reviewer simulation reports beside its own counts (``frames``,
    ``corrections``, ``sequences`` are the dataclass's fields)."""

    frames: int
    corrections: int
    sequences: int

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


@dataclass(frozen=True)
class EffortResult(_Counted):
    """The reviewer's work on one sequence (or summed over several) with one workflow."""

    workflow: str  # tracker name, or "interpolation"
    frames: int
    corrections: int  # boxes drawn after the first one
    state_fixes: int  # frames marked absent by hand (tracker proposed a box on an absent frame)
    mean_iou: float  # of the final labels against the ground truth, over frames with a target
    failure_recall: float | None  # see failure_recall(); None when the tracker has no confidence
    failures: int = 0  # failure frames behind failure_recall
    sequences: int = 1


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


# -- the tool's own workflow and queue-guided review ----------------------------------------
#
# Both drive the session's re-track semantics (session_plan.plan_passes / blend_span /
# result_label: the same pure functions Session.retrack uses) over an in-memory label list,
# so a simulated reviewer meets exactly what the tool would show, without MCAP files.

@dataclass(frozen=True)
class ReviewResult(_Counted):
    """A simulated reviewer's work on one sequence (or summed over several)."""

    workflow: str  # "tool-forward", "tool-both", "queue-forward", ...
    frames: int
    corrections: int  # boxes drawn after the first one
    state_fixes: int  # frames marked absent (a box was shown where the target is not)
    looked_at: int  # frames the reviewer looked at (tool workflow: up to the last fix, in order)
    wrong_left: int  # frames still wrong when the reviewer stopped (queue empty)
    tracked: int  # tracker updates the re-tracks ran
    sequences: int = 1


def sum_reviews(results: Sequence[ReviewResult]) -> ReviewResult:
    if not results:
        raise InputError("no review results to sum")
    return ReviewResult(
        results[0].workflow, *(sum(getattr(r, k) for r in results) for k in
                               ("frames", "corrections", "state_fixes", "looked_at", "wrong_left", "tracked", "sequences")),
    )


def label_wrong(lab: FrameLabel, g: Box | None, threshold: float = IOU_THRESHOLD) -> bool:
    """A reviewer fixes this frame: the target is there and the box is missing or off
    (IoU < ``threshold``), or a box is shown where the target is not."""
    if g is None:
        return lab.box is not None
    return lab.box is None or _iou1(lab.box, g) < threshold


class _Review:
    """Labels of one track under a simulated reviewer; ``retrack`` is Session.retrack's
    semantics (passes planned by keyframes, two-pass spans blended)."""

    def __init__(self, make: Callable[[], Any], frame: Callable[[int], np.ndarray], gt: Sequence[Box | None],
                 width: int, height: int, direction: str, threshold: float) -> None:
        self.make, self.frame, self.gt, self.w, self.h = make, frame, list(gt), width, height
        self.direction, self.threshold = direction, threshold
        self.n = len(gt)
        self.labels: list[FrameLabel] = [FrameLabel(f, None) for f in range(self.n)]
        self.extras: dict[int, dict[str, float]] = {}
        self.tracked = 0
        self._engine: Any = None

    def keys(self) -> list[int]:
        return [f for f, lab in enumerate(self.labels) if lab.is_keyframe]

    def set_key(self, f: int, box: Box | None) -> None:
        state = FrameState.PRESENT if box is not None else FrameState.ABSENT
        self.labels[f] = FrameLabel(f, box, state, BoxSource.CORRECTED, "sim")
        self.extras.pop(f, None)

    def fix(self, f: int, lazy: bool) -> bool:
        """Fix wrong frame ``f`` as a reviewer does: mark it absent (no target there), or draw
        the true box and re-track from it. True when a box was drawn (a correction)."""
        if self.gt[f] is None:
            self.set_key(f, None)
            return False
        self.set_key(f, self.gt[f])
        self.retrack(f, lazy=lazy)
        return True

    def wrong(self, f: int) -> bool:
        return label_wrong(self.labels[f], self.gt[f], self.threshold)

    def needs_box(self, f: int) -> bool:
        return self.gt[f] is not None and self.wrong(f)

    def retrack(self, c: int, lazy: bool) -> None:
        """Re-propose from keyframe ``c``. ``lazy``: a pass that runs to the clip's end stops
        at its first frame needing a box (a reviewer going in frame order fixes that one
        next, and its re-track replaces everything after it)."""
        from drotrack_annotate.review_queue import diagnostic_signals
        from drotrack_annotate.session_plan import blend_span, pass_ambiguity, plan_passes, result_label

        keys = self.keys()
        box = self.labels[c].box
        assert box is not None
        passes = plan_passes(self.n, c, box, keys, {k: self.labels[k].box for k in keys}, self.direction)
        if self._engine is None:
            self._engine = self.make()
        raw: list[dict[int, tuple[FrameLabel, dict]]] = [{} for _ in passes]
        for pi, p in enumerate(passes):
            self._engine.init(self.frame(p.init_frame), p.init_box)
            open_ended = p.partner is None and (p.frames[-1] == self.n - 1 if p.direction == "forward" else p.frames[-1] == 0)
            for f in p.frames:
                res = self._engine.update(self.frame(f))
                self.tracked += 1
                lab = result_label(f, res, self.w, self.h, "sim", 0.0, "sim")
                diag = res.diagnostics.to_dict() if getattr(res, "diagnostics", None) is not None else {}
                raw[pi][f] = (lab, diagnostic_signals([diag]))
                if lazy and open_ended and label_wrong(lab, self.gt[f], self.threshold) and self.gt[f] is not None:
                    break
        for pi, p in enumerate(passes):
            if p.partner is not None and p.partner < pi:
                continue  # blended below, from the first pass's side
            blended: dict[int, tuple[FrameLabel, float | None]] = {}
            if p.partner is not None:
                q, other = passes[p.partner], raw[p.partner]
                blended = blend_span({f: v[0] for f, v in raw[pi].items()}, p.init_frame,
                                     {f: v[0] for f, v in other.items()}, q.init_frame)
            for f, (lab, ex) in raw[pi].items():
                if f in blended:
                    lab, fbiou = blended[f]
                    oex = other[f][1]
                    ex = {**ex, **{k: v for k, v in oex.items() if k not in ex or v < ex[k]}}
                    if fbiou is not None:
                        ex["fb_iou"], ex["fb_amb"] = fbiou, pass_ambiguity(p.init_frame, q.init_frame, f)
                self.labels[f], self.extras[f] = lab, ex
            for f, (lab, ex) in (raw[p.partner].items() if p.partner is not None else ()):
                if f not in raw[pi]:  # only the second pass got here
                    self.labels[f], self.extras[f] = lab, ex

    def wrong_frames(self) -> list[int]:
        return [f for f in range(self.n) if self.wrong(f)]


def _start(r: _Review) -> int | None:
    first = next((f for f, g in enumerate(r.gt) if g is not None), None)
    if first is None:
        return None
    r.set_key(first, r.gt[first])
    return first


def first_run(make: Callable[[], Any], frame: Callable[[int], np.ndarray], gt: Sequence[Box | None], width: int, height: int
              ) -> tuple[list[FrameLabel], dict[int, dict[str, float]]]:
    """The labels and queue inputs after the first box (first frame with a target) is drawn
    and tracked forward to the end: ``track SESSION --box ...`` on a fresh session."""
    r = _Review(make, frame, gt, width, height, "forward", IOU_THRESHOLD)
    first = _start(r)
    if first is not None:
        r.retrack(first, lazy=False)
    return r.labels, r.extras


def simulate_tool_review(
    make: Callable[[], Any], frame: Callable[[int], np.ndarray], gt: Sequence[Box | None], width: int, height: int,
    *, direction: str = "forward", threshold: float = IOU_THRESHOLD,
) -> ReviewResult:
    """The tool's own workflow: the first box is drawn and tracked (``direction``); then, in
    frame order, the reviewer fixes the first wrong frame (draws the box, or marks the frame
    absent) and re-tracks from a drawn box the way ``track SESSION --from F --direction D``
    does: forward to the next keyframe, or ``both`` ways between the neighbouring keyframes,
    blended; until no frame is wrong. A both-ways re-track can spoil a frame before the
    fix; the reviewer, scanning again from the start, fixes that too."""
    r = _Review(make, frame, gt, width, height, direction, threshold)
    first = _start(r)
    corrections = fixes = 0
    if first is not None:
        r.retrack(first, lazy=True)
        while True:
            w = next((f for f in range(r.n) if r.wrong(f)), None)
            if w is None:
                break
            drew = r.fix(w, lazy=True)
            corrections += drew
            fixes += not drew
    looked = r.n if first is not None else 0  # in frame order, every frame
    return ReviewResult(f"tool-{direction}", r.n, corrections, fixes, looked, len(r.wrong_frames()), r.tracked)


def simulate_queue_review(
    make: Callable[[], Any], frame: Callable[[int], np.ndarray], gt: Sequence[Box | None], width: int, height: int,
    *, direction: str = "forward", threshold: float = IOU_THRESHOLD, max_looks: int | None = None,
) -> ReviewResult:
    """Queue-guided review: after the first box is tracked, the reviewer looks only at the
    frames the review queue offers (worst first, :func:`~.review_queue.rank`), skipping
    those already looked at and found right since they were last proposed. A wrong frame is
    fixed (box drawn and re-tracked with ``direction``, or marked absent) and the queue
    recomputed; the reviewer stops when every frame is right or the queue has nothing new."""
    from drotrack_annotate.review_queue import rank, score_frames

    r = _Review(make, frame, gt, width, height, direction, threshold)
    first = _start(r)
    corrections = fixes = looked = 0
    if first is not None:
        r.retrack(first, lazy=False)
        seen: dict[int, FrameLabel] = {}  # frame -> the label it had when found right
        while r.wrong_frames() and (max_looks is None or looked < max_looks):
            queue = rank(score_frames(r.labels, r.extras), None)
            nxt = next((it.frame for it in queue if seen.get(it.frame) != r.labels[it.frame]), None)
            if nxt is None:
                break
            looked += 1
            if not r.wrong(nxt):
                seen[nxt] = r.labels[nxt]
                continue
            drew = r.fix(nxt, lazy=False)
            corrections += drew
            fixes += not drew
    return ReviewResult(f"queue-{direction}", r.n, corrections, fixes, looked, len(r.wrong_frames()), r.tracked)
