"""The benchmark harness: trackers x sequences, OPE figures, labelling effort, tables, plots.

The harness owns the frame loop and the timing (pytracking's split): a tracker only sees
frames. OPE = initialise on frame 1's ground truth and never again; the init frame's box is
the ground truth and it is not timed. fps counts the tracker's own calls, not frame decoding.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drotrack_annotate.boxio import write_boxes
from drotrack_annotate.datasets import Sequence as DataSequence
from drotrack_annotate.effort import (
    EffortResult,
    ReviewResult,
    simulate_corrections,
    simulate_interpolation,
    simulate_queue_review,
    simulate_tool_review,
    sum_efforts,
)
from drotrack_annotate.errors import DroTrackError
from drotrack_annotate.fileio import atomic_write_bytes, atomic_write_text
from drotrack_annotate.metrics import PRECISION_THRESHOLDS, SUCCESS_THRESHOLDS, OPEResult, evaluate, mean_over_sequences
from drotrack_annotate.peers import Tracker, TrackerUnavailable, make_tracker
from drotrack_annotate.review_queue import QueueQuality
from drotrack_annotate.types import Box

SPEED_REFERENCES = ("mosse", "kcf", "csrt")


@dataclass(frozen=True)
class Run:
    """One tracker on one sequence (OPE)."""

    tracker: str
    sequence: str
    boxes: tuple[Box | None, ...]
    times: tuple[float, ...]  # seconds per frame, NaN on the init frame
    confidences: tuple[float | None, ...]
    ope: OPEResult
    init_time: float
    errors: int = 0  # tracker exceptions turned into lost frames
    stage_ms: dict[str, float] = field(default_factory=dict)  # DroTrack: mean ms per stage


@dataclass
class BenchResult:
    """Everything a bench produced; ``status[tracker]`` is "ok" or why it has no figures."""

    trackers: list[str]
    sequences: list[str]
    status: dict[str, str] = field(default_factory=dict)
    runs: dict[tuple[str, str], Run] = field(default_factory=dict)
    mean: dict[str, OPEResult] = field(default_factory=dict)
    effort: dict[str, EffortResult] = field(default_factory=dict)  # summed over sequences
    effort_per_seq: dict[tuple[str, str], EffortResult] = field(default_factory=dict)

    def ok(self) -> list[str]:
        return [t for t in self.trackers if self.status.get(t) == "ok"]


def run_ope(tracker: Tracker, seq: DataSequence, *, valid_only: bool = False) -> Run:
    """Run one tracker over one sequence from frame 1's ground truth (no re-init)."""
    boxes: list[Box | None] = []
    times: list[float] = []
    confs: list[float | None] = []
    stages: dict[str, list[float]] = {}
    init_time = 0.0
    for i, frame in seq.iter_frames():
        if i == 0:
            tracker.init(frame, seq.first_box())
            init_time = tracker.last_time
            boxes.append(seq.first_box())
            times.append(float("nan"))
            confs.append(None)
            continue
        boxes.append(tracker.update(frame))
        times.append(tracker.last_time)
        confs.append(tracker.last_confidence)
        # DroTrack reports ms per stage in its diagnostics; other trackers have none.
        res = getattr(tracker, "last_result", None)
        timing = getattr(getattr(res, "diagnostics", None), "timing", None)
        if timing is not None and dataclasses.is_dataclass(timing):
            for k, v in dataclasses.asdict(timing).items():
                stages.setdefault(k, []).append(float(v))
    ope = evaluate(boxes, list(seq.gt), valid_only=valid_only, times=times)
    return Run(
        tracker=tracker.name, sequence=seq.name, boxes=tuple(boxes), times=tuple(times), confidences=tuple(confs),
        ope=ope, init_time=init_time, errors=len(getattr(tracker, "errors", [])),
        stage_ms={k: float(np.mean(v)) for k, v in stages.items()},
    )


