"""Letterboxing a frame into a browser canvas and mapping screen points back to image pixels.

viser stretches its background image over the whole canvas whatever the image's aspect, so the
review UI pads every frame to the canvas aspect before sending it. Everything the reviewer
draws comes back in normalised screen coordinates (0..1 from the canvas's top-left), and the
mapping to image pixels must undo exactly that padding. These functions are pure and
unit-tested because a one-pixel error here is a one-pixel error in every label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box

#: Canvas aspects beyond these are clamped: a 1-pixel-high window must not make us pad a frame
#: into a 100000-pixel-wide image.
MIN_ASPECT = 0.2
MAX_ASPECT = 5.0


@dataclass(frozen=True, slots=True)
class Letterbox:
    """Where an ``image_w`` x ``image_h`` image sits inside the padded picture sent to a client.

    All sizes are in *image* pixels: the padded picture is ``pad_w`` x ``pad_h`` with the image's
    top-left corner at ``(off_x, off_y)``; it is then resized by ``scale`` (<= 1) for sending.
    ``pad_w / pad_h`` equals the canvas aspect (up to rounding), so the browser's stretch is
    uniform.
    """

    image_w: int
    image_h: int
    pad_w: int
    pad_h: int
    off_x: int
    off_y: int
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.image_w <= 0 or self.image_h <= 0:
            raise InputError(f"image size must be positive, got {self.image_w}x{self.image_h}")
        if self.pad_w < self.image_w or self.pad_h < self.image_h:
            raise InputError(
                f"padded size {self.pad_w}x{self.pad_h} is smaller than the image "
                f"{self.image_w}x{self.image_h}"
            )
        if not (0.0 < self.scale <= 1.0):
            raise InputError(f"letterbox scale must be in (0, 1], got {self.scale!r}")

    @property
    def out_size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels of the picture actually sent (after ``scale``)."""
        return (max(1, round(self.pad_w * self.scale)), max(1, round(self.pad_h * self.scale)))


def letterbox(
    image_w: int, image_h: int, canvas_aspect: float | None, max_width: int | None = None
) -> Letterbox:
    """The letterbox that shows an image undistorted in a canvas of aspect ``width / height``.

    The image is centred; bars go left/right for a wide canvas, top/bottom for a tall one. An
    unknown or absurd aspect (None, NaN, <= 0) falls back to the image's own (no bars).
    ``max_width`` (output pixels) caps the sent picture's width, e.g. for a small window.
    """
    if image_w <= 0 or image_h <= 0:
        raise InputError(f"image size must be positive, got {image_w}x{image_h}")
    img_aspect = image_w / image_h
    if canvas_aspect is None or not math.isfinite(canvas_aspect) or canvas_aspect <= 0:
        canvas_aspect = img_aspect
    a = min(max(canvas_aspect, MIN_ASPECT), MAX_ASPECT)
    if a > img_aspect:  # canvas wider than the image: bars left and right
        pad_h = image_h
        pad_w = max(image_w, round(image_h * a))
    else:  # canvas taller (or equal): bars top and bottom
        pad_w = image_w
        pad_h = max(image_h, round(image_w / a))
    off_x = (pad_w - image_w) // 2
    off_y = (pad_h - image_h) // 2
    scale = 1.0
    if max_width is not None and max_width > 0 and pad_w > max_width:
        scale = max_width / pad_w
    return Letterbox(image_w, image_h, pad_w, pad_h, off_x, off_y, scale)


def screen_to_image(lb: Letterbox, u: float, v: float) -> tuple[float, float]:
    """Normalised screen point ``(u, v)`` (0..1 from the canvas top-left) -> image pixels.

    The result is continuous 0-based pixels and may lie outside the image (in a bar).
    """
    return (u * lb.pad_w - lb.off_x, v * lb.pad_h - lb.off_y)


def image_to_screen(lb: Letterbox, x: float, y: float) -> tuple[float, float]:
    """Inverse of :func:`screen_to_image`: image pixels -> normalised screen ``(u, v)``."""
    return ((x + lb.off_x) / lb.pad_w, (y + lb.off_y) / lb.pad_h)


def rect_to_box(
    lb: Letterbox,
    screen_a: tuple[float, float],
    screen_b: tuple[float, float],
    min_size: float = 2.0,
    canvas_px: tuple[int, int] | None = None,
) -> Box | None:
    """A dragged screen rectangle (any two opposite corners) -> a Box in image pixels.

    The box is clipped to the image. Returns None when what is left is smaller than
    ``min_size`` pixels on a side (a click, or a drag entirely in a letterbox bar), so that a
    stray click never becomes a label. ``canvas_px`` (the canvas's width, height in CSS
    pixels) removes the half pixel viser adds to pointer positions ((x + 0.5) / width).
    """
    for p in (screen_a, screen_b):
        if len(p) != 2 or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in p):
            raise InputError(f"screen point must be two finite numbers, got {p!r}")
    du = dv = 0.0
    if canvas_px is not None and canvas_px[0] > 0 and canvas_px[1] > 0:
        du, dv = 0.5 / canvas_px[0], 0.5 / canvas_px[1]
    x0, y0 = screen_to_image(lb, screen_a[0] - du, screen_a[1] - dv)
    x1, y1 = screen_to_image(lb, screen_b[0] - du, screen_b[1] - dv)
    box = Box.from_xyxy(x0, y0, x1, y1).clipped(lb.image_w, lb.image_h)
    if box.w < min_size or box.h < min_size:
        return None
    return box
