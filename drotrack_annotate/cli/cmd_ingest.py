"""``ingest`` and ``info``: build a session from a video or frame folder, and describe one."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import IO, Any

import click
from tqdm import tqdm

from drotrack_annotate.cli import cmd_project
from drotrack_annotate.cli.app import main
from drotrack_annotate.ingest import ingest, session_info
from drotrack_annotate.limits import DEFAULT_MAX_PIXELS, FPS_MAX, FPS_MIN, MAX_PIXELS_ENV
from drotrack_annotate.testhooks import pause_point


def progress_bar(total: int, quiet: bool, desc: str, file: IO[str] | None = None) -> tuple[tqdm, Any]:
    """A tqdm bar (frames/s, ETA) on stderr + its ``progress(done, total)`` callback.

    Silent with ``quiet`` or when the stream is not a terminal (logs, pipes, CI).
    """
    out = file if file is not None else sys.stderr
    bar = tqdm(total=total or None, unit="frame", desc=desc, disable=quiet or not out.isatty(),
               dynamic_ncols=True, leave=False, file=out)

    def update(done: int, total_now: int) -> None:
        if total_now and bar.total != max(total_now, done):
            bar.total = max(total_now, done)  # a video's estimated count can be short
        bar.update(done - bar.n)
        pause_point(done)

    return bar, update


@main.command("ingest")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("-o", "--output", "session", required=True, type=click.Path(path_type=Path),
              help="Session folder to create (holds frames.mcap).")
@click.option("--gt", type=click.Path(path_type=Path),
              help="Ground truth to import: 1-based x,y,w,h per frame (UAV123/OTB/DTB70), NaN = absent.")
@click.option("--fps", type=click.FloatRange(min=FPS_MIN, max=FPS_MAX),
              help=f"Frame rate, {FPS_MIN:g}..{FPS_MAX:g} (image folders: default 30; videos: overrides the container's).")
@click.option("--max-pixels", type=click.IntRange(min=1), default=None,
              help=f"Refuse frames larger than this many pixels (width x height), checked from each "
                   f"image's header before decoding [default: {DEFAULT_MAX_PIXELS:,}, 8K fits; or "
                   f"${MAX_PIXELS_ENV}, which every command honours when it opens the session].")
@click.option("--quality", type=click.IntRange(1, 100), default=90, show_default=True,
              help="JPEG quality for frames that are not JPEG already (JPEG input is stored as is).")
@click.option("--force", is_flag=True, help="Replace an existing session (only once the new one is complete).")
@click.option("--discard-labels", is_flag=True,
              help="With --force: also replace a session that holds labels, runs or edits (they are deleted).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
@cmd_project.ingest_options
def ingest_cmd(source: Path, session: Path, gt: Path | None, fps: float | None, max_pixels: int | None, quality: int,
               force: bool, discard_labels: bool, quiet: bool, **project_opts: Any) -> None:
    """Create session folder SESSION from SOURCE: a video file or a folder of frames.

    \b
    Examples:
      drotrack-annotate ingest clip.mp4 -o clip.session
      drotrack-annotate ingest DTB70/Gull2 --gt DTB70/Gull2/Gull2.txt -o gull2.session
      drotrack-annotate ingest UAV123 -o uav123.project --project --workers 2   (one session per clip)
    """
    if cmd_project.ingest_hook(source, session, quality=quality, fps=fps, quiet=quiet, gt=gt, force=force, **project_opts):
        return
    bar, update = progress_bar(0, quiet, "ingest")
    try:
        info = ingest(source, session, gt=gt, quality=quality, fps=fps, force=force, discard_labels=discard_labels,
                      progress=update, max_pixels=max_pixels)
    finally:
        bar.close()
    gt_note = f", ground truth from {gt}" if gt is not None else ""
    click.echo(f"{session}: {info.frame_count} frames {info.width}x{info.height} at {info.fps:g} fps{gt_note}")


def format_info(d: dict[str, Any], indent: int = 0) -> str:
    """Aligned ``key: value`` lines; nested dicts indented (any key other modules add shows up)."""
    width = max((len(str(k)) for k in d), default=0)
    lines = []
    for k, v in d.items():
        pad = " " * indent
        if isinstance(v, dict):
            lines.append(f"{pad}{k}:")
            lines.append(format_info(v, indent + 2) if v else f"{pad}  (none)")
        else:
            lines.append(f"{pad}{str(k) + ':':<{width + 1}} {'-' if v is None else v}")
    return "\n".join(lines)


@main.command("info")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def info_cmd(session: Path, as_json: bool) -> None:
    """Describe SESSION: frames, resolution, fps, topics with message counts, source.

    \b
    Example:
      drotrack-annotate info clip.session --json
      drotrack-annotate info uav123.project          (a table of its sessions)
    """
    if cmd_project.is_project(session):
        return cmd_project.info_project(session, as_json)
    d = session_info(session)
    from drotrack_annotate.session import labelling_info  # tracks, keyframes, runs, review counts

    d["labelling"] = labelling_info(session)
    click.echo(json.dumps(d) if as_json else format_info(d))
