"""GOT-10k ground truth: a sequence folder with ``groundtruth.txt`` and per-frame labels.

- ``groundtruth.txt``: 1-based ``x,y,w,h`` rows (the GOT-10k maintainers: "all coordinate
  values are 1-based"); absent frames are ``0,0,0,0`` (zero size = no box, as in the dataset).
- ``absence.label``: one ``0``/``1`` per line, 1 where the object is absent.
- ``cover.label``: one visible-ratio level per line, ``0`` (fully hidden) ... ``8`` (fully
  visible); levels 1-7 are partial occlusion.
- ``cut_by_image.label``: 1 where the box crosses the image border (computed).
- ``meta_info.ini``: ``[METAINFO]`` then ``key: value`` lines (the toolkit splits on ``': '``);
  ``object_class`` carries the track's label, ``resolution`` the frame size.

Written: present -> absence 0, cover 8; occluded -> absence 0, cover 4 (one level: the
session does not record how much is hidden); absent / out-of-view / unreviewed -> absence 1,
cover 0. Read: absence 1 or cover 0 -> absent, cover 1-7 -> occluded. Lost: out-of-view vs
absent, and the exact occlusion level. A test-split file with only the first frame's box is
read as that box and nothing known on the other frames.

The split folder's ``list.txt`` (the sequence names the toolkit's ``GOT10k(root, subset)``
loads) gets the exported sequence's name when the sequence goes into a split folder
(``train``/``val``/``test``) or beside a ``list.txt``: created, or the name added to the
one there (the others kept, in order). Anywhere else no file outside ``out`` is written. ``meta_info.ini``'s ``url`` is
``unknown``: it is the video's web address in GOT-10k, and a local path is private.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.fileio import atomic_write_text
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    check_size,
    frame_count_of,
    fmt_num,
    imported,
    integer,
    kind,
    read_text,
    single_object,
    unknown,
    visible_box,
    write_folder,
)
from drotrack_annotate.types import FrameState, SequenceInfo

GT_NAME = "groundtruth.txt"
#: GOT-10k's split folders, each with a list.txt of its sequences.
SPLITS = ("train", "val", "test")
FULL_COVER = 8
#: The cover level written for an occluded frame: level 4 is "45-60 % visible", the middle.
OCCLUDED_COVER = 4
_ABSENT_ROW = "0,0,0,0"


def frame_name(i: int) -> str:
    """GOT-10k frames are 1-based, 8 digits, in the sequence folder: ``00000001.jpg``."""
    return f"{i + 1:08d}.jpg"


def render_got10k(track: LabelTrack, info: SequenceInfo, decimals: int) -> dict[str, str]:
    """The sequence folder's files, name -> text."""
    gt, absence, cover, cut = [], [], [], []
    for lab in track.labels:
        box = visible_box(lab)
        if box is None:
            gt.append(_ABSENT_ROW)
            absence.append("1")
            cover.append("0")
            cut.append("0")
            continue
        gt.append(boxio.format_box(box, True, decimals))
        absence.append("0")
        cover.append(str(OCCLUDED_COVER if kind(lab) is FrameState.OCCLUDED else FULL_COVER))
        inside = box.x >= 0 and box.y >= 0 and box.x2 <= info.width and box.y2 <= info.height
        cut.append("0" if inside else "1")
    meta = [
        "[METAINFO]",
        "url: unknown",  # the video's web address in GOT-10k; a local path is private
        "begin_time: 00:00:00",
        f"end_time: {_hms(info.frame_count / info.fps if info.fps else 0.0)}",
        f"anno_fps: {fmt_num(info.fps, 3)}Hz",
        f"object_class: {track.label}",
        "motion_class: unknown",
        "major_class: unknown",
        "root_class: object",
        "motion_adverb: unknown",
        f"resolution: ({info.width}, {info.height})",
    ]

    def lines(rows: list[str]) -> str:
        return "".join(r + "\n" for r in rows)

    return {
        GT_NAME: lines(gt),
        "absence.label": lines(absence),
        "cover.label": lines(cover),
        "cut_by_image.label": lines(cut),
        "meta_info.ini": lines(meta),
    }


