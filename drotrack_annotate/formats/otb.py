"""OTB / DTB70 ground truth: ``<seq>/groundtruth_rect.txt`` (+ ``img/0001.jpg`` ...).

1-based ``x,y,w,h`` rows, comma-separated (OTB's own files also use tabs or spaces; all are
read). OTB sequences with two targets (Jogging, Skating2) hold ``groundtruth_rect.1.txt`` and
``groundtruth_rect.2.txt``: they are read as two tracks. The format has no flags: occluded
reads back as present; absent, out-of-view and unreviewed frames are NaN rows (absent).
``--with-frames`` writes the session's stored JPEGs unchanged, 1-based: OTB-100 (and the
vot-toolkit's OTB loader, which asks for ``img/%04d.jpg``) names them ``img/0001.jpg``; DTB70's
own sequences are ``img/00001.jpg``, so the ``dtb70`` format writes 5 digits. A clip longer
than the width allows gets wider names, so that a sorted listing is still frame order.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path

from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    frame_count_of,
    single_object,
    write_folder,
)
from drotrack_annotate.formats.uav123 import parse_box_file, render_boxes
from drotrack_annotate.types import SequenceInfo

GT_NAME = "groundtruth_rect.txt"
_MULTI = re.compile(r"groundtruth_rect\.(\d+)\.txt$")


#: Digits of a frame file name: OTB-100's ``0001.jpg``, DTB70's ``00001.jpg``.
OTB_DIGITS, DTB70_DIGITS = 4, 5


def frame_namer(n: int, digits: int) -> Callable[[int], str]:
    """Frame ``i`` -> ``img/<i + 1>.jpg`` zero-padded to ``digits`` (more if ``n`` needs them)."""
    width = max(digits, len(str(n)))
    return lambda i: f"img/{i + 1:0{width}d}.jpg"


def frame_name(i: int, n: int = 1, digits: int = OTB_DIGITS) -> str:
    """OTB frame files are 1-based: frame 0 is ``img/0001.jpg``."""
    return frame_namer(n, digits)(i)


def write_otb(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
    digits: int = OTB_DIGITS,
) -> list[Path]:
    """Write the sequence folder ``out`` (``out/groundtruth_rect.txt``, ``out/img/``)."""
    track = single_object(tracks, "otb")
    n = frame_count_of(tracks, info)
    fo = FramesOut(frame_namer(n, digits), range(n), frames) if frames else None
    entries = write_folder(out, {GT_NAME: render_boxes(track, decimals)}, force, fo)
    return [out / e for e in entries]


def write_dtb70(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """OTB's layout with DTB70's 5-digit frame names (``img/00001.jpg``)."""
    return write_otb(tracks, info, out, force=force, decimals=decimals, frames=frames, digits=DTB70_DIGITS)


def read_otb(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a sequence folder (or its ``groundtruth_rect*.txt`` directly)."""
    if not path.is_dir():
        return ReadResult((parse_box_file(path, info),), None)
    single = path / GT_NAME
    if single.exists():
        return ReadResult((parse_box_file(single, info),), None)
    multi = sorted((int(m.group(1)), p) for p in path.iterdir() if (m := _MULTI.match(p.name)))
    if not multi:
        raise InputError(f"{path}: no {GT_NAME} in this folder")
    tracks = []
    for k, p in multi:
        t = parse_box_file(p, info)
        tracks.append(LabelTrack(k, t.label, t.labels))
    return ReadResult(tuple(tracks), None)
