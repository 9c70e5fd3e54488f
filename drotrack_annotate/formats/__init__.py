"""Ground-truth file formats, one module each, over the neutral :class:`LabelTrack`.

Every module offers ``write_<fmt>(tracks, info, out, *, force, decimals[, frames])`` and
``read_<fmt>(path, info=None) -> ReadResult``; :mod:`drotrack_annotate.export` is the entry
point (registry, sessions, CLI).
"""

from drotrack_annotate.formats._common import (
    FrameBytes,
    LabelTrack,
    ReadOptions,
    ReadResult,
    imported,
    kind,
    unknown,
    visible_box,
)
from drotrack_annotate.formats import coco, cvat, datumaro, got10k, lasot, mot, otb, uav123, voc, yolo  # noqa: E402

__all__ = [
    "FrameBytes", "LabelTrack", "ReadOptions", "ReadResult", "imported", "kind", "unknown", "visible_box",
    "coco", "cvat", "datumaro", "got10k", "lasot", "mot", "otb", "uav123", "voc", "yolo",
]  # fmt: skip
