"""types.py: Box validation and geometry, enums, FrameLabel."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo, TrackStatus

finite = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False, allow_infinity=False)
size = st.floats(min_value=0, max_value=1e5, allow_nan=False, allow_infinity=False)


@pytest.mark.parametrize(
    "args",
    [
        (math.nan, 0, 1, 1),
        (0, math.inf, 1, 1),
        (0, 0, -1, 1),
        (0, 0, 1, -0.5),
        ("1", 0, 1, 1),
        (None, 0, 1, 1),
        (True, 0, 1, 1),  # bool is an int by accident, never a coordinate
    ],
)
def test_box_rejects_bad_values(args: tuple) -> None:
    with pytest.raises(InputError, match="box"):
        Box(*args)


def test_box_accepts_numpy_scalars_and_stores_floats() -> None:
    # Tracker maths produces np.float32, which is not a float subclass.
    b = Box(np.float32(1.5), np.int64(2), np.float64(3), np.float16(4))
    assert b == Box(1.5, 2.0, 3.0, 4.0)
    assert all(type(v) is float for v in b.as_tuple())
    json.dumps(dataclasses.asdict(b))  # JSON-ready whatever went in
    assert hash(b) == hash(Box(1.5, 2, 3, 4))


def test_box_geometry() -> None:
    b = Box(10, 20, 30, 40)
    assert (b.cx, b.cy, b.center) == (25, 40, (25, 40))
    assert (b.x2, b.y2, b.area) == (40, 60, 1200)
    assert b.as_xyxy() == (10, 20, 40, 60)
    assert Box.from_xyxy(40, 60, 10, 20) == b  # corners in any order
    assert Box.from_center(25, 40, 30, 40) == b
    assert b.scaled(0.5) == Box(5, 10, 15, 20)
    assert not b.is_empty() and Box(1, 1, 0, 5).is_empty()


def test_box_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        Box(0, 0, 1, 1).x = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "box, expected",
    [
        (Box(10, 10, 20, 20), Box(10, 10, 20, 20)),  # inside: unchanged
        (Box(-5, -5, 10, 10), Box(0, 0, 5, 5)),  # top-left corner cut
        (Box(95, 45, 10, 10), Box(95, 45, 5, 5)),  # bottom-right cut
        (Box(-50, 0, 10, 10), Box(0, 0, 0, 10)),  # fully left: empty
    ],
)
def test_clipped(box: Box, expected: Box) -> None:
    assert box.clipped(100, 50) == expected


def test_validate_in_frame() -> None:
    assert Box(-5, -5, 10, 10).validate_in_frame(100, 50) == Box(0, 0, 5, 5)
    with pytest.raises(InputError, match="zero size"):
        Box(10, 10, 0, 5).validate_in_frame(100, 50)
    with pytest.raises(InputError, match="outside the 100x50 frame"):
        Box(200, 10, 5, 5).validate_in_frame(100, 50)
    with pytest.raises(InputError, match="outside"):
        Box(100, 10, 5, 5).validate_in_frame(100, 50)  # touching the right edge only
    # Absurdly larger than the frame: a typo or another video's box, never clipped to the frame.
    with pytest.raises(InputError, match="far larger than the 100x50 frame"):
        Box(1, 1, 1e200, 1e200).validate_in_frame(100, 50)
    with pytest.raises(InputError, match="more than 4 frames"):
        Box(0, 0, 50, 201).validate_in_frame(100, 50)
    assert Box(-150, -75, 400, 200).validate_in_frame(100, 50) == Box(0, 0, 100, 50)  # 4 frames: kept


@given(finite, finite, size, size)
def test_xyxy_round_trip(x: float, y: float, w: float, h: float) -> None:
    b = Box(x, y, w, h)
    back = Box.from_xyxy(*b.as_xyxy())
    assert back.x == b.x and back.y == b.y
    assert math.isclose(back.w, w, abs_tol=1e-9 * max(1.0, abs(x) + w))
    assert math.isclose(back.h, h, abs_tol=1e-9 * max(1.0, abs(y) + h))


@given(finite, finite, size, size, st.floats(0.01, 100))
def test_clipped_lies_inside_and_in_box(x: float, y: float, w: float, h: float, f: float) -> None:
    b = Box(x, y, w, h)
    c = b.clipped(640, 360)
    assert 0 <= c.x <= c.x2 <= 640 and 0 <= c.y <= c.y2 <= 360
    assert c.area <= b.area + 1e-6
    s = b.scaled(f)
    assert math.isclose(s.area, b.area * f * f, rel_tol=1e-9, abs_tol=1e-9)


def test_enums_and_labels() -> None:
    assert {s for s in BoxSource if s.is_reviewed} == {BoxSource.CORRECTED, BoxSource.ACCEPTED}
    assert FrameState("occluded") is FrameState.OCCLUDED
    assert TrackStatus.LOST.value == "lost"
    assert FrameLabel(3, Box(0, 0, 1, 1), source=BoxSource.CORRECTED).is_keyframe
    assert not FrameLabel(3, Box(0, 0, 1, 1), source=BoxSource.PROPOSAL).is_keyframe
    assert not FrameLabel(3, None, source=BoxSource.IMPORTED).is_keyframe
    info = SequenceInfo(640, 360, 30.0, 10)
    assert (info.source, info.name) == ("", "")
