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
cvat_im.  present  occluded  absent  absent       no <image> on that frame
coco      present  occluded  absent  absent       no image on that frame
yolo      present  present   absent  absent       no label file on that frame
datumaro  present  occluded  absent  absent       no item on that frame
voc       present  occluded  absent  absent       no annotation file on that frame
========  =======  ========  ======  ===========  ==========

(``dtb70`` is ``otb`` with DTB70's frame names.) Export also refuses absurd boxes, applies a
label map to the formats with class ids, and says which states a format dropped; import
takes a file's interpolated boxes (CVAT's) as proposals, or everything with ``--as
proposals``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.formats import (
    LabelTrack,
    ReadOptions,
    ReadResult,
    coco,
    cvat,
    datumaro,
    got10k,
    kind,
    lasot,
    mot,
    otb,
    uav123,
    unknown,
    visible_box,
    voc,
    yolo,
)
from drotrack_annotate.formats._common import check_sane, parse_label_map, read_text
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
    class_ids: bool = False  # numbers its classes (``--label-map`` applies)
    split: bool = False  # has a train/val split (``--val-fraction`` applies)


FORMATS: dict[str, FormatSpec] = {
    s.name: s
    for s in (
        FormatSpec("uav123", "UAV123 <seq>.txt", False, False, ".txt", False, uav123.write_uav123,
                   uav123.read_uav123, {P: P, O: P, A: A, V: A, None: A},
                   "occluded (reads back present), out-of-view vs absent"),
        FormatSpec("otb", "OTB / DTB70 <seq>/groundtruth_rect.txt", False, True, "", True, otb.write_otb,
                   otb.read_otb, {P: P, O: P, A: A, V: A, None: A},
                   "occluded (reads back present), out-of-view vs absent"),
        FormatSpec("dtb70", "DTB70 (otb's layout, img/00001.jpg)", False, True, "", True, otb.write_dtb70, otb.read_otb,
                   {P: P, O: P, A: A, V: A, None: A}, "occluded, out-of-view vs absent"),
        FormatSpec("got10k", "GOT-10k sequence folder", False, True, "", True, got10k.write_got10k,
                   got10k.read_got10k, {P: P, O: O, A: A, V: A, None: A},
                   "out-of-view vs absent, the occlusion level (partly hidden is written as cover 4)"),
        FormatSpec("lasot", "LaSOT sequence folder", False, True, "", True, lasot.write_lasot,
                   lasot.read_lasot, {P: P, O: P, A: A, V: V, None: A},
                   "occluded (no partial-occlusion flag: reads back present)"),
        FormatSpec("mot", "MOTChallenge gt/gt.txt + seqinfo.ini", True, True, "", True, mot.write_mot,
                   mot.read_mot, {P: P, O: O, A: A, V: A, None: A},
                   "out-of-view vs absent, the visible ratio (partly hidden is written as 0.5)", class_ids=True),
        FormatSpec("cvat", "CVAT for video 1.1 XML", True, False, ".xml", True, cvat.write_cvat,
                   cvat.read_cvat, {P: P, O: O, A: A, V: A, None: None},
                   "out-of-view vs absent (both outside=1)"),
        FormatSpec("cvat_images", "CVAT for images 1.1 XML", True, False, ".xml", True, cvat.write_cvat_images,
                   cvat.read_cvat, {P: P, O: O, A: A, V: A, None: None},
                   "out-of-view vs absent, track ids (linked by IoU on import)"),
        FormatSpec("coco", "COCO JSON", True, False, ".json", True, coco.write_coco, coco.read_coco,
                   {P: P, O: O, A: A, V: A, None: None}, "out-of-view vs absent", class_ids=True),
        FormatSpec("yolo", "YOLO labels/ + data.yaml", True, True, "", True, yolo.write_yolo,
                   yolo.read_yolo, {P: P, O: P, A: A, V: A, None: None},
                   "occluded, out-of-view vs absent, track ids (linked by IoU on import)", class_ids=True,
                   split=True),
        FormatSpec("datumaro", "Datumaro annotations/default.json", True, True, "", True, datumaro.write_datumaro,
                   datumaro.read_datumaro, {P: P, O: O, A: A, V: A, None: None}, "out-of-view vs absent"),
        FormatSpec("voc", "Pascal VOC Annotations/ + ImageSets/Main/", True, True, "", True, voc.write_voc,
                   voc.read_voc, {P: P, O: O, A: A, V: A, None: None},
                   "out-of-view vs absent, track ids (linked by IoU on import)"),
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


_STATE_WORDS = {P: "plain boxes (present)", O: "occluded boxes", A: "absent", V: "out of view"}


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
    #: (state written, state it reads back as, frames): what the format could not say
    dropped: tuple[tuple[FrameState, FrameState | None, int], ...] = ()
    notes: tuple[str, ...] = ()  # other warnings (class ids merged, ...)

    @property
    def unreviewed_total(self) -> int:
        return sum(n for _, n in self.unreviewed)

    def dropped_warning(self) -> str | None:
        """One line naming each state the format dropped, or None."""
        if not self.dropped:
            return None
        parts = [
            f"{n} {st.value.replace('_', '-')} frame{'s' if n > 1 else ''} written as "
            f"{_STATE_WORDS[to] if to else 'nothing'}"
            for st, to, n in self.dropped
        ]
        return f"warning: {self.format} cannot say every state: " + "; ".join(parts)


def dropped_states(tracks: Sequence[LabelTrack], f: FormatSpec) -> tuple[tuple[FrameState, FrameState | None, int], ...]:
    """What the format turns each written state into, where it differs, with counts."""
    counts: dict[tuple[FrameState, FrameState | None], int] = {}
    for t in tracks:
        for lab in t.labels:
            k = kind(lab)
            if k is not None and f.keeps[k] is not k:
                counts[(k, f.keeps[k])] = counts.get((k, f.keeps[k]), 0) + 1
    return tuple((a, b, n) for (a, b), n in counts.items())


def label_map_arg(value: str | Path | Mapping[str, int] | None) -> dict[str, int] | None:
    """``--label-map``: ``NAME=ID,...``, or a file of ``NAME=ID`` lines."""
    if value is None or isinstance(value, Mapping):
        return dict(value) if value is not None else None
    p = Path(value)
    if "=" not in str(value) and p.is_file():
        return parse_label_map(read_text(p), str(p))
    if "=" not in str(value):
        raise InputError(f"--label-map {value}: no such file, and not NAME=ID,...")
    return parse_label_map(str(value))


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
    label_map: str | Path | Mapping[str, int] | None = None,
    val_fraction: float | None = None,
) -> ExportSummary:
    """Write ``tracks`` in format ``fmt`` to ``out`` (a file or a folder, per format)."""
    f = spec(fmt)
    out = Path(out)
    if frames is not None and not f.frames:
        with_frames = ", ".join(s.name for s in FORMATS.values() if s.frames)
        raise InputError(f"--with-frames: the {f.name} format has no frames folder (formats with one: {with_frames})")
    if not 0 <= decimals <= 10:
        raise InputError(f"decimals must be 0..10, got {decimals}")
    lmap = label_map_arg(label_map)
    if lmap is not None and not f.class_ids:
        users = ", ".join(s.name for s in FORMATS.values() if s.class_ids)
        raise InputError(f"--label-map: the {f.name} format has no class ids (formats with them: {users})")
    if val_fraction is not None and not f.split:
        raise InputError(f"--val-fraction: only the yolo format has a train/val split, not {f.name}")
    chosen = select_tracks(tracks, f, track_id)
    check_sane(chosen, info.width, info.height, "cannot export")
    unreviewed = tuple((t.track_id, sum(map(is_unreviewed_proposal, t.labels))) for t in chosen)
    if not f.folder and out.is_dir() and frames is None:
        out = out / default_file_name(f, info)
    elif not f.folder and frames is not None and out.suffix.lower() == f.suffix:
        raise InputError(f"--with-frames: the {f.name} export is then a folder (annotations and images/); "
                         f"give -o a folder, not {out.name}")  # fmt: skip
    left_out = 0
    if reviewed_only:
        left_out = sum(not is_trusted(lab) and kind(lab) is not None for t in chosen for lab in t.labels)
        chosen = [only_reviewed(t) for t in chosen]
    kw: dict[str, Any] = {"force": force, "decimals": decimals}
    if f.frames:
        kw["frames"] = frames
    if f.class_ids:
        kw["label_map"] = lmap
    if val_fraction is not None:
        kw["val_fraction"] = val_fraction
    written = f.write(chosen, info, out, **kw)
    boxes = sum(kind(lab) in (P, O) for t in chosen for lab in t.labels)
    notes = []
    if f.name == "mot" and lmap is None and len({t.label for t in chosen}) > 1:
        names = ", ".join(sorted({t.label for t in chosen}))
        notes.append(f"warning: mot: labels {names} are all written as class 1 (the class TrackEval scores); "
                     "give each its own id with --label-map NAME=ID,...")  # fmt: skip
    return ExportSummary(f.name, out, tuple(written), tuple(t.track_id for t in chosen), info.frame_count,
                         boxes, unreviewed, left_out, dropped_states(chosen, f), tuple(notes))  # fmt: skip


def default_file_name(f: FormatSpec, info: SequenceInfo) -> str:
    """The file a one-file format writes when ``-o`` is a folder, named as its tool names it."""
    return {"uav123": f"{info.name or 'sequence'}.txt", "cvat": "annotations.xml", "cvat_images": "annotations.xml",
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
    label_map: str | Path | Mapping[str, int] | None = None,
    val_fraction: float | None = None,
) -> ExportSummary:
    """Export a session's tracks; ``with_frames`` copies its stored JPEGs byte for byte."""
    frames = session.frames.jpeg if with_frames else None
    return export_tracks(session_tracks(session), session.info, fmt, out, track_id=track_id,
                         reviewed_only=reviewed_only, force=force, frames=frames, decimals=decimals,
                         label_map=label_map, val_fraction=val_fraction)  # fmt: skip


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
            ("datumaro", (p / "annotations").is_dir() and datumaro.is_datumaro(p)),
            ("coco", (p / "annotations").is_dir() and len(list((p / "annotations").glob("*.json"))) == 1),
            ("voc", (p / "Annotations").is_dir()),
        ]
        for name, ok in checks:
            if ok:
                return _cvat_variant(p / "annotations.xml") if name == "cvat" else name
        raise InputError(f"{p}: cannot tell the ground-truth format of this folder (use --format)")
    suffix = p.suffix.lower()
    if suffix == ".xml":
        return _cvat_variant(p)
    if suffix == ".json":
        return "datumaro" if datumaro.is_datumaro(p) else "coco"
    if p.name == "gt.txt":
        return "mot"
    if p.name == "groundtruth.txt":
        return "got10k" if (p.parent / "absence.label").exists() else "lasot"
    if p.name.startswith("groundtruth_rect"):
        return "otb"
    if suffix == ".txt":
        return "uav123"
    raise InputError(f"{p}: cannot tell the ground-truth format of this file (use --format)")


