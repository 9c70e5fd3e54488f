"""The timeline strip: one column per frame (or per group of frames), coloured by state."""

from __future__ import annotations

import numpy as np

from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from drotrack_annotate.ui.timeline import COLOURS, HEIGHT, QUEUED, frame_state, timeline_strip

B = Box(1, 1, 5, 5)


def test_each_state_has_its_colour_and_the_queue_its_tick():
    labs = [
        FrameLabel(0, B, source=BoxSource.CORRECTED),
        FrameLabel(1, B, source=BoxSource.PROPOSAL, status=TrackStatus.TRACKING),
        FrameLabel(2, B, source=BoxSource.PROPOSAL, status=TrackStatus.UNCERTAIN),
        FrameLabel(3, None, source=BoxSource.PROPOSAL, status=TrackStatus.LOST),
        FrameLabel(4, None, source=BoxSource.PROPOSAL, state=FrameState.ABSENT),
        FrameLabel(5, B, source=BoxSource.ACCEPTED),
        FrameLabel(6, B, source=BoxSource.INTERPOLATED),
    ]
    img = timeline_strip(labs, 8, queued=[2], width=8)
    assert img.shape == (HEIGHT, 8, 3) and img.dtype == np.uint8
    want = ["corrected", "proposal", "uncertain", "lost", "absent", "accepted", "interpolated", "none"]
    assert [frame_state(lab) for lab in labs] == want[:7]
    for f, name in enumerate(want):
        assert tuple(img[HEIGHT - 1, f]) == COLOURS[name], (f, name)
    assert tuple(img[0, 2]) == QUEUED and tuple(img[0, 1]) == COLOURS["proposal"]
    wide = timeline_strip(labs, 8, width=80)  # a short clip fills the strip: 10 columns a frame
    assert wide.shape[1] == 80 and tuple(wide[-1, 29]) == COLOURS["uncertain"] == tuple(wide[-1, 20])


def test_a_long_clip_keeps_the_most_important_state_of_each_column():
    labs = [FrameLabel(f, B, source=BoxSource.PROPOSAL, status=TrackStatus.TRACKING) for f in range(5000)]
    labs[2501] = FrameLabel(2501, B, source=BoxSource.CORRECTED)  # one keyframe among 5000
    labs[4999] = FrameLabel(4999, None, source=BoxSource.PROPOSAL, status=TrackStatus.LOST)
    img = timeline_strip(labs, 5000, width=600)
    assert img.shape == (HEIGHT, 600, 3)
    assert tuple(img[-1, 2501 * 600 // 5000]) == COLOURS["corrected"]  # never averaged away
    assert tuple(img[-1, 599]) == COLOURS["lost"]
    assert tuple(img[-1, 10]) == COLOURS["proposal"]