def run_effort(tracker: Tracker, seq: DataSequence) -> EffortResult:
    """The correction workflow of one tracker on one sequence."""
    return simulate_corrections(
        tracker.name, tracker.init, tracker.update, seq.iter_frames(), list(seq.gt),
        confidence=lambda: tracker.last_confidence,
    )


def tell_fps(tracker: Tracker, seq: DataSequence) -> None:
    """The sequence's frame rate, where its layout knows it, to a tracker that uses one (the
    tool's engines: ``set_fps``); the peers have none."""
    set_fps = getattr(tracker, "set_fps", None)
    if set_fps is not None:
        set_fps(seq.fps)


def bench(
    sequences: Sequence[DataSequence],
    trackers: Sequence[str],
    *,
    nano_dir: Path | str | None = None,
    contrib_python: Path | str | None = None,
    effort: bool = True,
    valid_only: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
    make: Callable[[str], Tracker] | None = None,
) -> BenchResult:
    """Every tracker on every sequence; unavailable / crashing trackers are reported, not zeroed.

    ``progress(done, total, label)`` after each tracker x sequence (x2 with ``effort``).
    ``make`` overrides tracker construction (tests).
    """
    names = list(dict.fromkeys(t.strip().lower() for t in trackers if t.strip()))
    res = BenchResult(trackers=names, sequences=[s.name for s in sequences])
    build = make or (lambda n: make_tracker(n, nano_dir=nano_dir, contrib_python=contrib_python))
    total = len(names) * len(sequences) * (2 if effort else 1)
    done = 0
    for name in names:
        try:
            tracker = build(name)
        except TrackerUnavailable as e:
            res.status[name] = f"unavailable: {e}"
            done += len(sequences) * (2 if effort else 1)
            if progress:
                progress(done, total, name)
            continue
        failures: list[str] = []
        for seq in sequences:
            failure = None
            try:
                tell_fps(tracker, seq)
                res.runs[(name, seq.name)] = run_ope(tracker, seq, valid_only=valid_only)
                if progress:
                    progress(done + 1, total, f"{name} {seq.name}")
                if effort:
                    res.effort_per_seq[(name, seq.name)] = run_effort(tracker, seq)
            except TrackerUnavailable as e:
                failure = f"{seq.name}: {e}"
            except DroTrackError:
                raise  # bad input (missing frame, corrupt image): the user's to fix, one line
            except Exception as e:  # noqa: BLE001 - a crashing tracker is a result, reported as such
                failure = f"{seq.name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            if failure is not None:
                failures.append(failure)
                # no half result for this sequence; a fresh tracker for the next one
                res.runs.pop((name, seq.name), None)
                res.effort_per_seq.pop((name, seq.name), None)
                tracker.close()
                tracker = build(name)
            done += 2 if effort else 1
            if progress:
                progress(done, total, f"{name} {seq.name}")
        tracker.close()
        summarise_tracker(res, name, failures, sequences, effort)
    add_interpolation(res, sequences, effort)
    return res


def summarise_tracker(res: BenchResult, name: str, failures: Sequence[str], sequences: Sequence[DataSequence],
                      effort: bool) -> None:
    """``name``'s status, mean OPE and pooled effort over ``sequences``, from its per-sequence
    results in ``res`` (serial and parallel benches alike)."""
    if failures:
        res.status[name] = "failed: " + "; ".join(failures)
        return
    res.status[name] = "ok"
    res.mean[name] = mean_over_sequences([res.runs[(name, s.name)].ope for s in sequences])
    if effort:
        res.effort[name] = sum_efforts([res.effort_per_seq[(name, s.name)] for s in sequences])


def add_interpolation(res: BenchResult, sequences: Sequence[DataSequence], effort: bool) -> None:
    """The CVAT-style keyframes + interpolation baseline's effort, per sequence and pooled."""
    if effort and sequences:
        interp = [simulate_interpolation(list(s.gt)) for s in sequences]
        for s, r in zip(sequences, interp):
            res.effort_per_seq[("interpolation", s.name)] = r
        res.effort["interpolation"] = sum_efforts(interp)


