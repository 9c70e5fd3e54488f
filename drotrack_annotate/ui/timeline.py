"""The timeline strip: every frame of a track's clip as one column, coloured by its state.

A reviewer sees at a glance where the keyframes, the doubtful and lost stretches, the absent
frames and the queued frames are, and clicks the strip to go there (the page script turns a
click into a seek, as on the plot). Pure: labels in, an RGB image out.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from drotrack_annotate.types import BoxSource, FrameLabel, FrameState, TrackStatus

#: RGB per frame state, most important last (a column covering several frames shows the
#: most important one).
COLOURS: dict[str, tuple[int, int, int]] = {
    "none": (40, 40, 40),
    "proposal": (150, 110, 0),  # dim amber: a proposal nobody doubts
    "interpolated": (120, 120, 120),
    "absent": (90, 90, 90),
    "uncertain": (255, 200, 0),
    "lost": (230, 40, 40),
    "imported": (0, 200, 255),
    "accepted": (0, 220, 0),
    "corrected": (255, 0, 255),
}
_RANK = {k: i for i, k in enumerate(COLOURS)}
QUEUED = (255, 60, 60)  # a tick above the frame: it is in the review queue
HEIGHT = 14


def frame_state(lab: FrameLabel) -> str:
    """The strip's name for a label's state."""
    if lab.source is BoxSource.CORRECTED:
        return "corrected"
    if lab.source is BoxSource.ACCEPTED:
        return "accepted"
    if lab.source is BoxSource.IMPORTED:
        return "imported"
    if lab.state in (FrameState.ABSENT, FrameState.OUT_OF_VIEW):
        return "absent"
    if lab.source is BoxSource.INTERPOLATED:
        return "interpolated"
    if lab.source is BoxSource.PROPOSAL:
        if lab.status is TrackStatus.LOST:
            return "lost"
        if lab.status is TrackStatus.UNCERTAIN:
            return "uncertain"
        return "proposal"
    return "none"


def timeline_strip(labels: Sequence[FrameLabel], n: int, queued: Iterable[int] = (),
                   width: int = 600) -> np.ndarray:
    """An (HEIGHT, width, 3) uint8 RGB strip of ``n`` frames, left to right: a frame spans
    ``width / n`` columns (at least one), a column covering several frames shows the most
    important state among them; queued frames get a tick in the top rows."""
    n = max(1, int(n))
    w = max(1, int(width))

    def span(f: int) -> slice:
        c0 = f * w // n
        return slice(c0, max(c0 + 1, (f + 1) * w // n))

    ranks = np.zeros(w, np.int64)
    for lab in labels:
        f = int(lab.frame)
        if 0 <= f < n:
            cols = span(f)
            ranks[cols] = np.maximum(ranks[cols], _RANK[frame_state(lab)])
    palette = np.array(list(COLOURS.values()), np.uint8)
    img = np.repeat(palette[ranks][None, :, :], HEIGHT, axis=0)
    for f in queued:
        if 0 <= int(f) < n:
            img[:4, span(int(f))] = QUEUED
    return img
