"""DroTrack against its peers on the real drone sequences and the synthetic sample.

Runs ``drotrack_annotate.bench`` (OPE + labelling effort + DroTrack per-stage timing) with every
tracker in the same process run, so fps are comparable within one table, and prints the
tables. ``--write-results`` also writes ``benchmarks/RESULTS.md`` (with the date and machine)
and copies the success / precision plots next to it.

Usage (from the repository root; build .venv-contrib first for CSRT/KCF/...):
    benchmarks/setup_contrib_env.sh
    .venv/bin/python benchmarks/run_benchmarks.py [--write-results] [--max-frames N] [--trackers ...]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.bench import bench, format_report, write_outputs  # noqa: E402
from drotrack_annotate.datasets import load_dataset  # noqa: E402
from drotrack_annotate.errors import DroTrackError  # noqa: E402
from drotrack_annotate.params import preset_names  # noqa: E402

PEERS = ["nano", "csrt", "kcf", "mosse", "medianflow", "mil", "boosting", "tld"]
DEFAULT_TRACKERS = [f"drotrack-{p}" for p in preset_names()] + PEERS


def machine() -> str:
    """nproc, CPU model and the library versions behind the numbers."""
    import cv2
    import numpy as np

    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        torch_v = torch.__version__
    except ImportError:
        torch_v = "not installed"
    return (f"{os.cpu_count()} CPU cores (nproc) -- {model}; {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}, torch {torch_v}")


def sample_dataset() -> Path | None:
    """The synthetic sample (sample_data/) if the foundation's generator has produced it."""
    d = REPO / "sample_data"
    if not d.is_dir():
        return None
    try:
        load_dataset(d)
    except DroTrackError:
        return None
    return d


def vgg_status() -> str:
    try:
        from drotrack_annotate.params import preset
        from drotrack_annotate.tracker import DroTrack

        status = DroTrack(preset("full")).cnn_status
        return status() if callable(status) else str(status)
    except Exception as e:  # noqa: BLE001 - informational only
        return f"unknown ({type(e).__name__})"


def run_one(title: str, path: Path, trackers: list[str], max_frames: int | None, out: Path) -> str:
    seqs = load_dataset(path)
    if max_frames:
        seqs = [s.truncated(max_frames) for s in seqs]
    t0 = time.perf_counter()

    def progress(done: int, total: int, label: str) -> None:
        print(f"\r[{title}] {done}/{total} {label[:50]:<50}", end="", file=sys.stderr, flush=True)

    res = bench(seqs, trackers, progress=progress)
    print(file=sys.stderr)
    wall = time.perf_counter() - t0
    write_outputs(res, out)
    frames = sum(len(s) for s in seqs)
    return f"### {title}\n\n`{path}` -- {len(seqs)} sequence(s), {frames} frames, bench wall time {wall:.0f} s\n\n```\n{format_report(res)}\n```\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--trackers", default=",".join(DEFAULT_TRACKERS))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--out", type=Path, default=REPO / "bench-out")
    ap.add_argument("--write-results", action="store_true", help="write benchmarks/RESULTS.md and plots")
    ap.add_argument("--no-stage-timing", action="store_true", help="skip benchmarks/bench_tracker.py")
    args = ap.parse_args()
    trackers = [t for t in args.trackers.split(",") if t]

    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    sections = []
    if args.data.is_dir():
        sections.append(run_one("Real drone sequences (DTB70 Gull2, UAV123@10fps wakeboard10)", args.data, trackers,
                                args.max_frames, args.out / "real"))
    else:
        sections.append(f"### Real drone sequences\n\nnot found at `{args.data}`\n")
    sample = sample_dataset()
    if sample is not None:
        sections.append(run_one("Synthetic sample (sample_data/, exact ground truth)", sample, trackers,
                                args.max_frames, args.out / "sample"))
    else:
        sections.append("### Synthetic sample\n\n`sample_data/` has no sequence with ground truth yet: not run.\n")

    stage_section = ""
    if not args.no_stage_timing and (REPO / "benchmarks" / "bench_tracker.py").exists():
        # The tracker engineer's per-stage benchmark, run as is: it times the CNN path with
        # random VGG16 weights when the ImageNet ones are not on this machine.
        cmd = [sys.executable, str(REPO / "benchmarks" / "bench_tracker.py"), "--random-weights"]
        print("[stage timing] " + " ".join(cmd[1:]), file=sys.stderr)
        p = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
        body = p.stdout.strip() if p.returncode == 0 else f"failed (exit {p.returncode}): {p.stderr.strip()[-500:]}"
        stage_section = ("### DroTrack per-stage timing with the CNN path (`benchmarks/bench_tracker.py --random-weights`)\n\n"
                         "fps there counts tracked frames only (lost frames excluded); cAUROC = how well the confidence "
                         f"separates failed frames (IoU < 0.5) from good ones.\n\n```\n{body}\n```\n")
        sections.append(stage_section)

    try:
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, check=False).stdout.strip()
    except OSError:
        commit = "?"
    header = f"""# Benchmark results

Generated by `benchmarks/run_benchmarks.py` on {started} at commit `{commit}`.

Machine: {machine()}.
DroTrack CNN similarity: {vgg_status()}.

**These machines are shared with other engineers' jobs and noisy**: fps can move by tens of
percent between runs. Compare fps only within one table (all trackers ran in the same
process run, one after the other, on the same frames); fps counts the tracker's own calls,
not frame decoding, and excludes the init frame. Figures are means over sequences
(unweighted, pysot's convention); `lost` is frames with ground truth but no box; `Dist.` is
the mean centre error over frames where both boxes exist. OPE initialises on frame 1's
ground truth and never again. Effort: a simulated reviewer corrects at the first frame with
IoU < 0.5 and the tracker restarts there; `boxes drawn` includes the first box;
`keyframes+interp` is CVAT-style linear interpolation with greedily placed keyframes;
`fail@low10%conf` is the share of failure frames that fall among the 10% lowest-confidence
frames (chance = 0.10; n/a = the tracker has no confidence score). Classic OpenCV trackers
(CSRT, KCF, MOSSE, MedianFlow, Boosting, TLD) ran from opencv-contrib-python-headless 5.1.0.95
in `.venv-contrib` through a worker subprocess (timing measured inside the worker); MIL and
NanoTrack ran in-process on opencv-python-headless. OpenCV's MOSSE and KCF return failure (no
box) once their correlation peak drops below their threshold and rarely recover; those frames
count as `lost` (IoU 0), as a user of those trackers would see them. DroTrack, too, reports
`lost` frames (it says when it has lost the target); plain fps includes those frames, where it
only runs re-detection, so `fps(trk)` gives the speed over the frames where a tracker gave a
box. `fps/MOSSE` etc. are plain-fps ratios within the same table.

Plots: `plots/real_success.png`, `plots/real_precision.png`.

"""
    text = header + "\n".join(sections)
    print(text)
    if args.write_results:
        bench_dir = REPO / "benchmarks"
        plots = bench_dir / "plots"
        plots.mkdir(exist_ok=True)
        for which in ("success", "precision"):
            for kind in ("real", "sample"):
                src = args.out / kind / f"{which}.png"
                if src.exists():
                    shutil.copyfile(src, plots / f"{kind}_{which}.png")
        (bench_dir / "RESULTS.md").write_text(text)
        print(f"wrote {bench_dir / 'RESULTS.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
