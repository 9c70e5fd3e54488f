"""Scaling of project jobs: ``track PROJECT`` and ``bench`` with 1 vs N workers.

On the six real sequences of ``../shared/data`` (1,564 frames of 1280x720 JPEG), in one run:

* ``ingest --project``: serial, then N workers (embedded Ray);
* ``track PROJECT`` (pre-labelling from the imported first boxes): serial in-process, then N
  workers, each on its own copy of the ingested project;
* ``bench``: the existing serial ``bench.bench`` (one tracker object per tracker, reused over
  the sequences), the pair tasks mapped serially, then N workers.

Each row gives the wall time of the job (what the user waits for, Ray's start included), the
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
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import project as prj  # noqa: E402
from drotrack_annotate.bench import bench  # noqa: E402
from drotrack_annotate.bench_parallel import bench_parallel  # noqa: E402
from drotrack_annotate.datasets import load_dataset  # noqa: E402
from drotrack_annotate.parallel import JobStats, run_tasks  # noqa: E402


def _proposals(project: Path) -> dict[str, list]:
    from drotrack_annotate.session import Session

    out = {}
    for e in prj.read_manifest(project).sessions:
        with Session.open(prj.session_path(project, e.name), read_only=True, autosave_s=None) as s:
            out[e.name] = [(f, None if p.box is None else p.box.as_tuple(), p.confidence)
                           for t in s.tracks() for f in range(len(s)) if (p := s.proposal(t.track_id, f)) is not None]
    return out


def _job(tasks: list, workers: int) -> tuple[float, JobStats, list]:
    results: list = []
    t0 = time.perf_counter()
    stats = run_tasks(tasks, lambda t, r, e: results.append((t.key, r, e)), workers=workers)
    wall = time.perf_counter() - t0
    bad = [(k, e or r.error) for k, r, e in results if e or not r.ok]
    if bad:
        raise SystemExit(f"job failed: {bad}")
    return wall, stats, results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--trackers", default="drotrack-full,drotrack-angular")
    ap.add_argument("--no-effort", action="store_true", help="bench: OPE only")
    args = ap.parse_args()
    n = args.workers
    rows: list[tuple[str, str, float, float, float, float]] = []  # job, mode, wall, ray start, units, base
    tmp = Path(tempfile.mkdtemp(prefix="bench_project-"))
    try:
        clips = prj.discover(args.data)
        frames = sum(c.frames_hint or 0 for c in clips)
        # ingest
        walls = {}
        for w in (1, n):
            p = tmp / f"ingest{w}"
            m = prj.new_project(p, args.data, clips, False)
            prj.write_manifest(p, m)
            walls[w], st, _ = _job(prj.ingest_tasks(p, clips, m), w)
            rows.append(("ingest", "serial" if w == 1 else f"{w} workers", walls[w], st.start_s, frames, walls[1]))
        base = tmp / "ingest1"
        m = prj.read_manifest(base)
        m = prj.Manifest(m.name, m.source, m.created, tuple(prj.Entry(e.name, e.source, e.layout, e.frames, e.gt, prj.INGESTED)
                                                             for e in m.sessions))
        prj.write_manifest(base, m)
        # track
        got = {}
        for w in (1, n):
            p = tmp / f"track{w}"
            shutil.copytree(base, p)
            wall, st, _ = _job(prj.track_tasks(p, prj.read_manifest(p), preset=args.preset), w)
            walls[f"t{w}"] = wall
            rows.append((f"track ({args.preset})", "serial" if w == 1 else f"{w} workers", wall, st.start_s, frames, walls["t1"]))
            got[w] = _proposals(p)
        assert got[1] == got[n], "parallel track differs from the serial one"
        # bench
        seqs = load_dataset(args.data)
        trackers = [t for t in args.trackers.split(",") if t]
        nano = REPO.parent / "shared" / "models" / "nanotrackv2"
        kw = {"nano_dir": nano if nano.is_dir() else None, "effort": not args.no_effort}
        t0 = time.perf_counter()
        ref = bench(seqs, trackers, **kw)
        b0 = time.perf_counter() - t0
        bench_frames = frames * len(trackers)
        rows.append(("bench", "bench.bench (serial)", b0, 0.0, bench_frames, b0))
        for w in (1, n):
            t0 = time.perf_counter()
            res = bench_parallel(seqs, trackers, workers=w, **kw)
            wall = time.perf_counter() - t0
            rows.append(("bench", "pairs, serial" if w == 1 else f"pairs, {w} workers", wall, 0.0, bench_frames, b0))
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
    print(f"| job | mode | wall s | of which Ray start s | frames/s | speed-up |")
    print("|---|---|---|---|---|---|")
    for job, mode, wall, start, units, b in rows:
        print(f"| {job} | {mode} | {wall:.1f} | {start:.1f} | {units / wall:.1f} | {b / wall:.2f}x |")


if __name__ == "__main__":
    main()
