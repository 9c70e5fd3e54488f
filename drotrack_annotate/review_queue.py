"""The review queue: frames ranked by how likely their proposal is wrong (worst first).

Pure functions over resolved labels and per-frame tracker figures, so the ranking is
testable without a session. Each signal adds to a frame's score and names itself in
``reasons`` so a reviewer sees *why* a frame is queued:

* low tracker confidence, status uncertain / lost (a lost frame where the target is still
  there is always a failure: it outranks every shown box's own signals);
* a box that looks unlike the target (``diagnostics.confidence.hist``, the colour histogram
  against the template: drift onto background keeps a tracker's motion cues but not this);
* a box too small for the target: the target's colour spills into the box's border ring
  (``diagnostics.confidence.spill``, :mod:`~drotrack_annotate.tracker.extent`; the wrong-size
  box with the right centre that no motion cue sees);
* a small target (trackers fail most on boxes of a few pixels);
* a large forward-backward LK error (``diagnostics.flow.fb_error``);
* a second tracker that disagrees (``diagnostics.hybrid.iou``: NanoTrack in ``hybrid``);
* the IoU a box would lose at its expected error in px (``diagnostics.hybrid.px_error``): a
  pixel off fails an 8 px box, not a 150 px one;
* forward and backward passes that disagree where they meet (``fb_iou`` of a ``both`` run);
* an abrupt jump of scale or centre relative to the previous frame;
* disagreement with linear interpolation between the surrounding keyframes;
* an imported (ground-truth) box that a confident tracker proposal disagrees with: imported
  labels are often wrong in exactly the frames a tracker finds hard to believe.

Keyframes (reviewed frames) never enter the queue; frames with nothing proposed neither.

Failures come in runs (a tracker that lost or drifted stays wrong until re-initialised), and
the run's first frame is the one to fix: correcting it and re-tracking repairs the rest. So
the first frame of every run of suspicious frames (lost, uncertain or scoring at least
``RUN_SCORE``) is ranked just above the run's worst frame, with the reason "failure starts"
(the hybrid can ask for a run that starts right after a drawn box to be left to its own scores,
and for its px term to stay out of the run test: ``key_start`` / ``px_in_runs``).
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
#: Appearance: weight of (1 - histogram similarity of the box to the template); named below this.
APPEARANCE_WEIGHT = 0.5
LOW_APPEARANCE = 0.5
#: Colour spill (ring over inside target likelihood; tracker/extent.py) from SPILL_LOW (a box that
#: fits: ~0.3-0.6) to SPILL_HIGH (the target's colour as dense outside as inside) adds up to
#: SPILL_WEIGHT; the edge spill (gradient energy in the ring over inside) from EDGE_LOW (a box on
#: its target: ~0.15-0.5) to EDGE_HIGH up to EDGE_WEIGHT. Tuned together on the six shared
#: sequences pooled, never per clip (angular, one forward run: AUROC 0.801 / 0.753 -> 0.913 /
#: 0.898; edge 0.3-0.4 / 0.6-1.0 / 1.5-2.0 and spill weight 0.5-1.5 all within 0.015).
SPILL_LOW = 0.6
SPILL_HIGH = 1.3
SPILL_WEIGHT = 1.0
EDGE_LOW = 0.3
EDGE_HIGH = 1.0
EDGE_WEIGHT = 2.0
UNCERTAIN_WEIGHT = 0.5
#: A lost frame's own weight: above what a shown frame's signals add up to in practice.
LOST_WEIGHT = 2.0
#: Boxes with a side (sqrt of the area) under this many px add up to SMALL_WEIGHT.
SMALL_SIDE = 24.0
SMALL_WEIGHT = 0.3
#: A second tracker (hybrid's NanoTrack) whose box overlaps less than this disagrees.
PEER_IOU = 0.5
PEER_WEIGHT = 0.8
#: ... and a box only the second tracker found (DroTrack lost): a re-detection to confirm.
PEER_ONLY_WEIGHT = 0.5
#: A box's expected error in px (``px_error``, the hybrid's: its pixel floor plus DroTrack's drift
#: between two checks) adds this times the IoU the box loses at that error on both axes
#: (:func:`shifted_iou`): the same px cost a failure on an 8 px rider and nothing on a boat.
PX_ERROR_WEIGHT = 1.0
#: A frame scoring this much (or lost / uncertain) belongs to a run of suspicious frames.
RUN_SCORE = 0.9
#: ... and the frames just before it scoring this fraction of RUN_SCORE lead into it.
LEAD_IN = 0.5


@dataclass(frozen=True, slots=True)
class QueueItem:
    """A frame to review: higher ``score`` = more likely wrong; ``reasons`` say why."""

    frame: int
    score: float
    reasons: tuple[str, ...]
    track_id: int = 0
    # The score that decides whether the frame belongs to a run of suspicious frames
    # (:func:`mark_failure_starts`); None: ``score``. Leaves out the terms that are a prior
    # for the whole clip rather than a sign of this frame (``px_in_runs``).
    run_score: float | None = None


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes (0 when either is empty)."""
    iw = min(a.x2, b.x2) - max(a.x, b.x)
    ih = min(a.y2, b.y2) - max(a.y, b.y)
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = a.area + b.area - inter
    return inter / union if union > 0 else 0.0