def _hms(seconds: float) -> str:
    """GOT-10k's clip times are ``HH:MM:SS``."""
    s = int(round(seconds))
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}"


def write_got10k(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write the sequence folder ``out`` (frames as ``out/00000001.jpg`` with frames)."""
    track = single_object(tracks, "got10k")
    n = frame_count_of(tracks, info)
    fo = FramesOut(frame_name, range(n), frames) if frames else None
    entries = write_folder(out, render_got10k(track, info, decimals), force, fo)
    split = out.parent
    in_split = split.name in SPLITS or (split / "list.txt").exists()
    return [out / e for e in entries] + ([add_to_list(out)] if in_split else [])


def add_to_list(seq: Path) -> Path:
    """Add the sequence folder's name to ``list.txt`` beside it (atomically; kept if there)."""
    lst = seq.parent / "list.txt"
    names = [ln.strip() for ln in read_text(lst).splitlines() if ln.strip()] if lst.exists() else []
    if seq.name not in names:
        atomic_write_text(lst, "".join(n + "\n" for n in [*names, seq.name]))
    return lst


def _label_column(path: Path, n: int, lo: int, hi: int) -> list[int] | None:
    """One integer in ``[lo, hi]`` per line, ``n`` lines; None when the file is missing."""
    if not path.exists():
        return None
    rows = [(i, ln) for i, ln in enumerate(read_text(path).splitlines(), 1) if ln.strip()]
    vals = []
    for lineno, ln in rows:
        v = integer(ln, f"{path}:{lineno}", "label")
        if not lo <= v <= hi:
            raise InputError(f"{path}:{lineno}: value {v} outside {lo}..{hi}")
        vals.append(v)
    if len(vals) != n:
        raise InputError(f"{path}: {len(vals)} lines but {GT_NAME} has {n}")
    return vals


def _meta(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    out = {}
    for lineno, ln in enumerate(read_text(path).splitlines(), 1):
        if not ln.strip() or ln.strip().startswith("["):
            continue
        key, sep, val = ln.partition(":")
        if not sep:
            raise InputError(f"{path}:{lineno}: expected 'key: value', got {ln.strip()!r}")
        out[key.strip()] = val.strip()
    return out


def read_got10k(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a GOT-10k sequence folder (or its ``groundtruth.txt``)."""
    folder = path if path.is_dir() else path.parent
    gt_path = path / GT_NAME if path.is_dir() else path
    boxes = boxio.parse_boxes(read_text(gt_path), str(gt_path), one_based=True)
    if not boxes:
        raise InputError(f"{gt_path}: no boxes in file")
    n = len(boxes)
    meta = _meta(folder / "meta_info.ini")
    width = height = 0
    if m := re.fullmatch(r"\(\s*(\d+)\s*,\s*(\d+)\s*\)", meta.get("resolution", "")):
        width, height = int(m.group(1)), int(m.group(2))
        check_size(folder / "meta_info.ini", width, height, info)
    label = meta.get("object_class") or "object"
    frame_count = info.frame_count if info is not None else n
    if n == 1 and frame_count > 1:
        # The test split gives the first frame only; the rest is what a tracker must find.
        labels = [imported(0, boxes[0])] + [unknown(i) for i in range(1, frame_count)]
        return ReadResult((LabelTrack(1, label, tuple(labels)),), None)
    if n != frame_count:
        raise InputError(f"{gt_path}: {n} lines but the sequence has {frame_count} frames")
    absence = _label_column(folder / "absence.label", n, 0, 1)
    cover = _label_column(folder / "cover.label", n, 0, FULL_COVER)
    labels = []
    for i, box in enumerate(boxes):
        state = FrameState.PRESENT
        if (absence and absence[i]) or (cover is not None and cover[i] == 0):
            state = FrameState.ABSENT
        elif cover is not None and cover[i] < FULL_COVER:
            state = FrameState.OCCLUDED
        labels.append(imported(i, box, state))
    fps = 0.0
    if m := re.fullmatch(r"([\d.]+)\s*Hz", meta.get("anno_fps", "")):
        fps = float(m.group(1))
    seq = SequenceInfo(width, height, fps, n, str(folder), folder.name) if width else None
    return ReadResult((LabelTrack(1, label, tuple(labels)),), seq)
