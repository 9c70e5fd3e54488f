"""The tool's engines against their peers on the shared drone sequences, as a reviewer meets them.

For every sequence of ``--data`` (frames decoded once, shared by every tracker), in one
process run so speeds compare within the run:

* OPE from frame 1's ground truth (P@20, AUC, target frames reported lost) and fps of the
  tracker's own calls, for the tool's engines (default DroTrack preset, ``hybrid``, ``nano``)
  and the peers (CSRT and MedianFlow through ``.venv-contrib`` when it exists);
* labelling effort: OPE-style corrections (first frame with IoU < 0.5, re-init there, on to
  the end), CVAT-style keyframes + interpolation, and for the tool's engines the tool's own
  workflow (fix the first wrong frame, re-track forward / both ways between keyframes) and
  queue-guided review (look only at what the queue offers, fix and re-track both ways:
  frames looked at, boxes drawn, frames left wrong);
* the queue's AUROC after one forward run (overall and "silent": where a box is shown).

``--write-results`` writes ``benchmarks/RESULTS.md``. The OPE table's ``fps / nano`` is this
process's (DroTrack on OpenCV's thread pool); ``CLI fps / nano`` and ``CLI CPU x nano`` are
``benchmarks/bench_ratio.py``'s (``--cli-rounds``, 0 to skip): ``track --json-stats`` through
the CLI, as ``shared/notes/measuring.md`` says the issues measure it. ``--stage-timing`` also runs
``benchmarks/bench_tracker.py`` (DroTrack per stage and preset; minutes more).

Usage (repository root; build .venv-contrib first for CSRT/MedianFlow):
    benchmarks/setup_contrib_env.sh
    .venv/bin/python benchmarks/run_benchmarks.py [--write-results] [--max-frames N]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from drotrack_annotate.bench import FrameCache, bench, pooled_queue_quality, review_engine  # noqa: E402
from drotrack_annotate.datasets import load_dataset  # noqa: E402
from drotrack_annotate.effort import sum_efforts, sum_reviews  # noqa: E402
from drotrack_annotate.metrics import mean_over_sequences  # noqa: E402
from drotrack_annotate.params import DEFAULT_PRESET  # noqa: E402
from drotrack_annotate.peers import TrackerUnavailable, find_nano_dir  # noqa: E402
from drotrack_annotate.tracker.engines import make_engine  # noqa: E402

DEFAULT_ENGINE = f"drotrack-{DEFAULT_PRESET}"
TRACKERS = [DEFAULT_ENGINE, "hybrid", "nano", "csrt", "medianflow"]
#: The tool's engines (reviewed in the tool's workflow), by bench name -> preset.
ENGINES = {DEFAULT_ENGINE: DEFAULT_PRESET, "hybrid": "hybrid", "nano": "nano"}


def machine() -> str:
    import cv2

    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{os.cpu_count()} CPU cores (nproc) -- {model}; {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}")


def f3(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3f}"


def f2(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.2f}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)])


def pooled_fps(runs: list) -> float | None:
    t = sum(r.ope.time_s for r in runs)
    n = sum(r.ope.timed_frames for r in runs)
    return n / t if t > 0 else None


def measured_as_judges(args: argparse.Namespace, trackers: list[str], nano_dir: Path) -> dict[str, list[str]]:
    """``benchmarks/bench_ratio.py``'s pooled ratios (median round) per bench engine name:
    ``[fps / nano, CPU x nano]``, the tool's engines through ``track --json-stats``."""
    presets = [p for t, p in ENGINES.items() if t in trackers and p != "nano"]
    if args.cli_rounds < 1 or not presets or args.max_frames:
        return {}  # bench_ratio tracks the whole sequences of shared/data
    import json
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "ratio.json"
        print(f"bench_ratio.py: {', '.join(presets)} through the CLI, {args.cli_rounds} rounds", file=sys.stderr, flush=True)
        p = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_ratio.py"), "--shared", str(args.data.parent),
                            "--rounds", str(args.cli_rounds), "--presets", ",".join(presets), "--json", str(out)],
                           capture_output=True, text=True, check=False, cwd=REPO)
        if p.returncode != 0:
            print(f"warning: bench_ratio.py failed: {p.stderr.strip()[-400:]}", file=sys.stderr)
            return {}
        ratios = json.loads(out.read_text())["ratios"]
    med = lambda xs: f2(float(np.median([x for x in xs if x is not None]))) if any(x is not None for x in xs) else "n/a"  # noqa: E731
    return {t: [med(ratios[p]["pooled"]["fps"]), med(ratios[p]["pooled"]["cpu"])] for t, p in ENGINES.items() if p in ratios}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--trackers", default=",".join(TRACKERS))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--nano-models", type=Path, default=None)
    ap.add_argument("--write-results", action="store_true", help="write benchmarks/RESULTS.md")
    ap.add_argument("--stage-timing", action="store_true", help="also run benchmarks/bench_tracker.py")
    ap.add_argument("--cli-rounds", type=int, default=2, help="rounds of benchmarks/bench_ratio.py (the CLI's ratio to NanoTrack; 0: skip)")
    args = ap.parse_args()
    trackers = [t for t in args.trackers.split(",") if t]
    try:
        nano_dir = find_nano_dir(args.nano_models)
    except TrackerUnavailable as e:
        print(f"warning: {e}; nano and hybrid will be unavailable", file=sys.stderr)
        nano_dir = None

    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    t_start = time.perf_counter()
    seqs = load_dataset(args.data)
    if args.max_frames:
        seqs = [s.truncated(args.max_frames) for s in seqs]
    names = [s.name for s in seqs]
    runs: dict[tuple[str, str], object] = {}
    efforts: dict[tuple[str, str], object] = {}
    status: dict[str, str] = {}
    reviews: dict[tuple[str, str], object] = {}
    for k, seq in enumerate(seqs, 1):
        print(f"[{k}/{len(seqs)}] {seq.name}: decoding", file=sys.stderr, flush=True)
        cache = FrameCache(seq)
        res = bench([cache], trackers, nano_dir=nano_dir)  # type: ignore[list-item]
        for t in trackers:
            if res.status.get(t) != "ok":
                status.setdefault(t, res.status.get(t, "not run"))
                continue
            runs[(t, seq.name)] = res.runs[(t, seq.name)]
            efforts[(t, seq.name)] = res.effort_per_seq[(t, seq.name)]
        efforts[("interpolation", seq.name)] = res.effort_per_seq[("interpolation", seq.name)]
        for t, p in ENGINES.items():
            if t not in trackers or res.status.get(t) != "ok":
                continue
            print(f"[{k}/{len(seqs)}] {seq.name}: reviewing with {t}", file=sys.stderr, flush=True)
            reviews[(t, seq.name)] = review_engine(lambda p=p: make_engine(p, nano_dir=nano_dir, fps=cache.fps), cache)
        del cache
    ok = [t for t in trackers if all((t, s) in runs for s in names)]
    for t in ok:
        status[t] = "ok"
    wall = time.perf_counter() - t_start

    # -- OPE ------------------------------------------------------------------------------
    cli_ratio = measured_as_judges(args, trackers, nano_dir) if nano_dir is not None and "nano" in trackers else {}
    nano_fps = pooled_fps([runs[("nano", s)] for s in names]) if "nano" in ok else None
    rows = []
    for t in ok:
        rs = [runs[(t, s)] for s in names]
        m = mean_over_sequences([r.ope for r in rs])
        targets = sum(r.ope.valid_frames for r in rs)
        lost = sum(r.ope.lost_frames for r in rs)
        fps = pooled_fps(rs)
        rows.append([t, f3(m.precision_20), f3(m.auc), f"{100.0 * lost / targets:.1f} %" if targets else "n/a",
                     f"{fps:.0f}" if fps else "n/a", f2(fps / nano_fps) if fps and nano_fps else "n/a", *cli_ratio.get(t, ["", ""])])
    ope = md_table(["engine", "P@20", "AUC", "target frames lost", "tracker fps", "fps / nano", "CLI fps / nano", "CLI CPU x nano"], rows)
    per_seq = md_table(["engine", *names], [[t, *(f"{runs[(t, s)].ope.auc:.3f} / {runs[(t, s)].ope.precision_20:.3f}" for s in names)] for t in ok])

    # -- effort ---------------------------------------------------------------------------
    rows = []
    for t in [*ok, "interpolation"]:
        es = [efforts[(t, s)] for s in names if (t, s) in efforts]
        if len(es) != len(names):
            continue
        tot = sum_efforts(es)  # type: ignore[arg-type]
        cells = [t if t != "interpolation" else "keyframes + interpolation", *(f2(e.corrections_per_100) for e in es), f2(tot.corrections_per_100)]  # type: ignore[attr-defined]
        rows.append(cells)
    effort_ope = md_table(["workflow", *names, "pooled"], rows)
    rows = []
    for t in ENGINES:
        if not all((t, s) in reviews for s in names):
            continue
        rv = [reviews[(t, s)] for s in names]
        fw = sum_reviews([r.tool_forward for r in rv])  # type: ignore[attr-defined]
        bo = sum_reviews([r.tool_both for r in rv])  # type: ignore[attr-defined]
        qu = sum_reviews([r.queue for r in rv])  # type: ignore[attr-defined]
        rows.append([t, f2(fw.corrections_per_100), str(fw.state_fixes), f2(bo.corrections_per_100), str(bo.state_fixes),
                     str(qu.looked_at), str(qu.drawn), f2(qu.corrections_per_100), str(qu.wrong_left), f"{qu.frames}"])
    effort_tool = md_table(["engine", "tool fwd corr/100", "fwd absent fixes", "tool both corr/100", "both absent fixes",
                            "queue: frames looked at", "queue: boxes drawn", "queue corr/100", "queue: frames left wrong", "frames"], rows)
    rows = []
    for t in ENGINES:
        if not all((t, s) in reviews for s in names):
            continue
        rv = [reviews[(t, s)] for s in names]
        per = [f"{r.queue.looked_at} / {r.queue.drawn} / {r.queue.wrong_left}" for r in rv]  # type: ignore[attr-defined]
        rows.append([t, *per])
    queue_per_seq = md_table(["engine (looked at / drawn / left wrong)", *names], rows)

    # -- queue AUROC ----------------------------------------------------------------------
    rows = []
    for t in ENGINES:
        if not all((t, s) in reviews for s in names):
            continue
        rv = [reviews[(t, s)] for s in names]
        pool = pooled_queue_quality([(r.queue_scores, r.boxes, list(seq.gt)) for r, seq in zip(rv, seqs)])  # type: ignore[attr-defined]
        rows.append([t, *(f"{f2(r.queue_quality.auroc)} / {f2(r.queue_quality.silent_auroc)}" for r in rv),  # type: ignore[attr-defined]
                     f"**{f3(pool.auroc)} / {f3(pool.silent_auroc)}**"])
    queue_auc = md_table(["engine", *names, "pooled"], rows)

    notes = [f"- {t}: {status[t]}" for t in trackers if status.get(t) != "ok"]
    stage = ""
    if args.stage_timing:
        p = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_tracker.py")], capture_output=True, text=True, check=False, cwd=REPO)
        stage = "\n## DroTrack per stage (`benchmarks/bench_tracker.py`)\n\n```\n" + (p.stdout.strip() or p.stderr.strip()[-800:]) + "\n```\n"
    try:
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        commit = "?"
    frames = sum(len(s) for s in seqs)
    text = f"""# Benchmark results

Generated by `benchmarks/run_benchmarks.py` on {started} at commit `{commit}`, in {wall:.0f} s.
Machine: {machine()}.

**All figures are from one run on a shared, loaded 2-core machine** (other engineers' jobs
ran beside it): compare speeds only as ratios within this run (fps counts the tracker's own
calls, frame decoding excluded, init frames excluded; `fps / nano` against NanoTrack's
`update()` in the same run, DroTrack on OpenCV's thread pool in this process).
`CLI fps / nano` is the figure as `shared/notes/measuring.md` measures it
(`benchmarks/bench_ratio.py`, {args.cli_rounds} interleaved rounds, median, pooled over the
sequences): `track --json-stats` `tracker_fps` through the CLI (DroTrack on one OpenCV thread,
as the tool runs it) against `cv2.TrackerNano` `update()` alone on the same frames (OpenCV's
default threads); `CLI CPU x nano` the same as CPU time a frame (NanoTrack's over the engine's;
not shown for `hybrid`, whose NanoTrack runs on the pool). Sequences: {', '.join(names)} ({frames} frames, `{args.data.name}/`).
Default preset: `{DEFAULT_PRESET}`. P@20 and AUC are means over sequences (pysot); lost =
target frames without a box; corrections / 100 frames are pooled (total over total).

## OPE and speed (mean over {len(names)} sequences)

{ope}

AUC / P@20 per sequence:

{per_seq}

## Labelling effort

OPE-style (correct the first frame with IoU < 0.5 or no box, re-initialise there, go on),
corrections per 100 frames; keyframes + interpolation is CVAT-style linear interpolation with
greedily placed keyframes (no tracker):

{effort_ope}

The tool's own workflow (the first box drawn and tracked; then, in frame order, the first
wrong frame fixed -- box drawn, or frame marked absent when a box is shown on an absent
target -- and re-tracked from it to the next keyframe, forward or both ways between the
neighbouring keyframes with the session's blending) and queue-guided review (the reviewer
looks only at the frames the queue offers, worst first, fixes and re-tracks both ways between
the neighbouring keyframes, until every frame is right or the queue has nothing new; "left
wrong" = frames the queue never led to):

{effort_tool}

Queue-guided review per sequence:

{queue_per_seq}

## Queue AUROC (after one forward run from frame 0; overall / silent = among frames with a box)

{queue_auc}

Pooled: every sequence's frames 1..N-1 together (a score must rank failures of one clip
above good frames of another). `benchmarks/bench_queue.py` measures the same through the CLI
exactly as `shared/notes/measuring.md` says (ingest, track, queue --json, export).
{chr(10).join(notes)}
{stage}"""
    print(text)
    if args.write_results:
        (REPO / "benchmarks" / "RESULTS.md").write_text(text)
        print(f"wrote {REPO / 'benchmarks' / 'RESULTS.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
