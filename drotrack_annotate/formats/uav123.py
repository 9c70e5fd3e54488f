"""UAV123 ground truth: one ``<seq>.txt`` with an ``x,y,w,h`` line per frame.

1-based pixels (the MATLAB/OTB convention, converted by :mod:`drotrack_annotate.boxio`);
``NaN,NaN,NaN,NaN`` where the target is absent (UAV123's own marker). The format holds one
object and no flags: occluded frames keep their box but read back as present; out-of-view
and unreviewed frames are written as NaN rows and read back as absent.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.formats._common import (
    LabelTrack,
    ReadOptions,
    ReadResult,
    check_frame_count,
    frame_count_of,
    imported,
    read_text,
    single_object,
    visible_box,
    write_file,
)
from drotrack_annotate.errors import InputError
from drotrack_annotate.types import SequenceInfo


def render_boxes(track: LabelTrack, decimals: int) -> str:
    """The box file's text: one 1-based ``x,y,w,h`` line per frame, NaN rows where unseen."""
    return "".join(boxio.format_box(visible_box(lab), True, decimals) + "\n" for lab in track.labels)


def parse_box_file(path: Path, info: SequenceInfo | None, label: str = "object") -> LabelTrack:
    """Read a 1-based box file into a track; ``path:line:`` errors for bad rows."""
    boxes = boxio.parse_boxes(read_text(path), str(path), one_based=True)
    if not boxes:
        raise InputError(f"{path}: no boxes in file")
    check_frame_count(path, len(boxes), info)
    return LabelTrack(1, label, tuple(imported(i, b) for i, b in enumerate(boxes)))


def write_uav123(
    tracks: Sequence[LabelTrack], info: SequenceInfo, out: Path, *, force: bool = False, decimals: int = 4
) -> list[Path]:
    """Write ``out`` (the ``<seq>.txt`` file). Returns the files written."""
    track = single_object(tracks, "uav123")
    frame_count_of(tracks, info)
    write_file(out, render_boxes(track, decimals), force)
    return [out]


def read_uav123(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a UAV123 ``<seq>.txt`` (also any 1-based ``x,y,w,h`` file, e.g. DTB70's)."""
    return ReadResult((parse_box_file(path, info),), None)
