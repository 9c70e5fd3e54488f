"""``export`` and ``import``: ground truth out of a session, and into one."""

from __future__ import annotations

from pathlib import Path

import click

from drotrack_annotate.cli.app import main
from drotrack_annotate.project import is_project
from drotrack_annotate.export import FORMATS, export_session, import_into_session
from drotrack_annotate.formats import ReadOptions

_FORMAT = click.Choice(sorted(FORMATS), case_sensitive=False)


def _formats_help() -> str:
    return "; ".join(f"{s.name}: {s.title}" for s in FORMATS.values())


def _losses_epilog() -> str:
    lines = [f"  {s.name:<7} {s.lost}" for s in FORMATS.values() if s.name != "dtb70"]
    return "\b\nWhat each format cannot say (lost on export):\n" + "\n".join(lines)


@main.command("export", epilog=_losses_epilog())
@click.argument("session", type=click.Path(path_type=Path))
@click.option("-f", "--format", "fmt", required=True, type=_FORMAT, help=f"Output format ({_formats_help()}).")
@click.option("-o", "--output", "out", required=True, type=click.Path(path_type=Path),
              help="Output file (uav123 .txt, cvat / cvat_images .xml, coco .json; with --with-frames those "
                   "write a folder) or dataset / sequence folder (the others).")
@click.option("--track", "track_ids", type=int, multiple=True,
              help="Export only this track (repeat for several in the multi-object formats); one-object formats "
                   "(uav123/otb/got10k/lasot) need it when the session has several tracks.")
@click.option("--only-reviewed", is_flag=True,
              help="Keep only frames a reviewer corrected or accepted (and imported ground truth); "
                   "the others are written as absent or left out, as the format allows.")
@click.option("--with-frames", is_flag=True,
              help="Also write the session's JPEG frames, unchanged ("
                   + ", ".join(s.name for s in FORMATS.values() if s.frames)
                   + "); coco and cvat then write a folder: the annotations and images/.")
@click.option("--label-map", metavar="NAME=ID,...|FILE",
              help="Class ids for mot, coco and yolo: NAME=ID pairs, or a file "
                   "of NAME=ID lines. Default: mot writes every track as class 1 (what TrackEval scores), "
                   "coco numbers labels from 1 and yolo from 0 in sorted name order.")
@click.option("--val-fraction", type=float, default=None,
              help="yolo: the last fraction of the labelled frames, as one block, is the val split "
                   "(default 0.2; 0: one split, used for both).")
@click.option("--decimals", type=click.IntRange(0, 10), default=4, show_default=True,
              help="Decimals of pixel coordinates in text formats.")
@click.option("--force", is_flag=True, help="Overwrite existing output files.")
def export_cmd(session: Path, fmt: str, out: Path, track_ids: tuple[int, ...], only_reviewed: bool,
               with_frames: bool, label_map: str | None, val_fraction: float | None, decimals: int,
               force: bool) -> None:
    """Write the ground truth of SESSION in a dataset toolkit's format.

    Unreviewed tracker proposals are exported too unless --only-reviewed; a warning on
    stderr says how many there are.

    \b
    Examples:
      drotrack-annotate export gull2.session --format dtb70 -o out/Gull2 --with-frames
      drotrack-annotate export gull2.session --format cvat -o gull2.xml --only-reviewed
      drotrack-annotate export gull2.session --format uav123 --track 2 -o gull2.txt
      drotrack-annotate export clip.session --format mot --track 1 --track 3 -o out/CLIP-01
      drotrack-annotate export clip.session --format coco -o out/clip --with-frames --label-map car=1,person=2
      drotrack-annotate export uav123.project --format got10k -o out/val   (the toolkit's dataset layout)
    """
    if is_project(session):
        from drotrack_annotate.cli.cmd_project import export_project

        return export_project(session, fmt, out, track_ids=track_ids, only_reviewed=only_reviewed, decimals=decimals, force=force)
    from drotrack_annotate.session import Session

    s = Session.open(session, read_only=True, autosave_s=None)
    try:
        summary = export_session(s, fmt, out, track_id=track_ids, reviewed_only=only_reviewed,
                                 force=force, with_frames=with_frames, decimals=decimals,
                                 label_map=label_map, val_fraction=val_fraction)
    finally:
        s.close()
    tracks = ", ".join(str(t) for t in summary.tracks)
    frames_note = f", {summary.frames} frames" + (" with JPEGs" if with_frames else "")
    plural = "s" if len(summary.tracks) > 1 else ""
    click.echo(f"{summary.path}: {summary.format}, track{plural} {tracks}, {summary.boxes} boxes{frames_note}")
    for p in summary.written:
        if summary.path not in (p, *p.parents):
            click.echo(f"{p}: updated (the dataset's list of sequences)")
    if (dropped := summary.dropped_warning()) is not None:
        click.echo(dropped, err=True)
    for note in summary.notes:
        click.echo(note, err=True)
    if only_reviewed and summary.left_out:
        how = FORMATS[summary.format].keeps[None]
        what = "written as absent" if how is not None else "left out"
        click.echo(f"note: {summary.left_out} unreviewed frames {what} (--only-reviewed)", err=True)
    elif summary.unreviewed_total:
        per = ", ".join(f"track {tid}: {n}" for tid, n in summary.unreviewed if n)
        click.echo(
            f"warning: {summary.unreviewed_total} of {summary.frames * len(summary.tracks)} frames are "
            f"unreviewed tracker proposals ({per}); --only-reviewed leaves them out",
            err=True,
        )


