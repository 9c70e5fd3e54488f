"""LaSOT ground truth: ``<class>-<n>/groundtruth.txt`` + two one-line flag files.

- ``groundtruth.txt``: 1-based ``x,y,w,h`` rows; ``0,0,0,0`` where there is no box.
- ``full_occlusion.txt`` and ``out_of_view.txt``: ONE comma-separated line of ``0``/``1``,
  one value per frame (not one value per line, as GOT-10k's label files are).
- The class is the folder name's prefix (``airplane-1`` -> ``airplane``); ``nlp.txt`` (a
  sentence describing the target in LaSOT) gets the track's label.

Written: absent and unreviewed frames -> full_occlusion 1, out-of-view -> out_of_view 1,
both with a ``0,0,0,0`` row. Lost: occluded (partial occlusion has no flag: reads back as
present). ``--with-frames`` writes ``img/00000001.jpg`` ...
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    frame_count_of,
    imported,
    kind,
    read_text,
    single_object,
    visible_box,
    write_folder,
)
from drotrack_annotate.types import FrameState, SequenceInfo

GT_NAME = "groundtruth.txt"
_ABSENT_ROW = "0,0,0,0"


def frame_name(i: int) -> str:
    return f"img/{i + 1:08d}.jpg"


def render_lasot(track: LabelTrack, decimals: int) -> dict[str, str]:
    gt, occ, oov = [], [], []
    for lab in track.labels:
        box = visible_box(lab)
        gt.append(boxio.format_box(box, True, decimals) if box else _ABSENT_ROW)
        out_of_view = kind(lab) is FrameState.OUT_OF_VIEW
        occ.append("1" if box is None and not out_of_view else "0")
        oov.append("1" if out_of_view else "0")
    return {
        GT_NAME: "".join(r + "\n" for r in gt),
        "full_occlusion.txt": ",".join(occ) + "\n",
        "out_of_view.txt": ",".join(oov) + "\n",
        # LaSOT's sentence describing the target; toolkits read the file, so it must exist.
        "nlp.txt": track.label + "\n",
    }


def write_lasot(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write the sequence folder ``out`` (name it ``<class>-<n>`` as LaSOT does)."""
    track = single_object(tracks, "lasot")
    n = frame_count_of(tracks, info)
    fo = FramesOut(frame_name, range(n), frames) if frames else None
    entries = write_folder(out, render_lasot(track, decimals), force, fo)
    return [out / e for e in entries]


def _flags(path: Path, n: int) -> list[bool] | None:
    """The one-line 0/1 flag file; ``path:1:`` errors name the bad value's position."""
    if not path.exists():
        return None
    lines = [(i, ln) for i, ln in enumerate(read_text(path).splitlines(), 1) if ln.strip()]
    vals: list[bool] = []
    for lineno, ln in lines:
        for pos, field in enumerate(re.split(r"[,\s]+", ln.strip()), start=len(vals) + 1):
            if field not in ("0", "1"):
                raise InputError(f"{path}:{lineno}: value {pos} is {field!r}, expected 0 or 1")
            vals.append(field == "1")
    if len(vals) != n:
        raise InputError(f"{path}: {len(vals)} values but {GT_NAME} has {n} lines")
    return vals


def read_lasot(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a LaSOT sequence folder (or its ``groundtruth.txt``)."""
    folder = path if path.is_dir() else path.parent
    gt_path = path / GT_NAME if path.is_dir() else path
    boxes = boxio.parse_boxes(read_text(gt_path), str(gt_path), one_based=True)
    if not boxes:
        raise InputError(f"{gt_path}: no boxes in file")
    n = len(boxes)
    if info is not None and n != info.frame_count:
        raise InputError(f"{gt_path}: {n} lines but the sequence has {info.frame_count} frames")
    occ = _flags(folder / "full_occlusion.txt", n)
    oov = _flags(folder / "out_of_view.txt", n)
    labels = []
    for i, box in enumerate(boxes):
        state = FrameState.PRESENT
        if oov and oov[i]:
            state = FrameState.OUT_OF_VIEW
        elif occ and occ[i]:
            state = FrameState.ABSENT
        labels.append(imported(i, box, state))
    m = re.fullmatch(r"(.+)-\d+", folder.name)
    label = m.group(1) if m else "object"
    return ReadResult((LabelTrack(1, label, tuple(labels)),), None)