# -- reporting -----------------------------------------------------------------------------

def _f(v: float | None, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, fmt)


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def format_ope_table(res: BenchResult) -> str:
    """The paper's table (P@100, P@20, Dist., IoU) + AUC, normalised precision, fps and speed
    ratios to MOSSE / KCF / CSRT when those ran; mean over sequences. ``fps(trk)`` counts only
    frames where the tracker gave a box (DroTrack does little work once it says it is lost)."""
    refs = [r for r in SPEED_REFERENCES if r in res.mean and res.mean[r].fps]
    header = ["tracker", "P@100", "P@20", "Dist.", "IoU", "AUC", "NormP", "lost", "fps", "fps(trk)", *(f"fps/{r.upper()}" for r in refs)]
    rows = []
    notes = []
    for t in res.trackers:
        m = res.mean.get(t)
        if m is None:
            status = res.status.get(t, "not run")
            rows.append([t, status.split(":")[0], *["-"] * (len(header) - 2)])
            notes.append(f"  {t}: {status}")
            continue
        ratios = [_f(m.fps / res.mean[r].fps if m.fps else None, ".2f") for r in refs]
        rows.append([
            t, _f(m.precision_100, ".3f"), _f(m.precision_20, ".3f"), _f(m.mean_center_error, ".1f"),
            _f(m.mean_iou, ".3f"), _f(m.auc, ".3f"), _f(m.norm_precision, ".3f"), str(m.lost_frames),
            _f(m.fps, ".1f"), _f(m.fps_tracked, ".1f"), *ratios,
        ])
    return "\n".join([_table(header, rows), *notes])


def format_per_sequence(res: BenchResult) -> str:
    """AUC / P@20 / fps of each tracker on each sequence."""
    header = ["tracker", *res.sequences]
    rows = []
    for t in res.trackers:
        if not any((t, s) in res.runs for s in res.sequences):
            continue
        cells = [t]
        for s in res.sequences:
            r = res.runs.get((t, s))
            if r is None:
                cells.append("failed")
                continue
            o = r.ope
            cells.append(f"{o.auc:.3f}/{o.precision_20:.3f}/{_f(o.fps, '.0f')}")
        rows.append(cells)
    return "AUC/P@20/fps per sequence\n" + _table(header, rows)


def format_effort_table(res: BenchResult) -> str:
    """Reviewer effort per workflow, summed over the sequences."""
    header = ["workflow", "frames", "boxes drawn", "corr/100fr", "state fixes", "label IoU", "fail@low10%conf"]
    rows = []
    for t in [*res.trackers, "interpolation"]:
        e = res.effort.get(t)
        if e is None:
            if t != "interpolation":
                rows.append([t, res.status.get(t, "not run").split(":")[0], *["-"] * 5])
            continue
        rows.append([
            "keyframes+interp" if t == "interpolation" else t, str(e.frames), str(e.drawn),
            _f(e.corrections_per_100, ".2f"), str(e.state_fixes), _f(e.mean_iou, ".3f"),
            "n/a" if e.failure_recall is None else f"{e.failure_recall:.2f} ({e.failures} fails)",
        ])
    return _table(header, rows)


def format_stage_timing(res: BenchResult) -> str:
    """Mean milliseconds per DroTrack stage per frame, over all its frames."""
    rows = []
    stages: list[str] = []
    for t in res.ok():
        runs = [res.runs[(t, s)] for s in res.sequences]
        if not any(r.stage_ms for r in runs):
            continue
        keys = list(runs[0].stage_ms)
        stages = stages or keys
        n = np.array([r.ope.timed_frames for r in runs], dtype=float)
        mean = {k: float(np.average([r.stage_ms.get(k, 0.0) for r in runs], weights=n)) if n.sum() else 0.0 for k in keys}
        rows.append([t, *(f"{mean.get(k, 0.0):.2f}" for k in stages)])
    if not rows:
        return ""
    return "DroTrack per-stage time (ms/frame, mean)\n" + _table(["tracker", *stages], rows)


