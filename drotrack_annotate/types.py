"""The values that flow between every part of the tool.

Box convention, stated once for the whole library: ``(x, y, w, h)`` with ``(x, y)`` the
top-left corner in *continuous, 0-based* pixel coordinates (the image spans ``[0, W] x [0, H]``).
File formats with other conventions (UAV123/OTB/DTB70 are 1-based, CVAT uses corners, YOLO is
normalised, ...) are converted at the edges only: :mod:`drotrack_annotate.boxio` and
:mod:`drotrack_annotate.export`.
"""

from __future__ import annotations

import enum
import math
import numbers
from dataclasses import dataclass

from drotrack_annotate.errors import InputError


#: A box wider or taller than this many frames cannot be meant (datasets hold boxes partly
#: outside the frame, never several frames wide); exports would carry absurd areas.
ABSURD_BOX_FRAMES = 4.0


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned box: top-left ``(x, y)``, size ``(w, h)``; 0-based continuous pixels."""

    x: float
    y: float
    w: float
    h: float

    def __post_init__(self) -> None:
        x, y, w, h = self.x, self.y, self.w, self.h
        # The common case first (plain finite floats, as read back from a session: a 5,000-frame
        # session builds tens of thousands of boxes on open); ``v - v`` is 0.0 only when finite.
        if (type(x) is float and type(y) is float and type(w) is float and type(h) is float
                and x - x == 0.0 and y - y == 0.0 and w - w == 0.0 and h - h == 0.0):
            if w < 0 or h < 0:
                raise InputError(f"box size must not be negative, got w={w:g} h={h:g}")
            return
        for name in ("x", "y", "w", "h"):
            v = getattr(self, name)
            # numbers.Real admits numpy scalars (np.float32 is not a float subclass, and
            # tracker maths produces them); bool is a number only by accident.
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise InputError(f"box {name} must be a finite number, got {v!r}")
            # Stored as plain float: equality, hashing and JSON behave the same for every input.
            object.__setattr__(self, name, float(v))
        if self.w < 0 or self.h < 0:
            raise InputError(f"box size must not be negative, got w={self.w:g} h={self.h:g}")

    # -- derived geometry -------------------------------------------------------------------
    @property
    def cx(self) -> float:
        return self.x + self.w / 2.0

    @property
    def cy(self) -> float:
        return self.y + self.h / 2.0

    @property
    def center(self) -> tuple[float, float]:
        return (self.cx, self.cy)

    @property
    def x2(self) -> float:
        return self.x + self.w

    @property
    def y2(self) -> float:
        return self.y + self.h

    @property
    def area(self) -> float:
        return self.w * self.h

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.w, self.h)

    def as_xyxy(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.x2, self.y2)

    # -- constructors -----------------------------------------------------------------------
    @staticmethod
    def from_xyxy(x1: float, y1: float, x2: float, y2: float) -> "Box":
        return Box(float(min(x1, x2)), float(min(y1, y2)), float(abs(x2 - x1)), float(abs(y2 - y1)))

    @staticmethod
    def from_center(cx: float, cy: float, w: float, h: float) -> "Box":
        return Box(float(cx - w / 2.0), float(cy - h / 2.0), float(w), float(h))

    # -- transforms -------------------------------------------------------------------------
    def scaled(self, f: float) -> "Box":
        """Every coordinate multiplied by ``f`` (e.g. half-size frame <-> full-size frame)."""
        return Box(self.x * f, self.y * f, self.w * f, self.h * f)

    def clipped(self, width: float, height: float) -> "Box":
        """The part of the box inside the image ``[0, width] x [0, height]`` (may be empty)."""
        x1 = min(max(self.x, 0.0), width)
        y1 = min(max(self.y, 0.0), height)
        x2 = min(max(self.x2, 0.0), width)
        y2 = min(max(self.y2, 0.0), height)
        return Box(x1, y1, x2 - x1, y2 - y1)

    def is_empty(self) -> bool:
        return self.w <= 0 or self.h <= 0

    def validate_in_frame(self, width: int, height: int) -> "Box":
        """Refuse a box a user could not have meant: zero/negative size, outside the frame, or
        more than ``ABSURD_BOX_FRAMES`` frames wide or tall (a typo, or another video's box).

        Returns the box clipped to the frame when it overlaps it only partly.
        """
        if self.w <= 0 or self.h <= 0:
            raise InputError(f"box {self.w:g}x{self.h:g} has zero size")
        if self.w > ABSURD_BOX_FRAMES * width or self.h > ABSURD_BOX_FRAMES * height:
            raise InputError(
                f"box {self.w:g}x{self.h:g} is far larger than the {width}x{height} frame "
                f"(more than {ABSURD_BOX_FRAMES:g} frames wide or tall)"
            )
        c = self.clipped(width, height)
        if c.is_empty():
            raise InputError(
                f"box ({self.x:g},{self.y:g},{self.w:g},{self.h:g}) lies outside the "
                f"{width}x{height} frame"
            )
        return c


class TrackStatus(str, enum.Enum):
    """What the tracker says about its own estimate for a frame."""

    TRACKING = "tracking"
    UNCERTAIN = "uncertain"
    LOST = "lost"


class FrameState(str, enum.Enum):
    """Whether the object is visible in a frame (a box exists only for PRESENT/OCCLUDED)."""

    PRESENT = "present"
    OCCLUDED = "occluded"  # partly hidden; a box is still meaningful
    ABSENT = "absent"  # not in the frame at all (fully occluded, or gone)
    OUT_OF_VIEW = "out_of_view"  # left the field of view


class BoxSource(str, enum.Enum):
    """Where a frame's label came from. Reviewer sources make the frame a keyframe."""

    PROPOSAL = "proposal"  # tracker output, never reviewed
    CORRECTED = "corrected"  # a reviewer drew or edited the box
    ACCEPTED = "accepted"  # a reviewer accepted the proposal as it was
    IMPORTED = "imported"  # imported ground truth
    INTERPOLATED = "interpolated"  # linear interpolation between keyframes
    NONE = "none"  # nothing known for this frame yet

    @property
    def is_reviewed(self) -> bool:
        return self in (BoxSource.CORRECTED, BoxSource.ACCEPTED)


@dataclass(frozen=True, slots=True)
class FrameLabel:
    """The resolved label of one track on one frame (what the UI shows and export writes)."""

    frame: int
    box: Box | None
    state: FrameState = FrameState.PRESENT
    source: BoxSource = BoxSource.NONE
    reviewer: str | None = None
    time: float | None = None  # unix seconds of the edit / proposal
    confidence: float | None = None  # tracker confidence in [0, 1], proposals only
    status: TrackStatus | None = None  # tracker status, proposals only
    run_id: str | None = None  # the tracking run that proposed it

    @property
    def is_keyframe(self) -> bool:
        # Keyframes are what a reviewer drew, corrected or accepted: tracker output never
        # overwrites them.
        return self.source.is_reviewed


@dataclass(frozen=True, slots=True)
class SequenceInfo:
    """What is known of a frame sequence, whatever its origin (video, folder, session)."""

    width: int
    height: int
    fps: float
    frame_count: int
    source: str = ""
    name: str = ""
