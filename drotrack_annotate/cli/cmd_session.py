"""``queue`` (frames most likely wrong first) and the session side of ``track``.

``track_session`` is what ``drotrack-annotate track SESSION`` runs when its argument is a
session folder (``cli/cmd_track.py`` calls it), so the tracking logic lives in one place.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click
from tqdm import tqdm

from drotrack_annotate import boxio
from drotrack_annotate.cli.app import main
from drotrack_annotate.project import is_project
from drotrack_annotate.errors import InputError
from drotrack_annotate.fileio import check_output_path
from drotrack_annotate.params import DEFAULT_PRESET
from drotrack_annotate.session import NothingToTrack, Session
from drotrack_annotate.testhooks import pause_point
from drotrack_annotate.types import TrackStatus


@main.command("queue")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("--track", "track_id", type=int, help="Only this track (default: every track).")
@click.option("-n", "count", type=click.IntRange(min=1), default=20, show_default=True, help="How many frames.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list.")
def queue_cmd(session: Path, track_id: int | None, count: int, as_json: bool) -> None:
    """Print the N frames of SESSION most likely to be wrong, worst first, with the reasons.

    Frame numbers are 0-based, like the review UI's frame slider and ``track --from`` (row
    N+1 of a 1-based box file). Reviewed frames (keyframes) never appear.

    \b
    Examples:
      drotrack-annotate queue gull2.session -n 10
      drotrack-annotate queue gull2.session --track 1 --json
      drotrack-annotate queue uav123.project -n 50   (across its sessions)
    """
    if is_project(session):
        from drotrack_annotate.cli.cmd_project import queue_project

        return queue_project(session, count, as_json)
    with Session.open(session, read_only=True, autosave_s=None) as s:
        items = s.queue(track_id, n=count)
    if as_json:
        click.echo(json.dumps([{"track": it.track_id, "frame": it.frame, "score": it.score, "reasons": list(it.reasons)} for it in items]))
        return
    if not items:
        click.echo("nothing to review: no unreviewed proposal looks suspicious")
        return
    click.echo(f"{'rank':>4}  {'track':>5}  {'frame':>6}  {'score':>6}  reasons")
    for k, it in enumerate(items, 1):
        click.echo(f"{k:>4}  {it.track_id:>5}  {it.frame:>6}  {it.score:>6.3f}  {'; '.join(it.reasons)}")


def _bar(desc: str, quiet: bool) -> tuple[tqdm, Any]:
    bar = tqdm(desc=desc, unit="frame", disable=quiet or not sys.stderr.isatty(), dynamic_ncols=True, leave=False)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)
        pause_point(done)

    return bar, update


def track_session(
    session: Path,
    *,
    track_id: int | None = None,
    from_frame: int | None = None,
    preset: str = DEFAULT_PRESET,
    direction: str = "forward",
    box_text: str | None = None,
    gt: Path | None = None,
    label: str = "object",
    output: Path | None = None,
    force: bool = False,
    quiet: bool = False,
    reviewer: str | None = None,
    replace_imported: bool = False,
    params: Any = None,
    weights: Path | None = None,
    nano_dir: Path | None = None,
) -> list[str]:
    """Run DroTrack over a session's track and store the run(s); returns the run ids.

    * ``box_text`` (1-based ``x,y,w,h``) or ``gt`` (a box file): a new track, initialised on
      ``from_frame`` (default 0) with that box as a keyframe.
    * otherwise an existing track (``track_id``, or the only one): from ``from_frame`` if
      given (its box), else from every keyframe up to the next one, so the whole track gets
      proposals.

    Imported labels (``ingest --gt``) stay in front of the new proposals unless
    ``replace_imported``; the proposals are in the run either way (compare them with
    ``queue``, which flags imported boxes a confident tracker disagrees with).
    ``output``: also write the track's resolved boxes as a 1-based x,y,w,h file (NaN where
    absent). Ctrl-C finishes the current run with what was proposed and saves the session.
    """
    if box_text is not None and gt is not None:
        raise InputError("give --box or --gt, not both")
    if output is not None:
        check_output_path(output, force)
    run_ids: list[str] = []
    factory = None
    with Session.open(session, autosave_s=None) as s:
        if weights is not None or nano_dir is not None:
            from drotrack_annotate.tracker.engines import make_engine

            fps = s.info.fps  # as Session.retrack's own factory: the session's frame rate
            factory = lambda: make_engine(preset, params=params, weights=weights, nano_dir=nano_dir, fps=fps)  # noqa: E731
        n = len(s)
        if from_frame is not None and not 0 <= from_frame < n:
            raise InputError(f"--from {from_frame}: out of range 0..{n - 1}")
        if box_text is not None or gt is not None:
            start = 0 if from_frame is None else from_frame
            if gt is not None:
                boxes = boxio.read_boxes(gt, expected=n)
                if from_frame is None:
                    # Like `track VIDEO --gt`: start on the file's first valid row.
                    start = next((i for i, b in enumerate(boxes) if b is not None), -1)
                    if start < 0:
                        raise InputError(f"{gt}: no valid box in the file (every row is NaN)")
                init = boxes[start]
                if init is None:
                    raise InputError(f"{gt}: frame {start} is absent (NaN); pick another --from")
            else:
                init = boxio.parse_box(box_text)  # type: ignore[arg-type]
            init.validate_in_frame(s.info.width, s.info.height)  # before creating a track
            # Also before creating it: a retry must not leave one empty track per attempt.
            room = {"forward": start < n - 1, "backward": start > 0, "both": n > 1}[direction]
            if not room:
                raise NothingToTrack(f"{session}: nothing to track {direction} from frame {start} of {n}")
            if track_id is None:
                track_id = s.add_track(label, reviewer=reviewer)
            s.set_box(track_id, start, init, reviewer=reviewer)
            starts = [(start, direction)]
        else:
            tracks = s.tracks()
            if track_id is None:
                if not tracks:
                    raise InputError(f"{session}: no track yet; give --box X,Y,W,H or --gt FILE to start one")
                if len(tracks) > 1:
                    raise InputError(f"{session}: {len(tracks)} tracks; pick one with --track ({', '.join(str(t.track_id) for t in tracks)})")
                track_id = tracks[0].track_id
            if from_frame is not None:
                starts = [(from_frame, direction)]
            else:
                starts = _keyframe_starts(s, track_id, direction)
        for start, d in starts:
            bar, update = _bar(f"track {track_id} from {start}", quiet)
            try:
                rid = s.retrack(
                    track_id, start, preset=preset, direction=d, progress=update, reviewer=reviewer,
                    replace_imported=replace_imported, params=params, tracker_factory=factory,
                )
            except NothingToTrack as e:
                if len(starts) == 1:
                    raise
                click.echo(f"skipped: {e}", err=True)
                continue
            finally:
                bar.close()
            run_ids.append(rid)
            click.echo(_run_line(s, track_id, rid))
        if output is not None:
            boxio.write_boxes(output, [lab.box for lab in s.labels(track_id)])
            click.echo(f"wrote {output}")
        summ = next(t for t in s.summary()["tracks"] if t["track_id"] == track_id)
        click.echo(
            f"{session}: track {track_id} ({summ['label']}): {summ['proposed']} proposed, {summ['imported']} imported, "
            f"{summ['reviewed']} reviewed of {n} frames; `drotrack-annotate queue {session}` lists what to check first"
        )
    return run_ids


def _keyframe_starts(s: Session, track_id: int, direction: str) -> list[tuple[int, str]]:
    """Start frames covering the track once: every keyframe with a box (``both``: every
    other one, each run covering the spans on both of its sides)."""
    keys = [k for k in s.keyframes(track_id) if s.label(track_id, k).box is not None]
    if not keys:
        first = next((lab.frame for lab in s.labels(track_id) if lab.box is not None), None)
        if first is None:
            raise InputError(f"{s.root}: track {track_id} has no box to start from; give --box or draw one in the review UI")
        return [(first, direction)]
    if direction != "both":
        return [(k, direction) for k in keys]
    out = [(k, "both") for k in keys[::2]]
    if len(keys) % 2 == 0:
        out.append((keys[-1], "forward"))  # its right-hand span is nobody else's
    return out


def _run_line(s: Session, track_id: int, run_id: str) -> str:
    info = next(r for r in s.runs(track_id) if r.run_id == run_id)
    # From the proposals the run just stored in the session, not by decoding the run file: a
    # 10k-frame run's diagnostics are ~100 MiB of Python objects (track's memory must stay flat).
    span = range(info.span[0], info.span[1] + 1)
    props = [p for p in (s.proposal(track_id, f) for f in span) if p is not None and p.run_id == run_id]
    confs = [p.confidence for p in props if p.confidence is not None]
    lost = sum(1 for p in props if p.status is TrackStatus.LOST)
    mean = sum(confs) / len(confs) if confs else float("nan")
    note = " (cancelled)" if info.cancelled else ""
    return (
        f"run {run_id}: {info.direction} from frame {info.from_frame}, frames {info.span[0]}-{info.span[1]}, "
        f"{info.frames} proposals, {lost} lost, mean confidence {mean:.2f}, preset {info.preset}{note}"
    )
