"""One-pass evaluation (OPE) metrics as the OTB / UAV123 / DTB70 toolkits and pysot define them.

Pure numpy. Boxes are ``(N, 4)`` float64 arrays of 0-based ``x, y, w, h`` (a row of NaN means
"no box"); :func:`boxes_to_array` converts lists of :class:`~drotrack_annotate.types.Box`.

Definitions (pysot ``toolkit/utils/statistics.py`` and ``toolkit/evaluation/ope_benchmark.py``):

- IoU per frame; success ``S(tau)`` = fraction of frames with ``IoU > tau`` (strictly greater)
  for ``tau`` in ``0, 0.05, ..., 1`` (21 values); **AUC** = mean of those 21 values.
- Centre error = Euclidean distance of the box centres. pysot puts the centre at
  ``x + (w - 1) / 2`` (1-based pixel centres); we use ``x + w / 2`` -- the ``-1/2`` is the same
  for both boxes and cancels in the difference, so the errors are identical.
- Precision ``P(theta)`` = fraction of frames with centre error ``<= theta`` for
  ``theta = 0..50`` px; the score is ``P(20)``. ``P(100)`` is computed too (the DroTrack paper
  reports it).
- Normalised precision: both centres divided by the ground-truth ``(w, h)`` before the
  distance, thresholds ``0, 0.01, ..., 0.5``, score at ``0.2``.
- Several sequences: each figure is computed per sequence and averaged **unweighted** over
  sequences (pysot's ``np.mean`` over videos).

Frames whose **ground truth is absent** (NaN row, or ``w <= 0`` or ``h <= 0``):

- default (``valid_only=False``), pysot's behaviour: the frame stays in the denominator (pysot
  divides by ``n_frame = len(gt_traj)``). In the success curve it never counts (pysot sets its
  IoU to -1, and ``-1 > tau`` is false for every ``tau >= 0``). In the precision curves it counts
  as a *hit at every threshold*: pysot's ``success_error`` sets the distance of such a frame to
  -1, and ``-1 <= theta`` is true. (pysot's ``gt_center > 0`` mask also hits a *present* box whose
  centre lies at or left/above the image origin; we do not copy that accident for present boxes.)
  ``mean_iou`` counts such frames as 0, consistent with the success curve.
- ``valid_only=True``: such frames are dropped before anything is computed (the denominator
  is the number of frames with ground truth), as the LaSOT / GOT-10k protocols do.

Frames whose **prediction is absent** (tracker lost: NaN row, or zero size): IoU 0 and an
infinite centre error, so they fail every success and precision threshold (pysot gets the same
from NaN arithmetic). ``mean_center_error`` ("Dist." in the DroTrack paper) is the mean over
frames where both boxes exist -- an infinite mean would say nothing -- and ``lost_frames``
counts the rest, so a tracker cannot look good by giving up: read the two together.

fps = timed frames / their total time (the init frame, untimed, is excluded).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box

#: pysot's ``np.arange(0, 1.05, 0.05)``: 21 IoU thresholds (kept bit-identical to pysot).
SUCCESS_THRESHOLDS: np.ndarray = np.arange(0, 1.05, 0.05)
#: Centre-error thresholds in pixels, ``0..50`` (pysot ``np.arange(0, 51, 1)``).
PRECISION_THRESHOLDS: np.ndarray = np.arange(0, 51, 1).astype(np.float64)
#: Normalised centre-error thresholds, ``0..0.5`` (pysot ``np.arange(0, 51, 1) / 100``).
NORM_PRECISION_THRESHOLDS: np.ndarray = np.arange(0, 51, 1) / 100.0


def boxes_to_array(boxes: Sequence[Box | None]) -> np.ndarray:
    """``(N, 4)`` float64 ``x, y, w, h``; a NaN row where the box is ``None``."""
    out = np.full((len(boxes), 4), np.nan, dtype=np.float64)
    for i, b in enumerate(boxes):
        if b is not None:
            out[i] = (b.x, b.y, b.w, b.h)
    return out


def _as_array(a: np.ndarray | Sequence[Box | None], what: str) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        a = boxes_to_array(a)
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise InputError(f"{what}: expected an (N, 4) array of x,y,w,h, got shape {a.shape}")
    return a


def absent_mask(boxes: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: True where a row has no box (any NaN, or ``w <= 0`` or ``h <= 0``)."""
    with np.errstate(invalid="ignore"):
        return np.isnan(boxes).any(axis=1) | (boxes[:, 2] <= 0) | (boxes[:, 3] <= 0)


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N,)`` IoU of ``(N, 4)`` x,y,w,h boxes (continuous coordinates); NaN where either is absent."""
    a = _as_array(a, "boxes")
    b = _as_array(b, "boxes")
    if a.shape != b.shape:
        raise InputError(f"IoU of {len(a)} boxes against {len(b)}: the counts must match")
    absent = absent_mask(a) | absent_mask(b)
    with np.errstate(invalid="ignore"):
        iw = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
        ih = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
        inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
        union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
        out = np.clip(inter / np.where(union > 0, union, 1.0), 0.0, 1.0)
    out[absent] = np.nan
    return out


def centers(boxes: np.ndarray) -> np.ndarray:
    """``(N, 2)`` box centres ``(x + w/2, y + h/2)``."""
    return boxes[:, :2] + boxes[:, 2:] / 2.0


def center_error(a: np.ndarray, b: np.ndarray, normalise_by: np.ndarray | None = None) -> np.ndarray:
    """``(N,)`` distance between box centres; NaN where either box is absent.

    ``normalise_by``: ``(N, 2)`` sizes ``(w, h)`` dividing both centres first (pysot's
    normalised precision divides by the ground-truth size).
    """
    a = _as_array(a, "boxes")
    b = _as_array(b, "boxes")
    if a.shape != b.shape:
        raise InputError(f"centre error of {len(a)} boxes against {len(b)}: the counts must match")
    ca, cb = centers(a), centers(b)
    if normalise_by is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            ca, cb = ca / normalise_by, cb / normalise_by
    with np.errstate(invalid="ignore"):
        out = np.sqrt(((ca - cb) ** 2).sum(axis=1))
    out[absent_mask(a) | absent_mask(b)] = np.nan
    return out


@dataclass(frozen=True)
class OPEResult:
    """The OPE figures of one run on one sequence (or their unweighted mean over sequences).

    Curves are tuples of floats over :data:`SUCCESS_THRESHOLDS`, :data:`PRECISION_THRESHOLDS`
    and :data:`NORM_PRECISION_THRESHOLDS`. Fractions are in ``[0, 1]``.
    """

    auc: float  # mean of the 21-point success curve
    precision_20: float  # P(20 px)
    precision_100: float  # P(100 px), as the DroTrack paper reports
    norm_precision: float  # normalised precision at 0.2
    mean_iou: float
    mean_center_error: float  # px, over frames where both boxes exist (NaN if none)
    frames: int  # frames evaluated (the denominator)
    valid_frames: int  # of those, frames with ground truth
    lost_frames: int  # frames with ground truth but no prediction
    success_curve: tuple[float, ...]
    precision_curve: tuple[float, ...]
    norm_precision_curve: tuple[float, ...]
    fps: float | None = None  # timed frames / total time; None when untimed
    time_s: float = 0.0  # total tracking time of the timed frames
    timed_frames: int = 0
    sequences: int = 1
    # fps over the timed frames where the tracker gave a box: a tracker that declares itself
    # lost may skip most of its work on those frames, which would flatter plain fps.
    fps_tracked: float | None = None
    time_tracked_s: float = 0.0
    tracked_frames: int = 0

    def to_dict(self, curves: bool = True) -> dict:
        """JSON-ready dict (curves as lists unless ``curves=False``)."""
        d = asdict(self)
        for k in ("success_curve", "precision_curve", "norm_precision_curve"):
            if curves:
                d[k] = list(d[k])
            else:
                del d[k]
        return d


def _fps(times: np.ndarray | Sequence[float] | None, n: int) -> tuple[float | None, float, int]:
    if times is None:
        return None, 0.0, 0
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (n,):
        raise InputError(f"per-frame times: {t.shape[0] if t.ndim else 0} values for {n} frames")
    t = t[np.isfinite(t)]
    total = float(t.sum())
    if len(t) == 0 or total <= 0:
        return None, total, len(t)
    return len(t) / total, total, len(t)


def evaluate(
    pred: np.ndarray | Sequence[Box | None],
    gt: np.ndarray | Sequence[Box | None],
    *,
    valid_only: bool = False,
    times: np.ndarray | Sequence[float] | None = None,
) -> OPEResult:
    """OPE figures of one run on one sequence (see the module docstring for absent frames).

    ``pred``, ``gt``: ``(N, 4)`` x,y,w,h arrays (NaN rows allowed) or lists of ``Box | None``.
    ``times``: ``(N,)`` seconds per frame, NaN for untimed frames (e.g. the init frame).
    """
    p = _as_array(pred, "results")
    g = _as_array(gt, "ground truth")
    if len(p) != len(g):
        raise InputError(f"results have {len(p)} frames but the ground truth has {len(g)}")
    if len(g) == 0:
        raise InputError("no frames to evaluate")
    fps, time_s, timed = _fps(times, len(g))
    fps_trk, time_trk, n_trk = (None, 0.0, 0)
    if times is not None:
        t_arr = np.asarray(times, dtype=np.float64)
        fps_trk, time_trk, n_trk = _fps(np.where(absent_mask(p), np.nan, t_arr), len(g))
    gt_absent = absent_mask(g)
    if valid_only:
        keep = ~gt_absent
        p, g, gt_absent = p[keep], g[keep], gt_absent[keep]
        if len(g) == 0:
            raise InputError("no frame has ground truth: nothing to evaluate with --valid-only")
    n = len(g)
    pred_absent = absent_mask(p) & ~gt_absent

    ov = iou(p, g)
    ov[pred_absent] = 0.0
    ov_for_success = np.where(gt_absent, -1.0, ov)  # pysot: -1 never passes "> tau"
    success = np.array([(ov_for_success > t).sum() / n for t in SUCCESS_THRESHOLDS])

    def hits(err: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
        e = err.copy()
        e[pred_absent] = np.inf
        e[gt_absent] = -1.0  # pysot: a frame without ground truth passes every threshold
        return np.array([(e <= t).sum() / n for t in thresholds])

    ce = center_error(p, g)
    precision = hits(ce, PRECISION_THRESHOLDS)
    p100 = float(hits(ce, np.array([100.0]))[0])
    nce = center_error(p, g, normalise_by=g[:, 2:4])
    norm_precision = hits(nce, NORM_PRECISION_THRESHOLDS)

    both = ~gt_absent & ~pred_absent
    return OPEResult(
        auc=float(success.mean()),
        precision_20=float(precision[20]),
        precision_100=p100,
        norm_precision=float(norm_precision[20]),
        mean_iou=float(np.where(gt_absent, 0.0, ov).mean()),
        mean_center_error=float(ce[both].mean()) if both.any() else float("nan"),
        frames=n,
        valid_frames=int((~gt_absent).sum()),
        lost_frames=int(pred_absent.sum()),
        success_curve=tuple(float(v) for v in success),
        precision_curve=tuple(float(v) for v in precision),
        norm_precision_curve=tuple(float(v) for v in norm_precision),
        fps=fps,
        time_s=time_s,
        timed_frames=timed,
        fps_tracked=fps_trk,
        time_tracked_s=time_trk,
        tracked_frames=n_trk,
    )


def mean_over_sequences(results: Sequence[OPEResult]) -> OPEResult:
    """Unweighted mean over sequences of every figure and curve (pysot's convention).

    Counts (frames, lost frames, time) are summed; fps is total timed frames / total time,
    i.e. the speed over the whole benchmark. ``mean_center_error`` averages the sequences that
    have one.
    """
    if not results:
        raise InputError("no sequence results to average")

    def mean(attr: str) -> float:
        return float(np.mean([getattr(r, attr) for r in results]))

    def curve(attr: str) -> tuple[float, ...]:
        return tuple(float(v) for v in np.mean([getattr(r, attr) for r in results], axis=0))

    dists = [r.mean_center_error for r in results if np.isfinite(r.mean_center_error)]
    time_s = float(sum(r.time_s for r in results))
    timed = int(sum(r.timed_frames for r in results))
    time_trk = float(sum(r.time_tracked_s for r in results))
    n_trk = int(sum(r.tracked_frames for r in results))
    return OPEResult(
        auc=mean("auc"),
        precision_20=mean("precision_20"),
        precision_100=mean("precision_100"),
        norm_precision=mean("norm_precision"),
        mean_iou=mean("mean_iou"),
        mean_center_error=float(np.mean(dists)) if dists else float("nan"),
        frames=int(sum(r.frames for r in results)),
        valid_frames=int(sum(r.valid_frames for r in results)),
        lost_frames=int(sum(r.lost_frames for r in results)),
        success_curve=curve("success_curve"),
        precision_curve=curve("precision_curve"),
        norm_precision_curve=curve("norm_precision_curve"),
        fps=(timed / time_s) if timed and time_s > 0 else None,
        time_s=time_s,
        timed_frames=timed,
        sequences=int(sum(r.sequences for r in results)),
        fps_tracked=(n_trk / time_trk) if n_trk and time_trk > 0 else None,
        time_tracked_s=time_trk,
        tracked_frames=n_trk,
    )
