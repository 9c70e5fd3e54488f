"""Does the review queue find the frames whose box is wrong? Measured through the CLI only.

Exactly as /work/shared/notes/measuring.md ("Queue AUROC") says, per sequence:
``ingest SEQ/img -o S`` (no ground truth), ``track S --box GT0`` (the first ground-truth row,
1-based), ``queue S --json -n N`` (N = every frame), ``export S --format uav123``. A frame's
score is its highest queue score (0 if not queued); a frame fails when it has a target and
its exported box is missing or has IoU < 0.5. AUROC of score vs failure over frames 1..N-1
with a target (ties count half); "silent" AUROC over those where a box is shown. Pooled =
the same over every sequence's frames together.

Usage (repository root):
    .venv/bin/python benchmarks/bench_queue.py [--data ../shared/data] [--preset full] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.boxio import read_boxes  # noqa: E402
from drotrack_annotate.review_queue import QueueQuality, queue_quality  # noqa: E402


def cli(*args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run([sys.executable, "-m", "drotrack_annotate", *args], capture_output=True, text=True, env=env, check=False)
    if p.returncode != 0:
        raise SystemExit(f"drotrack-annotate {' '.join(args)}: exit {p.returncode}: {p.stderr.strip()[-400:]}")
    return p.stdout


def first_row(gt_file: Path) -> str:
    """The ground truth's first row as written (1-based x,y,w,h), as a user would copy it."""
    line = gt_file.read_text().splitlines()[0].replace("\t", ",").replace(" ", ",")
    return ",".join(v for v in line.split(",") if v)


def measure(seq_dir: Path, gt_file: Path, work: Path, preset: str, extra: list[str]) -> tuple[list[float], list, list]:
    """(frame scores, exported boxes, ground truth) of one sequence, through the CLI."""
    s = work / f"{seq_dir.name}.session"
    img = seq_dir / "img" if (seq_dir / "img").is_dir() else seq_dir
    cli("ingest", str(img), "-o", str(s), "-q", "--force", "--discard-labels")
    cli("track", str(s), "--box", first_row(gt_file), "--preset", preset, "--quiet", *extra)
    gt = read_boxes(gt_file)
    n = len(gt)
    items = json.loads(cli("queue", str(s), "--json", "-n", str(n)))
    scores = [0.0] * n
    for it in items:
        scores[it["frame"]] = max(scores[it["frame"]], float(it["score"]))
    out = work / f"{seq_dir.name}.txt"
    cli("export", str(s), "--format", "uav123", "-o", str(out), "--force")
    return scores, read_boxes(out, expected=n), gt


def sequences(data: Path) -> list[tuple[Path, Path]]:
    """(sequence folder, ground-truth file) of every ``<seq>/img`` + ``<seq>/<seq>.txt`` in ``data``."""
    return [(d, d / f"{d.name}.txt") for d in sorted(data.iterdir()) if (d / "img").is_dir() and (d / f"{d.name}.txt").is_file()]


def run(data: Path, work: Path, preset: str, extra: list[str]) -> list[tuple[str, QueueQuality]]:
    """Per-sequence figures, then ``("pooled", ...)`` over every sequence's frames together."""
    rows = []
    pooled: tuple[list, list, list] = ([0.0], [None], [None])  # a stand-in frame 0, left out like each sequence's
    for seq_dir, gt_file in sequences(data):
        print(f"[queue] {seq_dir.name} ...", file=sys.stderr, flush=True)
        scores, boxes, gt = measure(seq_dir, gt_file, work, preset, extra)
        rows.append((seq_dir.name, queue_quality(scores, boxes, gt)))
        for acc, v in zip(pooled, (scores, boxes, gt)):
            acc.extend(v[1:])
    rows.append(("pooled", queue_quality(*pooled)))
    return rows


def format_rows(rows: list[tuple[str, QueueQuality]]) -> str:
    lines = [f"{'sequence':<12} {'frames':>6} {'fails':>5} {'AUROC':>6} {'shown':>6} {'fails':>5} {'silent':>6}"]
    for name, q in rows:
        lines.append(f"{name:<12} {q.frames:>6} {q.failures:>5} {q.auroc:>6.3f} {q.silent_frames:>6} {q.silent_failures:>5} {q.silent_auroc:>6.3f}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--preset", default=None, help="track --preset (default: the tool's default)")
    ap.add_argument("--nano-models", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the sessions in this folder")
    args = ap.parse_args()
    from drotrack_annotate.params import DEFAULT_PRESET

    preset = args.preset or DEFAULT_PRESET
    extra = ["--nano-models", str(args.nano_models)] if args.nano_models else []
    with tempfile.TemporaryDirectory(prefix="bench-queue-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = run(args.data, work, preset, extra)
    print(f"Queue AUROC, preset {preset} (failure = target present and box missing or IoU < 0.5; silent = where a box is shown)")
    print(format_rows(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
