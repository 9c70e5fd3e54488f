"""What every ground-truth format module shares: the neutral track value, label kinds,
file reading with line-numbered errors, and atomic writing of a whole output folder.

The format modules never see a Session: they turn :class:`LabelTrack` values into files and
files back into :class:`LabelTrack` values. :mod:`drotrack_annotate.export` connects them to
sessions and the CLI.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from drotrack_annotate.errors import InputError
from drotrack_annotate.fileio import atomic_write_text, check_output_path, fsync_dir
from drotrack_annotate.testhooks import pause_point
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

#: Returns the stored JPEG bytes of frame ``i`` (``Session.frames.jpeg``), written unchanged.
FrameBytes = Callable[[int], bytes]


@dataclass(frozen=True, slots=True)
class LabelTrack:
    """One object through a sequence: ``labels[i]`` is the label of frame ``i``.

    ``track_id`` is the id the file (or the session) gives the object; ``label`` its class
    name. Frames with nothing known carry ``FrameLabel(i, None, source=BoxSource.NONE)``.
    """

    track_id: int
    label: str
    labels: tuple[FrameLabel, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        labels = tuple(self.labels)
        object.__setattr__(self, "labels", labels)
        for i, lab in enumerate(labels):
            if lab.frame != i:
                raise InputError(f"track {self.track_id}: label {i} is for frame {lab.frame}")
        if not self.label:
            raise InputError(f"track {self.track_id}: empty label name")


@dataclass(frozen=True, slots=True)
class ReadResult:
    """What a format file holds: the tracks, and what it says of the sequence (if anything).

    ``info`` carries only what the file states (``width``/``height`` 0 when it does not).
    """

    tracks: tuple[LabelTrack, ...]
    info: SequenceInfo | None = None


# -- label kinds ---------------------------------------------------------------------------
def kind(label: FrameLabel) -> FrameState | None:
    """What a frame says about the object: a FrameState, or None when nothing is known.

    ABSENT / OUT_OF_VIEW win over a stale box; PRESENT / OCCLUDED without a box is a frame
    nobody has labelled yet (a fresh track, or a frame left out by ``--only-reviewed``).
    """
    if label.state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
        return label.state
    if label.box is None:
        return None
    return label.state


def visible_box(label: FrameLabel) -> Box | None:
    """The box of a frame where the object can be seen (PRESENT or OCCLUDED), else None."""
    return label.box if kind(label) in (FrameState.PRESENT, FrameState.OCCLUDED) else None


def imported(frame: int, box: Box | None, state: FrameState = FrameState.PRESENT) -> FrameLabel:
    """A label read from a ground-truth file (an absent state drops the box)."""
    if state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
        box = None
    elif box is None:
        state = FrameState.ABSENT
    return FrameLabel(frame, box, state, BoxSource.IMPORTED)


def unknown(frame: int) -> FrameLabel:
    """A frame the file says nothing about."""
    return FrameLabel(frame, None, FrameState.PRESENT, BoxSource.NONE)


def known_frames(tracks: Sequence[LabelTrack], n: int) -> list[int]:
    """The frames any track knows something of: those a per-frame format (COCO images,
    YOLO label files, CVAT ``<image>``, VOC annotations, datumaro items) writes an entry for."""
    return [i for i in range(n) if any(kind(t.labels[i]) is not None for t in tracks)]


def frame_count_of(tracks: Sequence[LabelTrack], info: SequenceInfo) -> int:
    """The frame count every track must match (the sequence's)."""
    for t in tracks:
        if len(t.labels) != info.frame_count:
            raise InputError(
                f"track {t.track_id} has {len(t.labels)} labels but the sequence has "
                f"{info.frame_count} frames"
            )
    return info.frame_count


def fmt_num(v: float, decimals: int) -> str:
    """A number with at most ``decimals`` decimals and no trailing zeros (``367``, ``0.5``)."""
    s = f"{v:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


@dataclass(frozen=True, slots=True)
class ReadOptions:
    """How to read what a file leaves ambiguous (the CLI's ``import`` options).

    ``zero_based``: MOT pixel coordinates are 0-based (datumaro's and CVAT's MOT writers)
    rather than MOTChallenge's 1-based; None lets the reader decide from the layout.
    ``link_iou``: boxes without track ids (YOLO, COCO without ``track_id``, MOT id -1,
    CVAT for images) are linked into tracks frame to frame when their IoU is at least this.
    """

    zero_based: bool | None = None
    link_iou: float = 0.5


#: Frames a track may miss and still be linked to a box after the gap (untracked data).
LINK_MAX_GAP = 5

#: A box coordinate more than this many frame sizes away is no box anyone drew: a unit
#: mistake or a broken tool (``1e200`` would be written as ``Infinity`` by COCO's ``area``).
ABSURD_FACTOR = 16.0


def absurd(box: Box, width: int, height: int) -> bool:
    """Whether ``box`` is no box a user meant on a ``width`` x ``height`` frame."""
    size = float(max(width, height, 1))
    lim = ABSURD_FACTOR * size
    vals = (box.x, box.y, box.x2, box.y2, box.w, box.h, box.area)
    return not all(math.isfinite(v) for v in vals) or max(abs(v) for v in vals[:6]) > lim


def check_sane(tracks: Sequence[LabelTrack], width: int, height: int, what: str) -> None:
    """Refuse a non-finite or absurd box, naming its track and frame."""
    for t in tracks:
        for lab in t.labels:
            b = visible_box(lab)  # a stale box on an absent frame is never written
            if b is not None and absurd(b, width, height):
                raise InputError(
                    f"{what}: track {t.track_id} ({t.label}), frame {lab.frame}: box "
                    f"{b.x:g},{b.y:g},{b.w:g},{b.h:g} is not a box on a {width}x{height} frame "
                    f"(more than {ABSURD_FACTOR:g} frame sizes)"
                )


def parse_label_map(text: str, where: str = "--label-map") -> dict[str, int]:
    """``NAME=ID,NAME=ID`` (or one ``NAME=ID`` per line, ``#`` comments) -> name -> id."""
    out: dict[str, int] = {}
    by_id: dict[int, str] = {}
    items = [(k, it) for k, line in enumerate(text.splitlines(), 1)
             for it in line.split("#", 1)[0].split(",")]  # fmt: skip
    for lineno, item in items:
        if not item.strip():
            continue
        here = f"{where}:{lineno}" if "\n" in text.strip() else where
        name, sep, num = item.rpartition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"{here}: expected NAME=ID, got {item.strip()!r}")
        cid = integer(num, here, f"the id of {name!r}")
        if name in out and out[name] != cid:
            raise InputError(f"{here}: {name!r} is given two ids ({out[name]} and {cid})")
        if cid in by_id and by_id[cid] != name:
            raise InputError(f"{here}: id {cid} is given to {by_id[cid]!r} and {name!r}")
        out[name], by_id[cid] = cid, name
    if not out:
        raise InputError(f"{where}: empty label map")
    return out


