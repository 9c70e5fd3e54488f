"""Ground-truth export and import: the format registry, and the glue to sessions.

Each format lives in :mod:`drotrack_annotate.formats` as a pair of pure functions,
``write_<fmt>(tracks, info, out, ...)`` and ``read_<fmt>(path, info) -> ReadResult``, over the
neutral :class:`~drotrack_annotate.formats.LabelTrack`. This module knows which formats hold
one object or many, what each can say about a frame (:attr:`FormatSpec.keeps`), and how to
take tracks out of (and put them into) a :class:`~drotrack_annotate.session.Session`.

What each format keeps of a frame's state (``keeps[state]`` is what reads back):

========  =======  ========  ======  ===========  ==========
format    present  occluded  absent  out_of_view  unreviewed
========  =======  ========  ======  ===========  ==========
uav123    present  present   absent  absent       absent (NaN row)
otb       present  present   absent  absent       absent (NaN row)
got10k    present  occluded  absent  absent       absent (absence 1)
lasot     present  present   absent  out_of_view  absent (full_occlusion 1)
mot       present  occluded  absent  absent       absent (no row)
cvat      present  occluded  absent  absent       left out: CVAT interpolates
coco      present  occluded  absent  absent       no image on that frame
yolo      present  present   absent  absent       no label file on that frame
========  =======  ========  ======  ===========  ==========
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.formats import (
    LabelTrack,
    ReadResult,
    coco,
    cvat,
    got10k,
    kind,
    lasot,
    mot,
    otb,
    uav123,
    unknown,
    visible_box,
    yolo,
)
from drotrack_annotate.types import BoxSource, FrameLabel, FrameState, SequenceInfo

if TYPE_CHECKING:
    from drotrack_annotate.session import Session

P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW


@dataclass(frozen=True, slots=True)
class FormatSpec:
    """One ground-truth format: how to write and read it, and what it can carry."""

    name: str
    title: str
    multi_track: bool  # holds several objects (else ``--track`` picks one)
    folder: bool  # the output is a folder (else one file)
    suffix: str  # the output file's suffix (file formats), for messages
    frames: bool  # ``--with-frames`` is supported
    write: Callable[..., list[Path]]
    read: Callable[[Path, SequenceInfo | None], ReadResult]
    #: written state -> the state read back (None: unknown / unreviewed frames)
    keeps: dict[FrameState | None, FrameState | None]
    lost: str  # what the format cannot say, for help and docs


FORMATS: dict[str, FormatSpec] = {
    s.name: s
    for s in (
        FormatSpec("uav123", "UAV123 <seq>.txt", False, False, ".txt", False, uav123.write_uav123,
                   uav123.read_uav123, {P: P, O: P, A: A, V: A, None: A},
                   "occluded (reads back present), out-of-view vs absent"),
        FormatSpec("otb", "OTB / DTB70 <seq>/groundtruth_rect.txt", False, True, "", True, otb.write_otb,
                   otb.read_otb, {P: P, O: P, A: A, V: A, None: A},
                   "occluded (reads back present), out-of-view vs absent"),
        FormatSpec("dtb70", "DTB70 (same as otb)", False, True, "", True, otb.write_otb, otb.read_otb,
                   {P: P, O: P, A: A, V: A, None: A}, "occluded, out-of-view vs absent"),
        FormatSpec("got10k", "GOT-10k sequence folder", False, True, "", True, got10k.write_got10k,
                   got10k.read_got10k, {P: P, O: O, A: A, V: A, None: A},
                   "out-of-view vs absent, the occlusion level (partly hidden is written as cover 4)"),
        FormatSpec("lasot", "LaSOT sequence folder", False, True, "", True, lasot.write_lasot,
                   lasot.read_lasot, {P: P, O: P, A: A, V: V, None: A},
                   "occluded (no partial-occlusion flag: reads back present)"),
        FormatSpec("mot", "MOTChallenge gt/gt.txt + seqinfo.ini", True, True, "", True, mot.write_mot,
                   mot.read_mot, {P: P, O: O, A: A, V: A, None: A},
                   "out-of-view vs absent, the visible ratio (partly hidden is written as 0.5)"),
        FormatSpec("cvat", "CVAT for video 1.1 XML", True, False, ".xml", False, cvat.write_cvat,
                   cvat.read_cvat, {P: P, O: O, A: A, V: A, None: None},
                   "out-of-view vs absent (both outside=1)"),
        FormatSpec("coco", "COCO JSON", True, False, ".json", False, coco.write_coco, coco.read_coco,
                   {P: P, O: O, A: A, V: A, None: None}, "out-of-view vs absent"),
        FormatSpec("yolo", "YOLO labels/ + data.yaml", True, True, "", True, yolo.write_yolo,
                   yolo.read_yolo, {P: P, O: P, A: A, V: A, None: None},
                   "occluded, out-of-view vs absent, track ids (one track per class on import)"),
    )
}  # fmt: skip


def spec(fmt: str) -> FormatSpec:
    try:
        return FORMATS[fmt.lower()]
    except KeyError:
        raise InputError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})") from None


# -- pure helpers over tracks --------------------------------------------------------------
def is_trusted(lab: FrameLabel) -> bool:
    """A frame ``--only-reviewed`` keeps: a reviewer corrected or accepted it, or it is
    imported ground truth (it came reviewed from its dataset)."""
    return lab.source.is_reviewed or lab.source is BoxSource.IMPORTED


def is_unreviewed_proposal(lab: FrameLabel) -> bool:
    """Tracker output (or interpolation) nobody has looked at yet."""
    return lab.source in (BoxSource.PROPOSAL, BoxSource.INTERPOLATED)


def only_reviewed(track: LabelTrack) -> LabelTrack:
    """The track with every frame that is not :func:`is_trusted` turned to unknown."""
    return LabelTrack(
        track.track_id, track.label, tuple(lab if is_trusted(lab) else unknown(lab.frame) for lab in track.labels)
    )


def select_tracks(
    tracks: Sequence[LabelTrack], fmt: FormatSpec, track_id: int | Sequence[int] | None
) -> list[LabelTrack]:
    """The tracks to export: the ``track_id`` one(s), or all (one-object formats need one)."""
    ids = ", ".join(f"{t.track_id} ({t.label})" for t in tracks) or "none"
    if not tracks:
        raise InputError("the session has no tracks to export")
    wanted = [track_id] if isinstance(track_id, int) else list(track_id or [])
    if wanted:
        by_id = {t.track_id: t for t in tracks}
        missing = [str(i) for i in wanted if i not in by_id]
        if missing:
            raise InputError(f"no track {', '.join(missing)} (tracks: {ids})")
        chosen = [by_id[i] for i in dict.fromkeys(wanted)]
    else:
        chosen = list(tracks)
    if not fmt.multi_track and len(chosen) > 1:
        raise InputError(f"the {fmt.name} format holds one object: choose one with --track ID (tracks: {ids})")
    return chosen


@dataclass(frozen=True, slots=True)
class ExportSummary:
    format: str
    path: Path
    written: tuple[Path, ...]  # the files / folders written
    tracks: tuple[int, ...]
    frames: int
    boxes: int  # visible boxes written (with --only-reviewed: on the kept frames)
    unreviewed: tuple[tuple[int, int], ...]  # (track id, frames still unreviewed proposals)
    left_out: int  # frames --only-reviewed turned to unknown

    @property
    def unreviewed_total(self) -> int:
        return sum(n for _, n in self.unreviewed)


def export_tracks(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    fmt: str,
    out: Path | str,
    *,
    track_id: int | Sequence[int] | None = None,
    reviewed_only: bool = False,
    force: bool = False,
    frames: Callable[[int], bytes] | None = None,
    decimals: int = 4,
) -> ExportSummary:
    """Write ``tracks`` in format ``fmt`` to ``out`` (a file or a folder, per format)."""
    f = spec(fmt)
    out = Path(out)
    if frames is not None and not f.frames:
        with_frames = ", ".join(s.name for s in FORMATS.values() if s.frames)
        raise InputError(f"--with-frames: the {f.name} format has no frames folder (formats with one: {with_frames})")
    if not 0 <= decimals <= 10:
        raise InputError(f"decimals must be 0..10, got {decimals}")
    chosen = select_tracks(tracks, f, track_id)
    unreviewed = tuple((t.track_id, sum(map(is_unreviewed_proposal, t.labels))) for t in chosen)
    if not f.folder and out.is_dir():
        out = out / default_file_name(f, info)
    left_out = 0
    if reviewed_only:
        left_out = sum(not is_trusted(lab) and kind(lab) is not None for t in chosen for lab in t.labels)
        chosen = [only_reviewed(t) for t in chosen]
    kw: dict[str, Any] = {"force": force, "decimals": decimals}
    if f.frames:
        kw["frames"] = frames
    written = f.write(chosen, info, out, **kw)
    boxes = sum(kind(lab) in (P, O) for t in chosen for lab in t.labels)
    return ExportSummary(f.name, out, tuple(written), tuple(t.track_id for t in chosen), info.frame_count,
                         boxes, unreviewed, left_out)  # fmt: skip


def default_file_name(f: FormatSpec, info: SequenceInfo) -> str:
    """The file a one-file format writes when ``-o`` is a folder, named as its tool names it."""
    return {"uav123": f"{info.name or 'sequence'}.txt", "cvat": "annotations.xml",
            "coco": "instances_default.json"}[f.name]  # fmt: skip


def session_tracks(session: Session) -> list[LabelTrack]:
    """Every track of a session as neutral values (one label per frame)."""
    return [LabelTrack(t.track_id, t.label, tuple(session.labels(t.track_id))) for t in session.tracks()]


def export_session(
    session: Session,
    fmt: str,
    out: Path | str,
    *,
    track_id: int | Sequence[int] | None = None,
    reviewed_only: bool = False,
    force: bool = False,
    with_frames: bool = False,
    decimals: int = 4,
) -> ExportSummary:
    """Export a session's tracks; ``with_frames`` copies its stored JPEGs byte for byte."""
    frames = session.frames.jpeg if with_frames else None
    return export_tracks(session_tracks(session), session.info, fmt, out, track_id=track_id,
                         reviewed_only=reviewed_only, force=force, frames=frames, decimals=decimals)  # fmt: skip