@main.command("import")
@click.argument("session", type=click.Path(path_type=Path))
@click.argument("path", type=click.Path(path_type=Path))
@click.option("-f", "--format", "fmt", type=_FORMAT, help="Input format (default: guessed from the layout).")
@click.option("--track", "track_id", type=int, help="Import into this existing track (default: new tracks).")
@click.option("--from-track", type=int, help="Take only this track id of a multi-object file.")
@click.option("--label", help="Label of the new track(s) (default: the file's class name).")
@click.option("--reviewer", help="Name recorded with the import (default: your user name).")
@click.option("--as", "as_", type=click.Choice(["ground-truth", "proposals"]), default="ground-truth",
              show_default=True,
              help="proposals: the file is tracker output to review (stored as proposals, not ground truth).")
@click.option("--interpolated", type=click.Choice(["proposals", "skip"]), default="proposals", show_default=True,
              help="cvat: boxes CVAT interpolated or held (keyframe=\"0\", and frames between keyframes) "
                   "become proposals to review, or are skipped; only keyframes are imported ground truth.")
@click.option("--zero-based/--one-based", "zero_based", default=None,
              help="mot: pixel coordinates are 0-based (datumaro's and CVAT's MOT writers) or 1-based "
                   "(MOTChallenge). Default: 0-based for a folder with gt/labels.txt and no seqinfo.ini "
                   "(what datumaro and CVAT write), else 1-based.")
@click.option("--link-iou", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.5, show_default=True,
              help="Boxes without track ids (yolo, coco without track_id, mot id -1, cvat for images) "
                   "are linked into tracks when a box overlaps the track's last box (at most 5 frames "
                   "back) with at least this IoU; one class with one box per frame is one track.")
def import_cmd(session: Path, path: Path, fmt: str | None, track_id: int | None, from_track: int | None,
               label: str | None, reviewer: str | None, as_: str, interpolated: str, zero_based: bool | None,
               link_iou: float) -> None:
    """Import ground truth (or, with --as proposals, tracker output) from PATH into SESSION.

    Frames the file says nothing about keep what the session had.

    \b
    Examples:
      drotrack-annotate import gull2.session DTB70/Gull2/Gull2.txt --format uav123 --label gull
      drotrack-annotate import clip.session annotations.xml --format cvat --from-track 3 --track 1
      drotrack-annotate import clip.session tracker-out/ --format mot --as proposals
    """
    from drotrack_annotate.session import Session

    opts = ReadOptions(zero_based=zero_based, link_iou=link_iou)
    with Session.open(session) as s:
        summary = import_into_session(s, fmt, path, track_id=track_id, from_track=from_track, label=label,
                                      reviewer=reviewer, as_proposals=as_ == "proposals",
                                      interpolated=interpolated, opts=opts)
    for t in summary.tracks:
        what = "imported as proposals" if summary.as_proposals else "imported"
        absent = f", {t.absent} frames absent" if t.absent else ""
        props = f" ({t.proposals} interpolated boxes as proposals)" if t.proposals and not summary.as_proposals else ""
        click.echo(f"{session}: track {t.track_id} ({t.label}): {t.boxes} boxes {what}{props}{absent} "
                   f"from {path} ({summary.format})")