def _cvat_variant(p: Path) -> str:
    """``cvat_images`` when the XML holds ``<image>`` elements before any ``<track>``."""
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            head = fh.read(1 << 20)
    except OSError:
        return "cvat"
    img, trk = head.find("<image "), head.find("<track ")
    return "cvat_images" if img >= 0 and (trk < 0 or img < trk) else "cvat"


def read_tracks(
    fmt: str | None, path: Path | str, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()
) -> ReadResult:
    """Read a ground-truth file/folder; ``fmt`` None detects it. ``info`` checks sizes/counts."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    return spec(fmt or detect_format(path)).read(path, info, opts)


@dataclass(frozen=True, slots=True)
class ImportedTrack:
    track_id: int  # the session's track
    label: str
    boxes: int  # boxes stored as imported ground truth (with --as proposals: as proposals)
    absent: int  # frames stored as absent / out of view (likewise)
    proposals: int  # boxes stored as proposals (interpolated ones, or all with --as proposals)


@dataclass(frozen=True, slots=True)
class ImportSummary:
    format: str
    path: Path
    tracks: tuple[ImportedTrack, ...]
    as_proposals: bool = False


def _as_proposal(lab: FrameLabel) -> FrameLabel:
    return FrameLabel(lab.frame, lab.box, lab.state, BoxSource.PROPOSAL)


def import_into_session(
    session: Session,
    fmt: str | None,
    path: Path | str,
    *,
    track_id: int | None = None,
    from_track: int | None = None,
    label: str | None = None,
    reviewer: str | None = None,
    as_proposals: bool = False,
    interpolated: str = "proposals",
    opts: ReadOptions = ReadOptions(),
) -> ImportSummary:
    """Import a ground-truth file into ``session``.

    Boxes the file states become IMPORTED labels; boxes the file only derives (CVAT's
    interpolated, non-keyframe boxes) become proposals to review (``interpolated="skip"``
    leaves them out). ``as_proposals`` stores everything as proposals instead (tracker
    output to review). Without ``track_id`` every track of the file becomes a new session
    track (named ``label``, else the file's label). With ``track_id`` the labels go into
    that existing track, and the file must hold one track, or ``from_track`` must pick one.
    Frames the file says nothing about are left as they are.
    """
    if interpolated not in ("proposals", "skip"):
        raise InputError(f"--interpolated must be proposals or skip, got {interpolated!r}")
    path = Path(path)
    name = fmt or detect_format(path)
    if opts.zero_based is not None and name != "mot":
        raise InputError(f"--zero-based / --one-based: only MOT files leave the pixel base open, not {name}")
    result = read_tracks(name, path, session.info, opts)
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
        check_sane([t], session.info.width, session.info.height, f"{where}: cannot import")
        boxio.check_in_frame(visible, session.info.width, session.info.height, where)
    done = []
    for t in tracks:
        known = [lab for lab in t.labels if kind(lab) is not None]
        if as_proposals:
            truth, props = [], [_as_proposal(lab) for lab in known]
        else:
            truth = [lab for lab in known if lab.source is not BoxSource.INTERPOLATED]
            props = [lab for lab in known if lab.source is BoxSource.INTERPOLATED]
            if interpolated == "skip":
                props = []
        tid = track_id if track_id is not None else session.add_track(label or t.label, reviewer=reviewer)
        name_ = session.track(tid).label
        if truth:
            session.import_labels(tid, truth, reviewer=reviewer)
        if props:
            session.set_proposals(tid, props, op="import", reviewer=reviewer)
        main = props if as_proposals else truth
        done.append(ImportedTrack(
            tid, name_, sum(visible_box(lab) is not None for lab in main),
            sum(visible_box(lab) is None for lab in main), sum(visible_box(lab) is not None for lab in props),
        ))  # fmt: skip
    return ImportSummary(name, path, tuple(done), as_proposals)