def format_report(res: BenchResult) -> str:
    parts = [f"OPE, mean over {len(res.sequences)} sequence(s): {', '.join(res.sequences)}", format_ope_table(res)]
    if len(res.sequences) > 1 and res.runs:
        parts += ["", format_per_sequence(res)]
    if res.effort:
        parts += ["", "Labelling effort (reviewer corrects at IoU < 0.5; fail@low10%conf: share of failure frames "
                  "among the 10% lowest-confidence frames, chance = 0.10)", format_effort_table(res)]
    st = format_stage_timing(res)
    if st:
        parts += ["", st]
    return "\n".join(parts)


def _plot(res: BenchResult, which: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=110)
    items = []
    for t in res.ok():
        m = res.mean[t]
        if which == "success":
            items.append((m.auc, t, SUCCESS_THRESHOLDS, m.success_curve))
        else:
            items.append((m.precision_20, t, PRECISION_THRESHOLDS, m.precision_curve))
    # up to 20 distinct colours; DroTrack variants solid, peers dashed, so 20 curves stay readable
    colours = plt.get_cmap("tab20").colors
    for k, (score, t, x, y) in enumerate(sorted(items, key=lambda it: -it[0])):
        ax.plot(x, y, label=f"{t} [{score:.3f}]", linewidth=1.5, color=colours[k % len(colours)],
                linestyle="-" if t.startswith("drotrack") else "--")
    if which == "success":
        ax.set(xlabel="Overlap threshold", ylabel="Success rate", title="Success plots of OPE", xlim=(0, 1), ylim=(0, 1.02))
    else:
        ax.axvline(20, color="0.7", linestyle=":", linewidth=1)
        ax.set(xlabel="Location error threshold (px)", ylabel="Precision", title="Precision plots of OPE", xlim=(0, 50), ylim=(0, 1.02))
    ax.grid(alpha=0.3)
    if items:
        ax.legend(fontsize=7, loc="lower right" if which == "precision" else "upper right")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _no_nan(obj: object) -> object:
    """NaN / inf -> None, so results.json is strict JSON any parser reads."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_no_nan(v) for v in obj]
    return obj


CSV_FIELDS = ["tracker", "sequence", "status", "frames", "valid_frames", "lost_frames", "auc", "precision_20",
              "precision_100", "norm_precision", "mean_iou", "mean_center_error", "fps", "fps_tracked"]


def write_outputs(res: BenchResult, outdir: Path) -> list[Path]:
    """success.png, precision.png, results.csv, results.json, report.txt and each run's boxes
    (``results/<tracker>/<sequence>.txt``, 1-based, readable by ``eval``). Returns the paths."""
    outdir.mkdir(parents=True, exist_ok=True)
    written = [outdir / "success.png", outdir / "precision.png"]
    _plot(res, "success", written[0])
    _plot(res, "precision", written[1])

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS)
    w.writeheader()
    for t in res.trackers:
        if res.status.get(t) != "ok":
            w.writerow({"tracker": t, "sequence": "*", "status": res.status.get(t, "not run")})
        for s in [*res.sequences, "mean"]:
            o = res.mean.get(t) if s == "mean" else getattr(res.runs.get((t, s)), "ope", None)
            if o is None:
                continue
            d = o.to_dict(curves=False)
            w.writerow({"tracker": t, "sequence": s, "status": "ok", **{k: d[k] for k in CSV_FIELDS[3:]}})
    atomic_write_text(outdir / "results.csv", buf.getvalue())
    written.append(outdir / "results.csv")

    doc = {
        "sequences": res.sequences,
        "status": res.status,
        "mean": {t: m.to_dict() for t, m in res.mean.items()},
        "per_sequence": {f"{t}/{s}": r.ope.to_dict() | {"init_time": r.init_time, "errors": r.errors, "stage_ms": r.stage_ms}
                         for (t, s), r in res.runs.items()},
        "effort": {t: e.to_dict() for t, e in res.effort.items()},
        "effort_per_sequence": {f"{t}/{s}": e.to_dict() for (t, s), e in res.effort_per_seq.items()},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_text(outdir / "results.json", json.dumps(_no_nan(doc), indent=1))
    written.append(outdir / "results.json")
    atomic_write_text(outdir / "report.txt", format_report(res) + "\n")
    written.append(outdir / "report.txt")
    for (t, s), r in res.runs.items():
        p = outdir / "results" / t / f"{s}.txt"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_boxes(p, r.boxes)
        written.append(p)
    return written


# -- the reviewer's view: the tool's own workflow, queue-guided review, queue AUROC ---------

class FrameCache:
    """A sequence's frames decoded once (several trackers and random access share them):
    what :func:`run_ope`, :func:`run_effort` and the review simulations read."""

    def __init__(self, seq: DataSequence) -> None:
        self.name = seq.name
        self.gt = seq.gt
        self.fps = seq.fps  # told to the tool's engines (``tell_fps``), as for the sequence itself
        self._seq = seq
        self.frames = [f for _i, f in seq.iter_frames()]
        self.height, self.width = self.frames[0].shape[:2]

    def __len__(self) -> int:
        return len(self.frames)

    def first_box(self) -> Box:
        return self._seq.first_box()

    def iter_frames(self):  # type: ignore[no-untyped-def]
        return enumerate(self.frames)

    def frame(self, i: int) -> np.ndarray:
        return self.frames[i]


@dataclass(frozen=True)
class EngineReview:
    """One engine on one sequence as a reviewer meets it."""

    tool_forward: ReviewResult
    tool_both: ReviewResult
    queue: ReviewResult
    queue_quality: QueueQuality
    queue_scores: tuple[float, ...]  # each frame's queue score after the first run
    boxes: tuple[Box | None, ...]  # the first run's boxes


def pooled_queue_quality(parts: Sequence[tuple[Sequence[float], Sequence[Box | None], Sequence[Box | None]]]) -> QueueQuality:
    """:func:`~drotrack_annotate.review_queue.queue_quality` over several sequences' frames
    together (``(scores, boxes, gt)`` each; every sequence's frame 0 left out)."""
    from drotrack_annotate.review_queue import queue_quality

    acc: tuple[list, list, list] = ([0.0], [None], [None])  # a stand-in frame 0
    for part in parts:
        for a, v in zip(acc, part):
            a.extend(v[1:])
    return queue_quality(*acc)


def queue_quality_of_first_run(make: Callable[[], object], seq: FrameCache) -> tuple[QueueQuality, list[float], list[Box | None]]:
    """The queue's AUROC after one forward run from frame 0's box (``track S --box GT0``,
    then ``queue S``; see :func:`~drotrack_annotate.review_queue.queue_quality`), with the
    frame scores and boxes behind it."""
    from drotrack_annotate.effort import first_run
    from drotrack_annotate.review_queue import frame_scores, queue_quality, rank, score_frames

    labels, extras = first_run(make, seq.frame, list(seq.gt), seq.width, seq.height)
    scores = frame_scores(rank(score_frames(labels, extras), None), len(seq))
    boxes = [lab.box for lab in labels]
    return queue_quality(scores, boxes, list(seq.gt)), scores, boxes


def review_engine(make: Callable[[], object], seq: FrameCache) -> EngineReview:
    """The tool workflow (forward and both ways), queue-guided review and the queue's AUROC."""
    args = (make, seq.frame, list(seq.gt), seq.width, seq.height)
    q, scores, boxes = queue_quality_of_first_run(make, seq)
    return EngineReview(
        simulate_tool_review(*args, direction="forward"),
        simulate_tool_review(*args, direction="both"),
        # Both ways: a fix in the middle of a drift also repairs the frames before it (with
        # forward-only re-tracks the reviewer walks the drift back one box at a time).
        simulate_queue_review(*args, direction="both"),
        q, tuple(scores), tuple(boxes),
    )
