"""The tool's speed against NanoTrack's, measured as the judges do (``shared/notes/measuring.md``).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_ratio.py [--shared ../shared] [--rounds 3]
        [--presets angular,hybrid] [--seqs Gull2,car14] [--baseline DIR [--baseline DIR2]] [--baseline-presets hybrid] [--json OUT]

For each of the six real 1280x720 JPEG sequences of ``<shared>/data``, in each round:

* ``drotrack-annotate track SEQ/img --gt GT --preset P --json-stats -o OUT`` in a subprocess
  (the CLI as a user runs it: DroTrack on one OpenCV thread, frames decoded ahead on threads),
  for every preset of ``--presets`` (and the CLI of ``--baseline``, another checkout, if given);
  the tracker's time is ``--json-stats``' ``tracker_fps`` (wall time in ``update``, decode and
  init excluded: ``ms_per_frame.total``), its CPU time ``split_s.update_thread_cpu_s`` (the
  loop thread's CPU in ``update``: all of DroTrack's on one OpenCV thread; for ``hybrid``,
  whose NanoTrack runs on OpenCV's pool, a lower bound, so no CPU ratio is shown for it); and
  ``split_s.update_s``, the wall time of the ``update`` calls whole (DroTrack stamps its
  ``timing.total`` before the queue's spill signals: ``tracker_fps`` leaves those out);
* ``cv2.TrackerNano`` (the shared NanoTrack v2 models, OpenCV's default threads) initialised
  on the same first box and ``update()``-d alone on the same frames, decoded beforehand in this
  process: each call's wall time (perf_counter) and this process's CPU time (process_time,
  every thread: the pool's too).

The rows run interleaved (sequence by sequence, the order of the engines rotating each round)
and repeated; a loaded 2-core machine drifts from minute to minute, so each ratio is taken
within one round on one sequence, and the tables show the median over rounds (with the range).
Pooled = total frames over total time on the six, per round. Load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_track import SEQUENCES, Seq, cli, load_sequences  # noqa: E402

from drotrack_annotate import boxio  # noqa: E402

NANO = "nano update()"


@dataclass(frozen=True)
class Timed:
    """One engine on one sequence in one round."""

    frames: int  # update calls (init excluded)
    wall_s: float  # the judges' figure: --json-stats tracker_fps's time (NanoTrack: its update calls)
    cpu_s: float | None  # None: not measurable (an engine on OpenCV's pool seen from one thread)
    update_wall_s: float | None = None  # the update calls whole (split_s.update_s), where it differs

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")


def run_cli(code: Path, q: Seq, preset: str, nano_dir: Path, work: Path) -> Timed:
    out = work / f"{q.name}.{preset}.txt"
    _t, _wall, st, _cpu = cli(code, ["track", str(q.folder), "--gt", str(q.gt), "--preset", preset, "--nano-models", str(nano_dir),
                                     "-o", str(out), "--force", "--quiet", "--json-stats"])
    n = st["tracked_frames"]
    wall = st["ms_per_frame"]["total"] * n / 1e3  # the figure tracker_fps is (1000 / this mean)
    cpu = st["split_s"].get("update_thread_cpu_s")  # absent in a checkout before this benchmark
    return Timed(n, wall, cpu if preset != "hybrid" else None, st["split_s"].get("update_s"))


def run_nano(nano_dir: Path, q: Seq, frames: list) -> Timed:
    from drotrack_annotate.peers import _int_rect
    from drotrack_annotate.tracker.nano import nano_factory

    t = nano_factory(nano_dir)()
    t.init(frames[q.start], _int_rect(boxio.read_boxes(q.gt)[q.start]))  # the rect the tool's nano peer gives it
    wall = cpu = 0.0
    for f in frames[q.start + 1:]:
        c0, t0 = time.process_time(), time.perf_counter()
        t.update(f)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
    return Timed(len(frames) - q.start - 1, wall, cpu, wall)


def ratio(a: Timed, b: Timed, what: str) -> float | None:
    if what == "fps":
        return a.fps / b.fps
    if what == "update":
        return None if a.update_wall_s is None or b.update_wall_s is None else b.update_wall_s / b.frames / (a.update_wall_s / a.frames)
    if a.cpu_s is None or b.cpu_s is None or a.cpu_s <= 0:
        return None
    return (b.cpu_s / b.frames) / (a.cpu_s / a.frames)


def pooled(ts: list[Timed]) -> Timed:
    cpus, ups = [t.cpu_s for t in ts], [t.update_wall_s for t in ts]
    return Timed(sum(t.frames for t in ts), sum(t.wall_s for t in ts), None if None in cpus else sum(cpus),  # type: ignore[arg-type]
                 None if None in ups else sum(ups))  # type: ignore[arg-type]


def cell(xs: list[float | None]) -> str:
    v = [x for x in xs if x is not None]
    if not v:
        return "n/a"
    return f"{statistics.median(v):.2f} ({min(v):.2f}-{max(v):.2f})" if len(v) > 1 else f"{v[0]:.2f}"


def measure(seqs: list[Seq], engines: list[str], rounds: int, nano_dir: Path, baselines: dict[str, Path]) -> dict[str, dict[str, list[Timed]]]:
    """``{engine: {sequence: [Timed per round]}}``; the engines include ``NANO``."""
    from drotrack_annotate.video import open_source

    frames = {}
    for q in seqs:
        with open_source(q.folder) as src:
            frames[q.name] = [src.frame(i) for i in range(len(src))]
    runs: dict[str, dict[str, list[Timed]]] = {e: {q.name: [] for q in seqs} for e in [*engines, NANO]}
    order = [*engines, NANO]
    with tempfile.TemporaryDirectory(prefix="bench_ratio-") as work:
        for r in range(rounds):
            rot = order[r % len(order):] + order[:r % len(order)]
            for q in seqs:
                for e in rot:
                    if e == NANO:
                        runs[e][q.name].append(run_nano(nano_dir, q, frames[q.name]))
                    elif e.split(" ", 1)[0] in baselines:
                        runs[e][q.name].append(run_cli(baselines[e.split(" ", 1)[0]], q, e.split(" ", 1)[1], nano_dir, Path(work)))
                    else:
                        runs[e][q.name].append(run_cli(REPO, q, e, nano_dir, Path(work)))
            print(f"round {r + 1}/{rounds} done, load {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)
    return runs


def summary(runs: dict[str, dict[str, list[Timed]]], seqs: list[Seq]) -> dict[str, dict[str, dict[str, list[float | None]]]]:
    """``{engine: {sequence or 'pooled': {'fps': [ratio per round], 'cpu': [...], 'own_fps': [...]}}}``."""
    out: dict = {}
    rounds = len(next(iter(runs[NANO].values())))
    for e, per in runs.items():
        if e == NANO:
            continue
        out[e] = {}
        for name in [*(q.name for q in seqs), "pooled"]:
            fr, cr, ur, own, nano_own = [], [], [], [], []
            for r in range(rounds):
                if name == "pooled":
                    a, b = pooled([per[q.name][r] for q in seqs]), pooled([runs[NANO][q.name][r] for q in seqs])
                else:
                    a, b = per[name][r], runs[NANO][name][r]
                fr.append(ratio(a, b, "fps"))
                cr.append(ratio(a, b, "cpu"))
                ur.append(ratio(a, b, "update"))
                own.append(a.fps)
                nano_own.append(b.fps)
            out[e][name] = {"fps": fr, "cpu": cr, "update": ur, "own_fps": own, "nano_fps": nano_own}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--presets", default="angular,hybrid")
    ap.add_argument("--seqs", default=",".join(SEQUENCES))
    ap.add_argument("--baseline", type=Path, action="append", default=[],
                    help="another checkout whose CLI runs --baseline-presets in the same rounds (repeatable: baseline, baseline2, ...)")
    ap.add_argument("--baseline-presets", default="angular", help="the presets the --baseline checkouts run (e.g. hybrid: a before/after A/B)")
    ap.add_argument("--json", type=Path, help="also write the per-round ratios as JSON here")
    args = ap.parse_args()
    shared = args.shared.resolve()
    nano_dir = shared / "models" / "nanotrackv2"
    want = [s for s in args.seqs.split(",") if s]
    bad = [s for s in want if s not in SEQUENCES]
    if bad or args.rounds < 1:
        raise SystemExit(f"Error: unknown sequence {bad[0]!r} (one of {', '.join(SEQUENCES)})" if bad else "Error: --rounds must be >= 1")
    seqs = [q for q in load_sequences(shared / "data") if q.name in want]
    engines = [p for p in args.presets.split(",") if p]
    baselines = {("baseline" if k == 0 else f"baseline{k + 1}"): d.resolve() for k, d in enumerate(args.baseline)}
    engines += [f"{b} {p}" for b in baselines for p in args.baseline_presets.split(",") if p]
    for b, d in baselines.items():
        print(f"{b}: {d}", file=sys.stderr)
    load0 = os.getloadavg()
    runs = measure(seqs, engines, args.rounds, nano_dir, baselines)
    load1 = os.getloadavg()
    s = summary(runs, seqs)
    n = sum(t.frames for t in (runs[NANO][q.name][0] for q in seqs))
    print(f"\nSpeed against NanoTrack as shared/notes/measuring.md measures it: `track --json-stats` tracker_fps "
          f"(decode excluded) vs cv2.TrackerNano update() alone on the same frames; {len(seqs)} sequences, {n} updates; "
          f"median over {args.rounds} interleaved rounds (range)")
    print(f"machine: {os.cpu_count()} cores; load average (1/5/15 min) before {'/'.join(f'{x:.2f}' for x in load0)}, "
          f"after {'/'.join(f'{x:.2f}' for x in load1)}; cv2 threads for NanoTrack: {__import__('cv2').getNumThreads()}\n")
    names = [*(q.name for q in seqs), "pooled"]
    for what, title in (("fps", "wall fps ratio (engine's tracker_fps / NanoTrack's update fps)"),
                        ("update", "wall ratio of the update() calls whole (split_s.update_s: with the spill signals "
                                   "DroTrack computes after its timing.total)"),
                        ("cpu", "CPU ratio (NanoTrack's CPU ms a frame / the engine's update() thread CPU)")):
        print(f"{title}:\n")
        print("| engine | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        for e in s:
            print(f"| {e} | " + " | ".join(cell(s[e][nm][what]) for nm in names) + " |")
        print()
    print("own fps, pooled (median round): " + "; ".join(f"{e} {statistics.median(s[e]['pooled']['own_fps']):.0f}" for e in s)
          + f"; {NANO} {statistics.median(next(iter(s.values()))['pooled']['nano_fps']):.0f}")
    if args.json is not None:
        args.json.write_text(json.dumps({"load": [load0, load1], "rounds": args.rounds, "ratios": s}, indent=1))


if __name__ == "__main__":
    main()
