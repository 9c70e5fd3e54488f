"""Scaling of project jobs: ``track PROJECT`` and ``bench`` with 1 vs N workers.

On the six real sequences of ``../shared/data`` (1,564 frames of 1280x720 JPEG), in one run:

* ``ingest --project``: serial, then N workers (embedded Ray);
* ``track PROJECT`` (pre-labelling from the imported first boxes): serial in-process, then N
  workers, each on its own copy of the ingested project;
* ``bench``: the existing serial ``bench.bench`` (one tracker object per tracker, reused over
  the sequences), the pair tasks mapped serially, then N workers.

``--repeat R`` alternates serial and parallel R times (the load of a shared machine drifts
within minutes). Each row gives the wall time of the job (what the user waits for, Ray's start included), the
part spent starting Ray, frames per second and the speed-up over the serial row. The
parallel results are checked equal to the serial ones (proposals / boxes), so a faster wrong
answer cannot pass. The machine is shared: the table header prints the load average; compare
ratios from one run only.

Usage (from the repository root):
    .venv/bin/python benchmarks/bench_project.py [--workers 2] [--trackers drotrack-full,drotrack-angular]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import project as prj  # noqa: E402
from drotrack_annotate.bench import bench  # noqa: E402
from drotrack_annotate.bench_parallel import bench_parallel  # noqa: E402
from drotrack_annotate.datasets import load_dataset  # noqa: E402
from drotrack_annotate.parallel import JobStats, Task, run_tasks  # noqa: E402


def _proposals(project: Path) -> dict[str, list]:
    from drotrack_annotate.session import Session

    out = {}
    for e in prj.read_manifest(project).sessions:
        with Session.open(prj.session_path(project, e.name), read_only=True, autosave_s=None) as s:
            out[e.name] = [(f, None if p.box is None else p.box.as_tuple(), p.confidence)
                           for t in s.tracks() for f in range(len(s)) if (p := s.proposal(t.track_id, f)) is not None]
    return out


def _timed(fn, *args, progress=None, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
    """The task, and the CPU seconds its process spent on it (threads included): on a shared
    machine the wall time says how much CPU the scheduler gave, the CPU time what the work costs.
    (Defined in __main__, so Ray ships it to the workers by value.)"""
    import resource

    r0 = resource.getrusage(resource.RUSAGE_SELF)
    out = fn(*args, progress=progress, **kw)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return out, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _job(tasks: list, workers: int) -> tuple[float, JobStats, list, float]:
    """Run the tasks; returns wall s, the job's stats, the results and the tasks' CPU s."""
    results: list = []
    timed = [Task(t.key, _timed, (t.fn, *t.args), t.kwargs, t.weight) for t in tasks]
    t0 = time.perf_counter()
    stats = run_tasks(timed, lambda t, r, e: results.append((t.key, r, e)), workers=workers)
    wall = time.perf_counter() - t0
    bad = [(k, e or r[0].error) for k, r, e in results if e or not r[0].ok]
    if bad:
        raise SystemExit(f"job failed: {bad}")
    return wall, stats, [r[0] for _, r, _ in results], sum(r[1] for _, r, _ in results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--trackers", default="drotrack-full,drotrack-angular")
    ap.add_argument("--no-effort", action="store_true", help="bench: OPE only")
    ap.add_argument("--jobs", default="ingest,track,bench", help="which jobs to measure")
    ap.add_argument("--repeat", type=int, default=1,
                    help="serial and parallel alternated this many times (a shared machine's load drifts)")
    args = ap.parse_args()
    n = args.workers
    jobs = set(args.jobs.split(","))
    rows: list[tuple[str, str, float, float, float | None, float, float]] = []  # job, mode, wall, start, cpu, units, base
    tmp = Path(tempfile.mkdtemp(prefix="bench_project-"))
    mode = lambda w, what="": ("serial" if w == 1 else f"{w} workers") if not what else (  # noqa: E731
        f"{what}, serial" if w == 1 else f"{what}, {w} workers")
    try:
        clips = prj.discover(args.data)
        frames = sum(c.frames_hint or 0 for c in clips)
        trackers = [t for t in args.trackers.split(",") if t]
        base = tmp / "base"
        m = prj.new_project(base, args.data, clips, False)
        prj.write_manifest(base, m)
        _job(prj.ingest_tasks(base, clips, m), 1)
        m = prj.Manifest(m.name, m.source, m.created,
                         tuple(replace(e, status=prj.INGESTED) for e in m.sessions))
        prj.write_manifest(base, m)
        seqs = load_dataset(args.data)
        nano = REPO.parent / "shared" / "models" / "nanotrackv2"
        kw = {"nano_dir": nano if nano.is_dir() else None, "effort": not args.no_effort}
        ref = None
        for rep in range(args.repeat):
            if "ingest" in jobs:
                walls = {}
                for w in (1, n):
                    p = tmp / f"ingest{rep}-{w}"
                    m2 = prj.new_project(p, args.data, clips, False)
                    prj.write_manifest(p, m2)
                    walls[w], st, _, cpu = _job(prj.ingest_tasks(p, clips, m2), w)
                    rows.append(("ingest", mode(w), walls[w], st.start_s, cpu, frames, walls[1]))
                    shutil.rmtree(p)
            if "track" in jobs:
                got, walls = {}, {}
                for w in (1, n):
                    p = tmp / f"track{rep}-{w}"
                    shutil.copytree(base, p)
                    walls[w], st, _, cpu = _job(prj.track_tasks(p, prj.read_manifest(p), preset=args.preset), w)
                    rows.append((f"track ({args.preset})", mode(w), walls[w], st.start_s, cpu, frames, walls[1]))
                    got[w] = _proposals(p)
                    shutil.rmtree(p)
                assert got[1] == got[n], "parallel track differs from the serial one"
            if "bench" in jobs:
                bench_frames = frames * len(trackers)
                t0 = time.perf_counter()
                ref = bench(seqs, trackers, **kw)
                b0 = time.perf_counter() - t0
                rows.append(("bench", "bench.bench (serial)", b0, 0.0, None, bench_frames, b0))
                for w in (1, n) if rep == 0 else (n,):
                    t0 = time.perf_counter()
                    res = bench_parallel(seqs, trackers, workers=w, **kw)
                    wall = time.perf_counter() - t0
                    rows.append(("bench", mode(w, "pairs"), wall, 0.0, None, bench_frames, b0))
                    for key, r in ref.runs.items():
                        assert res.runs[key].boxes == r.boxes, f"bench pair {key} differs from the serial bench"
                    assert {k: v.to_dict() for k, v in res.effort.items()} == {k: v.to_dict() for k, v in ref.effort.items()}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load = os.getloadavg()
    print(f"Project jobs on {len(clips)} sequences, {frames} frames ({args.data}); {os.cpu_count()} cores, "
          f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end")
    print(f"bench trackers: {', '.join(trackers)}{'' if not args.no_effort else ' (OPE only)'}; "
          "bench fps = tracker-frames (OPE) per second of wall time")
    print()
    print("| job | mode | wall s | of which Ray start s | task CPU s | frames/s (wall) | frames per CPU s | speed-up (wall) |")
    print("|---|---|---|---|---|---|---|---|")
    for job, mode, wall, start, cpu, units, b in rows:
        per_cpu = f"{units / cpu:.1f}" if cpu else "n/a"
        cpu_s = f"{cpu:.1f}" if cpu is not None else "n/a"
        print(f"| {job} | {mode} | {wall:.1f} | {start:.1f} | {cpu_s} | {units / wall:.1f} | {per_cpu} | {b / wall:.2f}x |")


if __name__ == "__main__":
    main()