def class_ids(
    tracks: Iterable[LabelTrack], first: int, label_map: Mapping[str, int] | None = None
) -> dict[str, int]:
    """Label name -> class id: the ``label_map``'s ids, else numbered from ``first`` in
    sorted name order (so clips with the same labels agree, whatever order their tracks
    were made in). Ordered by id."""
    names = sorted({t.label for t in tracks})
    if label_map is None:
        return {name: first + k for k, name in enumerate(names)}
    missing = [n for n in names if n not in label_map]
    if missing:
        have = ", ".join(f"{k}={v}" for k, v in label_map.items())
        raise InputError(f"--label-map has no id for {', '.join(map(repr, missing))} (map: {have})")
    low = [f"{n}={label_map[n]}" for n in names if label_map[n] < first]
    if low:
        raise InputError(f"--label-map: ids in this format start at {first}, got {', '.join(low)}")
    return dict(sorted(((n, label_map[n]) for n in names), key=lambda kv: kv[1]))


def iou(a: Box, b: Box) -> float:
    ix = min(a.x2, b.x2) - max(a.x, b.x)
    iy = min(a.y2, b.y2) - max(a.y, b.y)
    if ix <= 0 or iy <= 0:
        return 0.0
    inter = ix * iy
    return inter / (a.area + b.area - inter)