# -- reading / import ----------------------------------------------------------------------
def detect_format(path: Path | str) -> str:
    """Guess a ground-truth file's or folder's format from its layout (for ``ingest --gt``)."""
    p = Path(path)
    if p.is_dir():
        checks = [
            ("mot", (p / "gt" / "gt.txt").exists()),
            ("got10k", (p / "groundtruth.txt").exists() and (p / "absence.label").exists()),
            ("lasot", (p / "groundtruth.txt").exists() and (p / "full_occlusion.txt").exists()),
            ("otb", (p / "groundtruth_rect.txt").exists() or any(p.glob("groundtruth_rect.*.txt"))),
            ("yolo", (p / "labels").is_dir() or (p / "obj_train_data").is_dir()),
            ("cvat", (p / "annotations.xml").exists()),
        ]
        for name, ok in checks:
            if ok:
                return name
        raise InputError(f"{p}: cannot tell the ground-truth format of this folder (use --format)")
    suffix = p.suffix.lower()
    if suffix == ".xml":
        return "cvat"
    if suffix == ".json":
        return "coco"
    if p.name == "gt.txt":
        return "mot"
    if p.name == "groundtruth.txt":
        return "got10k" if (p.parent / "absence.label").exists() else "lasot"
    if p.name.startswith("groundtruth_rect"):
        return "otb"
    if suffix == ".txt":
        return "uav123"
    raise InputError(f"{p}: cannot tell the ground-truth format of this file (use --format)")