def shifted_iou(w: float, h: float, px: float) -> float:
    """IoU of a ``w`` x ``h`` box with itself moved ``px`` along both axes (0 for an empty box)."""
    if w <= 0 or h <= 0:
        return 0.0
    inter = max(w - px, 0.0) * max(h - px, 0.0)
    return inter / (2.0 * w * h - inter)


def _lerp(a: Box, b: Box, t: float) -> Box:
    return Box(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.w + (b.w - a.w) * t, a.h + (b.h - a.h) * t)


def find_fb_error(diag: Mapping | None) -> float | None:
    """The median forward-backward error (px) in a diagnostics dict (``flow.fb_error``)."""
    if not diag:
        return None
    flow = diag.get("flow")
    v = flow.get("fb_error") if isinstance(flow, Mapping) else diag.get("fb_error")
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _num(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def diagnostic_signals(diags: Sequence[Mapping]) -> dict[str, float]:
    """The queue's inputs from one frame's stored diagnostics (one dict per pass that reached
    it): the worst ``fb_error``, the lowest appearance ``hist``, the lowest ``peer_iou``."""
    out: dict[str, float] = {}
    for d in diags:
        fb = find_fb_error(d)
        if fb is not None:
            out["fb_error"] = max(out.get("fb_error", fb), fb)
        conf = d.get("confidence")
        hyb = d.get("hybrid")
        # hybrid output NanoTrack's box: DroTrack's appearance figure is about another box.
        other_box = isinstance(hyb, Mapping) and hyb.get("source") == "nano"
        # The hybrid may ask for its colour spill / histogram to be left out (HybridParams).
        spill = not (isinstance(hyb, Mapping) and hyb.get("queue_spill") is False)
        colour = not (isinstance(hyb, Mapping) and hyb.get("queue_hist") is False)
        # The hybrid's own colour figure, relative to its run's usual level, replaces both others.
        relative = isinstance(hyb, Mapping) and hyb.get("queue_hist_relative") is True
        h = _num(conf.get("hist")) if isinstance(conf, Mapping) and not other_box and colour and not relative else None
        if relative and colour:
            h = _num(hyb.get("appearance"))
        if h is not None:
            out["hist"] = min(out.get("hist", h), h)
        for key in ("spill", "edges") if spill else ("edges",):
            v = _num(conf.get(key)) if isinstance(conf, Mapping) and not other_box else None
            # hybrid measured them on the box it output (DroTrack's are about DroTrack's box).
            hv = _num(hyb.get(key)) if isinstance(hyb, Mapping) else None
            v = hv if hv is not None else v
            if v is not None:
                out[key] = max(out.get(key, v), v)
        pi = _num(hyb.get("iou")) if isinstance(hyb, Mapping) and hyb.get("consulted") else None
        if pi is not None:
            out["peer_iou"] = min(out.get("peer_iou", pi), pi)
        if other_box and hyb.get("drotrack_status") == "lost":
            out["peer_only"] = 1.0
        pe = _num(hyb.get("px_error")) if isinstance(hyb, Mapping) else None
        if pe is not None:
            out["px_error"] = max(out.get("px_error", pe), pe)
            if hyb.get("px_in_runs") is False:
                out["px_in_runs"] = 0.0
        if isinstance(hyb, Mapping) and hyb.get("lead_after_key") is False:
            out["key_start"] = 0.0
        rh = _num(hyb.get("ref_hist")) if isinstance(hyb, Mapping) and colour and not relative else None
        if rh is not None:  # the output box against the reviewer's first box (hybrid)
            out["hist"] = min(out.get("hist", rh), rh)
    return out


def score_frames(
    labels: Sequence[FrameLabel],
    extras: Mapping[int, Mapping[str, float]] | None = None,
    track_id: int = 0,
) -> list[QueueItem]:
    """Score every proposed, unreviewed frame of one track, each failure's first frame raised
    to lead it (:func:`mark_failure_starts`); unsorted, ``score > 0`` only. See
    :func:`signal_scores` for ``labels`` and ``extras``."""
    return mark_failure_starts(signal_scores(labels, extras, track_id), labels, extras)


def signal_scores(
    labels: Sequence[FrameLabel],
    extras: Mapping[int, Mapping[str, float]] | None = None,
    track_id: int = 0,
) -> list[QueueItem]:
    """Each frame's own signals, summed: every proposed, unreviewed frame of one track;
    unsorted, ``score > 0`` only.

    ``labels``: one resolved label per frame (index = frame). ``extras``: per frame optional
    ``fb_error`` (px), ``hist`` (appearance similarity to the template, ``<= 1``), ``peer_iou``
    (a second tracker's box against this one), ``spill`` (the target's colour in the box's
    ring over inside it: a box too small), ``edges`` (the same for gradient energy),
    ``peer_only`` (1: only the second tracker
    found a box), ``px_error`` (the box's expected error in px: the IoU it would lose there
    counts), ``fb_iou`` (forward/backward agreement of a two-way run) with ``fb_amb``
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
        prior = 0.0  # the part of the score that does not count toward a run (``run_score``)
        reasons: list[str] = []
        if lab.status is TrackStatus.LOST:
            score += LOST_WEIGHT
            reasons.append("tracker lost the target")
        elif lab.status is TrackStatus.UNCERTAIN:
            score += UNCERTAIN_WEIGHT
            reasons.append("tracker uncertain")
        if lab.confidence is not None:
            score += 1.0 - lab.confidence
            if lab.confidence < LOW_CONFIDENCE:
                reasons.append(f"low confidence {lab.confidence:.2f}")
        ex = extras.get(f, {})
        hist = ex.get("hist")
        if hist is not None and lab.box is not None:
            score += APPEARANCE_WEIGHT * (1.0 - max(0.0, min(hist, 1.0)))
            if hist < LOW_APPEARANCE:
                reasons.append(f"box looks unlike the target (appearance {hist:.2f})")
        sp = ex.get("spill")
        if sp is not None and lab.box is not None and sp > SPILL_LOW:
            s_sp = SPILL_WEIGHT * min(1.0, (sp - SPILL_LOW) / (SPILL_HIGH - SPILL_LOW))
            score += s_sp
            reasons.append(f"target colour spills past the box: too small? (spill {sp:.2f})")
        ed = ex.get("edges")
        if ed is not None and lab.box is not None and ed > EDGE_LOW:
            s_ed = EDGE_WEIGHT * min(1.0, (ed - EDGE_LOW) / (EDGE_HIGH - EDGE_LOW))
            score += s_ed
            if s_ed >= 0.15:
                reasons.append(f"edges around the box more than in it: too small or beside the target? ({ed:.2f})")
        if lab.box is not None:
            side = math.sqrt(max(lab.box.area, 0.0))
            if side < SMALL_SIDE:
                score += SMALL_WEIGHT * (SMALL_SIDE - side) / SMALL_SIDE
                if side < SMALL_SIDE / 2:
                    reasons.append(f"small target ({side:.0f} px)")
        pe = ex.get("px_error")
        if pe is not None and lab.box is not None:
            loss = 1.0 - shifted_iou(lab.box.w, lab.box.h, max(pe, 0.0))
            score += PX_ERROR_WEIGHT * loss
            if ex.get("px_in_runs") == 0.0:
                prior += PX_ERROR_WEIGHT * loss
            if loss >= 0.3:
                reasons.append(f"{pe:.1f} px off would cost this box IoU {loss:.2f}")
        piou = ex.get("peer_iou")
        if piou is not None and lab.box is not None and piou < PEER_IOU:
            score += PEER_WEIGHT * (1.0 - piou / PEER_IOU)
            reasons.append(f"NanoTrack disagrees (IoU {piou:.2f})")
        if ex.get("peer_only") and lab.box is not None:
            score += PEER_ONLY_WEIGHT
            reasons.append("only NanoTrack sees the target (DroTrack lost it)")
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
            out.append(QueueItem(f, round(score, 4), tuple(reasons), track_id, round(score - prior, 4) if prior else None))
    return out


def mark_failure_starts(items: Sequence[QueueItem], labels: Sequence[FrameLabel],
                        extras: Mapping[int, Mapping[str, float]] | None = None) -> list[QueueItem]:
    """Raise the first frame of every run of two or more suspicious frames (lost, uncertain,
    or scoring ``RUN_SCORE`` or more; keyframes end a run) just above the run's worst score, with the
    reason "failure starts" and the run's extent. A run whose first frame follows a drawn box
    and says ``key_start`` 0 (the hybrid's ``lead_after_key`` off) is not raised: the
    tracker restarted on that box a frame before, so its first frame is the run's likeliest
    right one, and its frames rank by their own scores."""
    by = {it.frame: it for it in items}
    extras = extras or {}

    def run_score(it: QueueItem) -> float:
        return it.score if it.run_score is None else it.run_score

    def suspicious(f: int) -> bool:
        lab, it = labels[f], by.get(f)
        if it is None:
            return False
        return lab.status in (TrackStatus.LOST, TrackStatus.UNCERTAIN) or run_score(it) >= RUN_SCORE

    out = dict(by)
    out_starts: set[int] = set()
    f, n = 0, len(labels)
    while f < n:
        if not suspicious(f):
            f += 1
            continue
        e = f
        while e + 1 < n and suspicious(e + 1):
            e += 1
        if e == f:  # a lone suspicious frame ranks by its own score
            f += 1
            continue
        # A tracker drifts before it doubts: the run starts where the score began to rise.
        while f > 0 and (f - 1) in by and not labels[f - 1].is_keyframe and run_score(by[f - 1]) >= RUN_SCORE * LEAD_IN and (f - 1) not in out_starts:
            f -= 1
        prev = labels[f - 1] if f > 0 else None
        if prev is not None and prev.is_keyframe and prev.box is not None and extras.get(f, {}).get("key_start") == 0.0:
            out_starts.update(range(f, e + 1))
            f = e + 1
            continue
        worst = max(by[g].score for g in range(f, e + 1))
        it = by[f]
        what = "lost" if all(labels[g].status is TrackStatus.LOST for g in range(f, e + 1)) else "suspicious"
        reason = f"failure starts: {e - f + 1} {what} frames {f}-{e}"
        out[f] = QueueItem(f, round(worst + 0.01, 4), (reason, *it.reasons), it.track_id, it.run_score)
        out_starts.update(range(f, e + 1))
        f = e + 1
    return [out[k] for k in sorted(out)]


def rank(items: Sequence[QueueItem], n: int | None = 20, min_score: float = MIN_SCORE) -> list[QueueItem]:
    """The ``n`` worst items (all when ``n`` is None), highest score first, ties by frame."""
    kept = sorted((it for it in items if it.score >= min_score), key=lambda it: (-it.score, it.track_id, it.frame))
    return kept if n is None else kept[: max(0, int(n))]


def auroc(scores: Sequence[float], positive: Sequence[bool]) -> float:
    """Area under the ROC curve of ``scores`` for ``positive`` (Mann-Whitney U, ties count
    half); NaN when either class is empty. 1 = every positive scores above every negative."""
    import numpy as np

    s = np.asarray(scores, dtype=np.float64)
    p = np.asarray(positive, dtype=bool)
    n_pos, n_neg = int(p.sum()), int((~p).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s), dtype=np.float64)
    sorted_s = s[order]
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and sorted_s[j + 1] == sorted_s[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[p].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


@dataclass(frozen=True, slots=True)
class QueueQuality:
    """How well a queue ranks the wrong frames first (see :func:`queue_quality`)."""

    auroc: float  # over frames 1..N-1 with a target
    silent_auroc: float  # the same over those of them where a box is shown
    frames: int
    failures: int
    silent_frames: int
    silent_failures: int


def frame_scores(items: Sequence[QueueItem], n: int, track_id: int | None = None) -> list[float]:
    """Each frame's highest queue score (0 where it is not queued)."""
    out = [0.0] * n
    for it in items:
        if (track_id is None or it.track_id == track_id) and 0 <= it.frame < n:
            out[it.frame] = max(out[it.frame], it.score)
    return out


def queue_quality(scores: Sequence[float], boxes: Sequence[Box | None], gt: Sequence[Box | None],
                  threshold: float = 0.5) -> QueueQuality:
    """The queue's AUROC as the project measures it (docs: shared/notes/measuring.md): a frame
    fails when it has a target and its box is missing or has IoU < ``threshold``; frames
    1..N-1 with a target count (frame 0 holds the initial box); "silent": where a box is shown."""
    if not len(scores) == len(boxes) == len(gt):
        raise ValueError(f"{len(scores)} scores, {len(boxes)} boxes, {len(gt)} ground-truth rows")
    s_all, f_all, s_sil, f_sil = [], [], [], []
    for f in range(1, len(gt)):
        g = gt[f]
        if g is None:
            continue
        b = boxes[f]
        fail = b is None or box_iou(b, g) < threshold
        s_all.append(scores[f])
        f_all.append(fail)
        if b is not None:
            s_sil.append(scores[f])
            f_sil.append(fail)
    return QueueQuality(auroc(s_all, f_all), auroc(s_sil, f_sil), len(s_all), sum(f_all), len(s_sil), sum(f_sil))
