"""Save and ``info`` cost against the number of past re-tracks (issue 13, item 11).

A 5,000-frame session is re-tracked N times over every frame (N = 0, 10, 40 by default). Each
re-track is what ``Session.retrack`` stores: a real run file (``RunWriter``: one proposal and
one diagnostics record per frame) and one ``retrack`` edit replacing every proposal. The
tracker itself is not run (it costs the same whatever the history; this measures the
session's own bookkeeping). Then, per N:

* **save**: one small edit (a box on one frame) followed by ``Session.save()`` (the fold),
  median of 5;
* **info**: ``drotrack-annotate info SESSION --json`` in a fresh interpreter: the command's
  own time (imports excluded; median and worst of ``--info-runs``, 5 by default, since one
  run on a shared machine can land on a burst of someone else's work) and the peak RSS;
* the size of ``annotations.mcap`` after the save.

Run it from the repository root (``PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_session.py``);
``--code DIR`` runs the same measurement against another checkout; ``--baseline DIR`` runs
both, the baseline first on each row, and prints them side by side with ratios, so
before/after figures come from the same machine and minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

INFO_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from click.testing import CliRunner
from drotrack_annotate.cli import main
t1 = time.perf_counter()
r = CliRunner().invoke(main, ["info", sys.argv[1], "--json"])
t2 = time.perf_counter()
assert r.exit_code == 0, r.output
import drotrack_annotate
print(json.dumps({"import_s": t1 - t0, "info_s": t2 - t1, "rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "module": drotrack_annotate.__file__}))
"""


def build(root: Path, n_frames: int, n_runs: int) -> None:
    import cv2
    import numpy as np

    from drotrack_annotate.session import Session
    from drotrack_annotate.store.frames import write_frames
    from drotrack_annotate.store.runs import RunWriter, new_run_id
    from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus

    jpg = cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))[1].tobytes()
    root.mkdir(parents=True)
    write_frames(root / "frames.mcap", (jpg for _ in range(n_frames)), fps=30.0, width=64, height=48, name="bench")
    s = Session.create(root, autosave_s=None)
    t = s.add_track("object", reviewer="bench")
    s.set_box(t, 0, Box(10, 10, 20, 20), reviewer="bench")
    for k in range(n_runs):
        rid = new_run_id(t)
        w = RunWriter(root, rid, track_id=t, preset="angular", params={}, direction="forward", from_frame=0,
                      span=(1, n_frames - 1), reviewer="bench", fps=30.0, width=64, height=48)
        labs = []
        now = time.time()
        for f in range(1, n_frames):
            lab = FrameLabel(f, Box(10 + (k % 7) * 0.5, 10, 20, 20), source=BoxSource.PROPOSAL, reviewer="bench",
                             time=now, confidence=0.8, status=TrackStatus.TRACKING, run_id=rid)
            w.add_diagnostics(f, {"frame": f, "direction": "forward", "status": "tracking", "score": 0.8,
                                  "flow": {"fb_error": 0.4, "points": 30}, "box": [10.0, 10.0, 20.0, 20.0]})
            w.add_proposal(lab, "forward")
            labs.append(lab)
        w.finish()
        s.set_proposals(t, labs, op="retrack", reviewer="bench", run_id=rid)
        if k % 10 == 9:
            s.save()  # as the review server's autosave would
    s.close()