def split_by_iou(
    dets: Mapping[int, Sequence[tuple[Box, FrameState]]], link_iou: float
) -> list[dict[int, tuple[Box, FrameState]]]:
    """One class's untracked boxes as tracks: one track when no frame holds two boxes
    (nothing to tell apart, however far the object jumps), else :func:`link_boxes`."""
    if all(len(v) <= 1 for v in dets.values()):
        return [{f: v[0] for f, v in dets.items() if v}]
    return link_boxes(dets, link_iou)


def link_boxes(
    dets: Mapping[int, Sequence[tuple[Box, FrameState]]], link_iou: float
) -> list[dict[int, tuple[Box, FrameState]]]:
    """Untracked boxes of one class -> tracks (frame -> (box, state)), in order of first frame.

    Frame by frame, each track's last box is matched to this frame's boxes greedily by
    IoU, highest first, when the IoU is at least ``link_iou`` and the track was last seen
    at most :data:`LINK_MAX_GAP` frames ago; a box left over starts a new track.
    """
    if not 0.0 < link_iou <= 1.0:
        raise InputError(f"--link-iou must be in (0, 1], got {link_iou:g}")
    tracks: list[dict[int, tuple[Box, FrameState]]] = []
    last: list[tuple[int, Box]] = []  # per track: (frame, box) of its last box
    for f in sorted(dets):
        boxes = list(dets[f])
        pairs = sorted(
            ((iou(lb, b), k, j) for k, (lf, lb) in enumerate(last) if f - lf <= LINK_MAX_GAP + 1
             for j, (b, _) in enumerate(boxes)),
            key=lambda p: (-p[0], p[1], p[2]),
        )  # fmt: skip
        used_t: set[int] = set()
        used_b: set[int] = set()
        for v, k, j in pairs:
            if v < link_iou:
                break
            if k in used_t or j in used_b:
                continue
            used_t.add(k)
            used_b.add(j)
            tracks[k][f] = boxes[j]
            last[k] = (f, boxes[j][0])
        for j, bs in enumerate(boxes):
            if j not in used_b:
                tracks.append({f: bs})
                last.append((f, bs[0]))
    return tracks


def single_object(tracks: Sequence[LabelTrack], fmt: str) -> LabelTrack:
    if len(tracks) != 1:
        ids = ", ".join(str(t.track_id) for t in tracks)
        raise InputError(f"the {fmt} format holds one object, got {len(tracks)} tracks ({ids})")
    return tracks[0]