def read_tracks(fmt: str | None, path: Path | str, info: SequenceInfo | None = None) -> ReadResult:
    """Read a ground-truth file/folder; ``fmt`` None detects it. ``info`` checks sizes/counts."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    return spec(fmt or detect_format(path)).read(path, info)


@dataclass(frozen=True, slots=True)
class ImportSummary:
    format: str
    path: Path
    tracks: tuple[tuple[int, str, int], ...]  # (session track id, label, frames imported)


def import_into_session(
    session: Session,
    fmt: str | None,
    path: Path | str,
    *,
    track_id: int | None = None,
    from_track: int | None = None,
    label: str | None = None,
    reviewer: str | None = None,
) -> ImportSummary:
    """Import a ground-truth file into ``session`` as IMPORTED labels.

    Without ``track_id`` every track of the file becomes a new session track (named
    ``label``, else the file's label). With ``track_id`` the labels go into that existing
    track, and the file must hold one track, or ``from_track`` must pick one. Frames the
    file says nothing about are left as they are.
    """
    path = Path(path)
    name = fmt or detect_format(path)
    result = read_tracks(name, path, session.info)
    tracks = list(result.tracks)
    if from_track is not None:
        tracks = [t for t in tracks if t.track_id == from_track]
        if not tracks:
            have = ", ".join(f"{t.track_id} ({t.label})" for t in result.tracks)
            raise InputError(f"{path}: no track {from_track} in the file (tracks: {have})")
    if track_id is not None:
        session.track(track_id)  # raises with the session's track ids
        if len(tracks) != 1:
            have = ", ".join(f"{t.track_id} ({t.label})" for t in tracks)
            raise InputError(f"{path}: holds {len(tracks)} tracks ({have}); pick one with --from-track ID")
    for t in tracks:
        # Before any track is added: a wrong file must not leave half an import behind.
        visible = [visible_box(lab) for lab in t.labels]
        where = f"{path}" + (f" (track {t.track_id})" if len(result.tracks) > 1 else "")
        boxio.check_in_frame(visible, session.info.width, session.info.height, where)
    done = []
    for t in tracks:
        labels = [lab for lab in t.labels if kind(lab) is not None]
        tid = track_id if track_id is not None else session.add_track(label or t.label, reviewer=reviewer)
        session.import_labels(tid, labels, reviewer=reviewer)
        done.append((tid, label or t.label, len(labels)))
    return ImportSummary(name, path, tuple(done))