def measure(root: Path, repeats: int = 5, info_runs: int = 5) -> dict[str, float]:
    from drotrack_annotate.session import Session
    from drotrack_annotate.types import Box

    times = []
    with Session.open(root, autosave_s=None) as s:
        for i in range(repeats):
            s.set_box(1, 100 + i, Box(12, 12, 20, 20), reviewer="bench")
            t0 = time.perf_counter()
            s.save()
            times.append(time.perf_counter() - t0)
    infos = []
    for _ in range(info_runs):
        # cwd outside any checkout: `python -c` puts the cwd first on sys.path, before PYTHONPATH.
        child = subprocess.run([sys.executable, "-c", INFO_CHILD, str(root)], capture_output=True, text=True, check=True,
                               env={**os.environ}, cwd=root.parent)
        infos.append(json.loads(child.stdout.strip().splitlines()[-1]))
    return {
        "save_s": statistics.median(times),
        "save_max_s": max(times),
        "fold_mib": (root / "annotations.mcap").stat().st_size / 2**20,
        "info_s": statistics.median(i["info_s"] for i in infos),
        "info_max_s": max(i["info_s"] for i in infos),
        "info_rss_mib": max(i["rss_mib"] for i in infos),
        "info_module": infos[0]["module"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--runs", default="0,10,40", help="comma-separated re-track counts")
    ap.add_argument("--info-runs", type=int, default=5, help="fresh `info` processes per row (median and worst)")
    ap.add_argument("--code", type=Path, help="measure this checkout's drotrack_annotate instead (PYTHONPATH)")
    ap.add_argument("--baseline", type=Path, help="also measure this checkout, side by side, row by row")
    ap.add_argument("--child", nargs=2, metavar=("ROOT", "RUNS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:  # one measurement in a fresh interpreter on the chosen code
        root = Path(args.child[0])
        t0 = time.perf_counter()
        build(root, args.frames, int(args.child[1]))
        res = measure(root, info_runs=args.info_runs)
        res["build_s"] = time.perf_counter() - t0
        print(json.dumps(res))
        return
    code = (args.code or Path(__file__).resolve().parent.parent).resolve()
    codes = [("baseline", args.baseline.resolve()), ("this", code)] if args.baseline else [("this", code)]
    rows: dict[str, list[tuple[int, dict]]] = {name: [] for name, _ in codes}
    with tempfile.TemporaryDirectory(prefix="bench-session-") as tmp:
        for n in (int(x) for x in args.runs.split(",")):
            for name, where in codes:
                p = subprocess.run([sys.executable, __file__, "--frames", str(args.frames), "--info-runs", str(args.info_runs),
                                    "--child", f"{tmp}/{name}{n}", str(n)],
                                   capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(where)})
                if p.returncode != 0:
                    sys.exit(p.stderr)
                rows[name].append((n, json.loads(p.stdout.strip().splitlines()[-1])))
                shutil.rmtree(f"{tmp}/{name}{n}")
    print(f"frames: {args.frames}  info runs per row: {args.info_runs}  load average at the end: {os.getloadavg()[0]:.1f}")
    for name, where in codes:
        print(f"{name}: {where}  (info ran {rows[name][0][1]['info_module']})")
    print(f"{'code':>8} | {'re-tracks':>9} | {'save after 1 edit (s)':>21} | {'annotations.mcap (MiB)':>22} | "
          f"{'info (s), median/worst':>22} | {'info peak RSS (MiB)':>19}")
    print("-" * 118)
    for i, (n, _r) in enumerate(rows["this"]):
        for name, _where in codes:
            r = rows[name][i][1]
            save = f"{r['save_s']:.3f} / {r['save_max_s']:.3f}"
            info = f"{r['info_s']:.3f} / {r['info_max_s']:.3f}"
            print(f"{name:>8} | {n:>9} | {save:>21} | {r['fold_mib']:>22.2f} | {info:>22} | {r['info_rss_mib']:>19.0f}")
    base = rows["this"][0][1]
    for n, r in rows["this"][1:]:
        print(f"ratio {n} vs {rows['this'][0][0]} re-tracks: save x{r['save_s'] / base['save_s']:.2f}, info x{r['info_s'] / base['info_s']:.2f}")
    if args.baseline:
        for (n, b), (_n, r) in zip(rows["baseline"], rows["this"]):
            print(f"this vs baseline at {n} re-tracks: save x{r['save_s'] / b['save_s']:.2f}, info x{r['info_s'] / b['info_s']:.2f}")


if __name__ == "__main__":
    main()