# -- reading -------------------------------------------------------------------------------
def read_text(path: Path) -> str:
    """A text file's content, or an InputError naming the file and why it cannot be read."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a file")
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None


def number(text: str, where: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{where}: {what} is not a number: {text.strip()!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: {what} is {text.strip()}, expected a finite number")
    return v


def integer(text: str, where: str, what: str) -> int:
    v = number(text, where, what)
    if math.isnan(v) or v != int(v):
        raise InputError(f"{where}: {what} must be an integer, got {text.strip()!r}")
    return int(v)


def check_frame_count(where: Path, n: int, info: SequenceInfo | None, what: str = "lines") -> int:
    if info is not None and n != info.frame_count:
        raise InputError(f"{where}: {n} {what} but the sequence has {info.frame_count} frames")
    return n


def check_size(where: Path, width: int, height: int, info: SequenceInfo | None) -> None:
    """Refuse a file made for frames of another size (the wrong file, or the wrong session)."""
    if info is None or not info.width or not width:
        return
    if (width, height) != (info.width, info.height):
        raise InputError(
            f"{where}: made for {width}x{height} frames but the sequence is "
            f"{info.width}x{info.height}"
        )


# -- writing -------------------------------------------------------------------------------
def write_file(out: Path, text: str, force: bool) -> None:
    """One output file, atomically (temporary sibling, fsync, rename)."""
    if out.is_dir():
        raise InputError(f"{out}: is a folder, expected a file name")
    check_output_path(out, force)
    atomic_write_text(out, text)


@dataclass(frozen=True, slots=True)
class FramesOut:
    """Where ``--with-frames`` puts frame ``i``: ``name(i)`` relative to the output folder."""

    name: Callable[[int], str]
    frames: Sequence[int]
    jpeg: FrameBytes


def write_folder(
    out: Path,
    files: Mapping[str, str],
    force: bool,
    frames: FramesOut | None = None,
) -> list[str]:
    """Write an output folder atomically; returns the top-level entries written.

    Everything is written into a temporary folder beside (or inside) ``out`` first. A new
    ``out`` is then one rename. An existing ``out`` keeps every file this format does not
    write (a dataset folder's other files stay), and each entry we do write (a file, or a
    whole subfolder such as ``img/``) is swapped in by rename, so a reader never sees a
    half-written file and an interrupted export leaves the previous output intact.
    """
    rel_files = dict(files)
    frame_names = [frames.name(i) for i in frames.frames] if frames else []
    paths = [*rel_files, *frame_names]
    entries = sorted({p.split("/")[0] for p in paths})
    folders = {p.split("/")[0] for p in paths if "/" in p}
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file, the output of this format is a folder")
    if out.exists():
        for e in entries:
            # Never replace a user's folder by a file of ours (or a file by a folder).
            if (out / e).exists() and (out / e).is_dir() != (e in folders):
                what = "a folder" if (out / e).is_dir() else "a file"
                raise InputError(f"{out / e}: is {what}; this export writes it as the other, remove it first")
        existing = [e for e in entries if (out / e).exists()]
        if existing and not force:
            raise InputError(f"{out / existing[0]}: already exists (use --force to overwrite)")
        stage_parent = out
    else:
        check_output_path(out, force)
        stage_parent = out.parent if str(out.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=stage_parent))
    try:
        written = [tmp / rel for rel in rel_files] + [tmp / rel for rel in frame_names]
        for rel, text in rel_files.items():
            _write(tmp / rel, text.encode("utf-8"))
        if frames:
            for k, (i, rel) in enumerate(zip(frames.frames, frame_names), start=1):
                _write(tmp / rel, frames.jpeg(i))
                pause_point(k)
        _fsync_all(written)
        if not out.exists():
            os.replace(tmp, out)
            fsync_dir(out.parent if str(out.parent) else Path("."))
            return entries
        for e in entries:
            _swap_in(tmp / e, out / e, tmp)
        fsync_dir(out)
        return entries
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(data)


def _fsync_all(paths: Sequence[Path]) -> None:
    """fsync every file, then their folders, before anything is renamed into place.

    One fsync per file in turn costs milliseconds each (a YOLO export of 10 000 frames is
    10 000 files); fsync releases the GIL, so a few threads overlap the waits.
    """

    def sync(p: Path) -> None:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    with ThreadPoolExecutor(max_workers=8) as pool:
        list(pool.map(sync, paths))
    for d in {p.parent for p in paths}:
        fsync_dir(d)


def _swap_in(new: Path, target: Path, tmp: Path) -> None:
    """Replace ``target`` by ``new`` with renames only (a folder is swapped as a whole)."""
    if new.is_dir() and target.exists():
        old = tmp / f".old-{target.name}"
        os.replace(target, old)  # a folder cannot be renamed over a non-empty folder
        try:
            os.replace(new, target)
        except BaseException:
            os.replace(old, target)  # put the previous folder back
            raise
        return
    os.replace(new, target)
