"""``eval`` (one run against ground truth) and ``bench`` (trackers x sequences, with peers)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from drotrack_annotate.cli import cmd_project
from drotrack_annotate.cli.app import main
from drotrack_annotate.errors import InputError

DEFAULT_TRACKERS = "drotrack-full,drotrack-angular,drotrack-fcm,hybrid,nano,csrt,kcf,mosse,medianflow,mil,boosting,tld"


def _json_ready(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@main.command("eval")
@click.argument("results", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("gt", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--valid-only", is_flag=True,
              help="Drop frames without ground truth (NaN / zero-size rows) instead of pysot's handling.")
def eval_cmd(results: Path, gt: Path, as_json: bool, valid_only: bool) -> None:
    """OPE metrics of one tracking run against ground truth.

    Both files hold one 1-based x,y,w,h line per frame (UAV123/OTB/DTB70 format); NaN rows
    mark absent targets (in GT) or lost frames (in RESULTS).

    \b
    Example:
      drotrack-annotate eval bench-out/results/nano/Gull2.txt ../shared/data/Gull2/Gull2.txt --json
    """
    from drotrack_annotate.boxio import read_boxes
    from drotrack_annotate.metrics import evaluate

    pred = read_boxes(results)
    truth = read_boxes(gt)
    if len(pred) != len(truth):
        raise InputError(f"{results} has {len(pred)} lines but {gt} has {len(truth)}: one line per frame in both")
    r = evaluate(pred, truth, valid_only=valid_only)
    if as_json:
        click.echo(json.dumps(_json_ready(r.to_dict(curves=False))))
        return
    rows = [
        ("frames", f"{r.frames} ({r.valid_frames} with ground truth, {r.lost_frames} lost)"),
        ("AUC (success)", f"{r.auc:.4f}"),
        ("precision @20px", f"{r.precision_20:.4f}"),
        ("precision @100px", f"{r.precision_100:.4f}"),
        ("norm. precision @0.2", f"{r.norm_precision:.4f}"),
        ("mean IoU", f"{r.mean_iou:.4f}"),
        ("mean centre error", "n/a" if not math.isfinite(r.mean_center_error) else f"{r.mean_center_error:.2f} px"),
    ]
    for k, v in rows:
        click.echo(f"{k:<22} {v}")


@main.command("bench")
@click.argument("dataset_dir", type=click.Path(path_type=Path))
@click.option("--trackers", "-t", default=DEFAULT_TRACKERS, show_default=True,
              help="Comma-separated: drotrack-<preset> (any preset), hybrid, nano, csrt, kcf, mosse, medianflow, mil, boosting, tld.")
@click.option("-o", "--output", "outdir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write success.png, precision.png, results.csv, results.json, report.txt and results/<tracker>/<seq>.txt here.")
@click.option("--sequences", "-s", default="", help="Comma-separated sequence names (default: all).")
@click.option("--max-frames", type=click.IntRange(min=2), default=None, help="Only the first N frames of each sequence.")
@click.option("--no-effort", is_flag=True, help="Skip the labelling-effort simulation (halves the run time).")
@click.option("--valid-only", is_flag=True, help="Drop frames without ground truth from the OPE figures.")
@click.option("--nano-models", type=click.Path(file_okay=False, path_type=Path), default=None,
              envvar="DROTRACK_NANOTRACK_DIR", help="Folder with the NanoTrack v2 ONNX files [env DROTRACK_NANOTRACK_DIR].")
@click.option("--contrib-python", type=click.Path(dir_okay=False, path_type=Path), default=None,
              envvar="DROTRACK_CONTRIB_PYTHON",
              help="Interpreter with opencv-contrib for CSRT/KCF/... [env DROTRACK_CONTRIB_PYTHON; default .venv-contrib].")
@click.option("--force", is_flag=True, help="Write into an existing output folder.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@cmd_project.bench_options
def bench_cmd(dataset_dir: Path, trackers: str, outdir: Path | None, sequences: str, max_frames: int | None,
              no_effort: bool, valid_only: bool, nano_models: Path | None, contrib_python: Path | None,
              force: bool, quiet: bool, workers: int | None = None, ray_address: str | None = None) -> None:
    """Run trackers on a dataset (OPE from frame 1's ground truth) and print the paper-style
    table, the labelling-effort table and DroTrack's per-stage timing.

    DATASET_DIR: OTB/DTB70, UAV123, GOT-10k, LaSOT, <seq>/img + <seq>/<seq>.txt folders, a
    video with <name>_gt.txt, or a session ingested with --gt. Trackers that are not
    installed are listed as unavailable, never scored zero.

    \b
    Example:
      drotrack-annotate bench ../shared/data -t drotrack-angular,nano,csrt -o bench-out
    """
    from drotrack_annotate.bench import bench, format_report, write_outputs
    from drotrack_annotate.datasets import load_dataset

    names = [n.strip() for n in trackers.split(",") if n.strip()]
    if not names:
        raise InputError("--trackers: no tracker named")
    from drotrack_annotate.peers import tracker_names

    unknown = [n for n in names if n.lower() not in tracker_names()]
    if unknown:
        raise InputError(f"--trackers: unknown {', '.join(unknown)}; known: {', '.join(tracker_names())}")
    if outdir is not None and outdir.exists() and any(outdir.iterdir()) and not force:
        raise InputError(f"{outdir}: already exists and is not empty (use --force to write into it)")
    seqs = load_dataset(dataset_dir, [s.strip() for s in sequences.split(",") if s.strip()] or None)
    if max_frames:
        seqs = [s.truncated(max_frames) for s in seqs]

    bar = None
    progress = None
    if not quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(names) * len(seqs) * (1 if no_effort else 2), unit="run", file=sys.stderr)

        def progress(done: int, total: int, label: str) -> None:
            bar.set_postfix_str(label[:40])
            bar.update(done - bar.n)

    try:
        if workers not in (None, 1) or ray_address:  # (tracker, sequence) pairs as Ray tasks
            res = cmd_project.bench_workers(seqs, names, workers=workers, ray_address=ray_address, progress=progress,
                                            per_pair=1 if no_effort else 2, nano_dir=nano_models, contrib_python=contrib_python,
                                            effort=not no_effort, valid_only=valid_only)
        else:
            res = bench(seqs, names, nano_dir=nano_models, contrib_python=contrib_python, effort=not no_effort,
                        valid_only=valid_only, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    click.echo(format_report(res))
    if outdir is not None:
        written = write_outputs(res, outdir)
        click.echo(f"\nwrote {len(written)} files to {outdir}/ (success.png, precision.png, results.csv, results.json)")
