"""``bench --workers N``: the (tracker, sequence) pairs of a bench as independent tasks.

:func:`run_pair` is one pair as :func:`drotrack_annotate.bench.bench` runs it (OPE, then the
effort simulation, on a tracker built for the pair); :func:`merge_pairs` assembles the pairs
into the :class:`~drotrack_annotate.bench.BenchResult` that ``bench`` would have returned
(statuses, means, effort sums, the interpolation baseline), so the report and the output
files are the same code. The pairs run serially or on Ray (:mod:`drotrack_annotate.parallel`).
"""

from __future__ import annotations

import atexit
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drotrack_annotate.bench import BenchResult, Run, add_interpolation, run_effort, run_ope, summarise_tracker, tell_fps
from drotrack_annotate.datasets import Sequence as DataSequence
from drotrack_annotate.effort import EffortResult
from drotrack_annotate.errors import DroTrackError
from drotrack_annotate.parallel import Task, run_tasks
from drotrack_annotate.peers import TrackerUnavailable, make_tracker


@dataclass(frozen=True)
class PairResult:
    """One tracker on one sequence. ``status``: "ok", "unavailable: ..." or "failed: ..."."""

    tracker: str
    sequence: str
    status: str
    run: Run | None = None
    effort: EffortResult | None = None


def run_pair(tracker: str, seq: DataSequence, *, nano_dir: Path | str | None = None,
             contrib_python: Path | str | None = None, effort: bool = True, valid_only: bool = False,
             progress: Callable[[int], None] | None = None) -> PairResult:
    """OPE (and the effort simulation) of ``tracker`` on ``seq``; crashes are a result.

    ``progress`` is unused: a pair is the unit the bench reports (the driver counts them)."""
    from drotrack_annotate.project import _set_threads

    _set_threads()
    key = (tracker, str(nano_dir), str(contrib_python))
    try:
        trk = _BUILT.get(key) or make_tracker(tracker, nano_dir=nano_dir, contrib_python=contrib_python)
    except TrackerUnavailable as e:
        return PairResult(tracker, seq.name, f"unavailable: {e}")
    _BUILT.pop(key, None)  # in use; put back only when it finished cleanly
    try:
        tell_fps(trk, seq)
        run = run_ope(trk, seq, valid_only=valid_only)
        eff = run_effort(trk, seq) if effort else None
    except TrackerUnavailable as e:
        trk.close()
        return PairResult(tracker, seq.name, f"failed: {seq.name}: {e}")
    except DroTrackError:
        trk.close()
        raise  # bad input (missing frame, corrupt image): the user's to fix, one line
    except Exception as e:  # noqa: BLE001 - a crashing tracker is a result, reported as such
        trk.close()  # as bench.bench does: a fresh tracker after a crash
        msg = str(e).splitlines()[0] if str(e) else ""
        return PairResult(tracker, seq.name, f"failed: {seq.name}: {type(e).__name__}: {msg}")
    except BaseException:
        trk.close()
        raise
    _BUILT[key] = trk
    return PairResult(tracker, seq.name, "ok", run, eff)


#: The trackers this process built, reused by its next pairs of the same tracker as
#: :func:`bench.bench` reuses one per tracker over the sequences (``init`` starts afresh; the
#: results are asserted equal): building one costs seconds (a CNN's weights, an OpenCV
#: worker process for the contrib trackers), a pair of a short sequence not much more.
_BUILT: dict[tuple[str, str, str], Any] = {}


def close_built() -> None:
    """Close the trackers this process keeps (end of a serial job; a Ray worker's at its exit)."""
    while _BUILT:
        _BUILT.popitem()[1].close()


atexit.register(close_built)


def merge_pairs(sequences: Sequence[DataSequence], trackers: Sequence[str], pairs: Sequence[PairResult],
                effort: bool = True) -> BenchResult:
    """The bench's result from its pairs (any order), as :func:`bench.bench` builds it."""
    names = list(dict.fromkeys(t.strip().lower() for t in trackers if t.strip()))
    res = BenchResult(trackers=names, sequences=[s.name for s in sequences])
    by = {(p.tracker, p.sequence): p for p in pairs}
    for name in names:
        got = [by[(name, s.name)] for s in sequences if (name, s.name) in by]
        unavailable = next((p.status for p in got if p.status.startswith("unavailable")), None)
        if unavailable is not None:
            res.status[name] = unavailable
            continue
        for p in got:
            if p.status == "ok":
                assert p.run is not None
                res.runs[(name, p.sequence)] = p.run
                if effort and p.effort is not None:
                    res.effort_per_seq[(name, p.sequence)] = p.effort
        failures = [p.status.removeprefix("failed: ") for p in got if p.status.startswith("failed")]
        summarise_tracker(res, name, failures, sequences, effort)
    add_interpolation(res, sequences, effort)
    return res


def bench_parallel(sequences: Sequence[DataSequence], trackers: Sequence[str], *, workers: int | None = 1,
                   ray_address: str | None = None, nano_dir: Path | str | None = None,
                   contrib_python: Path | str | None = None, effort: bool = True, valid_only: bool = False,
                   progress: Callable[[int], None] | None = None) -> BenchResult:
    """Every (tracker, sequence) pair as a task; ``progress(1)`` per finished pair."""
    names = list(dict.fromkeys(t.strip().lower() for t in trackers if t.strip()))
    kw = {"nano_dir": nano_dir, "contrib_python": contrib_python, "effort": effort, "valid_only": valid_only}
    tasks = [Task(f"{n}/{s.name}", run_pair, (n, s), kw, weight=len(s)) for n in names for s in sequences]
    pairs: list[PairResult] = []

    def on_result(t: Task, r: PairResult | None, error: str | None) -> None:
        n, s = t.args
        pairs.append(r if r is not None else PairResult(n, s.name, f"failed: {s.name}: {error}"))
        if progress is not None:
            progress(1)

    try:
        run_tasks(tasks, on_result, workers=workers, ray_address=ray_address)
    finally:
        close_built()  # the ones this process built (serial, or the driver's share)
    return merge_pairs(sequences, names, pairs, effort)
