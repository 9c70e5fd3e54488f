"""Letterboxing a frame into a browser canvas and mapping screen points back to image pixels.

viser stretches its background image over the whole canvas whatever the image's aspect, so the
review UI pads every frame to the canvas aspect before sending it. Everything the reviewer
draws comes back in normalised screen coordinates (0..1 from the canvas's top-left), and the
mapping to image pixels must undo exactly that padding. These functions are pure and
unit-tested because a one-pixel error here is a one-pixel error in every label.
"""

from __future__ import annotations

import dataclasses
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


#: The closest zoom: 16 screen pixels per image pixel on a full-width frame.
MAX_ZOOM = 16.0


@dataclass(frozen=True, slots=True)
class ViewWindow:
    """The image region a (zoomed) canvas shows: ``(x0, y0)`` its top-left and ``w`` x ``h``
    its size, in image pixels (``w / h`` is the canvas aspect; it may reach past the image,
    which is then drawn as bars). The picture sent is ``out_w`` x ``out_h`` pixels."""

    image_w: int
    image_h: int
    x0: float
    y0: float
    w: float
    h: float
    out_w: int
    out_h: int
    zoom: float = 1.0

    @property
    def scale(self) -> float:
        """Output pixels per image pixel."""
        return self.out_w / self.w


def view_window(lb: Letterbox, zoom: float = 1.0, centre: tuple[float, float] | None = None) -> ViewWindow:
    """What the canvas of letterbox ``lb`` shows at ``zoom`` (1: the whole frame, fitted)
    centred on image point ``centre`` (default: the frame's centre; kept inside the frame).
    At zoom 1 it is exactly the letterbox."""
    if not math.isfinite(zoom):
        raise InputError(f"zoom must be a finite number, got {zoom!r}")
    z = min(max(float(zoom), 1.0), MAX_ZOOM)
    out_w, out_h = lb.out_size
    if z == 1.0:
        return ViewWindow(lb.image_w, lb.image_h, -lb.off_x, -lb.off_y, lb.pad_w, lb.pad_h, out_w, out_h)
    w, h = lb.pad_w / z, lb.pad_h / z
    cx, cy = centre if centre is not None else (lb.image_w / 2, lb.image_h / 2)
    if not (math.isfinite(cx) and math.isfinite(cy)):
        cx, cy = lb.image_w / 2, lb.image_h / 2
    # Keep the frame in view: the centre may go to the frame's edge, not beyond it.
    cx = min(max(cx, 0.0), float(lb.image_w))
    cy = min(max(cy, 0.0), float(lb.image_h))
    return ViewWindow(lb.image_w, lb.image_h, cx - w / 2, cy - h / 2, w, h, out_w, out_h, z)


def draft_window(win: ViewWindow) -> ViewWindow:
    """The same view at half the output pixels (playback on a machine that cannot render full
    frames in time): the image region and so every screen<->image mapping are unchanged."""
    return dataclasses.replace(win, out_w=max(1, win.out_w // 2), out_h=max(1, win.out_h // 2))


def zoom_about(win: ViewWindow, u: float, v: float, zoom: float, pad_w: float) -> tuple[float, float]:
    """The centre of the view at ``zoom`` that keeps the image point under normalised screen
    point ``(u, v)`` of ``win`` (the picture on screen) under the same screen point: zoom at
    the cursor. ``pad_w`` is the fitted view's width in image pixels (``Letterbox.pad_w``).
    Through :func:`screen_to_image`, the mapping drawing uses; :func:`view_window` may still
    move the centre to keep the frame in view."""
    for c in (u, v, zoom, pad_w):
        if not math.isfinite(c):
            raise InputError(f"zoom point must be finite numbers, got {(u, v, zoom, pad_w)!r}")
    z = min(max(zoom, 1.0), MAX_ZOOM)
    x, y = screen_to_image(win, u, v)
    w = pad_w / z
    h = w * win.h / win.w
    return (x + (0.5 - u) * w, y + (0.5 - v) * h)


def _window(lb: Letterbox | ViewWindow) -> tuple[float, float, float, float]:
    if isinstance(lb, ViewWindow):
        return lb.x0, lb.y0, lb.w, lb.h
    return -lb.off_x, -lb.off_y, lb.pad_w, lb.pad_h


def screen_to_image(lb: Letterbox | ViewWindow, u: float, v: float) -> tuple[float, float]:
    """Normalised screen point ``(u, v)`` (0..1 from the canvas top-left) -> image pixels.

    The result is continuous 0-based pixels and may lie outside the image (in a bar).
    """
    x0, y0, w, h = _window(lb)
    return (x0 + u * w, y0 + v * h)


def image_to_screen(lb: Letterbox | ViewWindow, x: float, y: float) -> tuple[float, float]:
    """Inverse of :func:`screen_to_image`: image pixels -> normalised screen ``(u, v)``."""
    x0, y0, w, h = _window(lb)
    return ((x - x0) / w, (y - y0) / h)


def rect_to_box(
    lb: Letterbox | ViewWindow,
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


def edit_from_drag(box: Box, rect: Box, tol: float) -> Box | None:
    """The box after a drag that started on one of its corners or edges, or None when the
    drag did not start there (then it draws a new box).

    viser reports only the dragged rectangle (its min and max corners, not which was the
    start), so the start is the rectangle's corner lying on ``box``'s corner (within ``tol``
    image pixels) or on one of its edges; the opposite corner is where it was dropped. A
    corner moves both its edges, an edge only itself. The result is normalised (a corner
    dragged past the opposite one flips the box). A drag that ends near the opposite corner
    (or edge) is a redraw of about the same box, not an edit: None.
    """
    if tol <= 0 or box.is_empty():
        return None
    rc = [(rect.x, rect.y), (rect.x2, rect.y), (rect.x, rect.y2), (rect.x2, rect.y2)]
    opposite = {0: 3, 1: 2, 2: 1, 3: 0}
    bx = {"l": box.x, "r": box.x2}
    by = {"t": box.y, "b": box.y2}
    best: tuple[float, int, str, str] | None = None
    for i, (px, py) in enumerate(rc):
        for hx, vx in bx.items():
            for hy, vy in by.items():
                d = max(abs(px - vx), abs(py - vy))
                if d <= tol and (best is None or d < best[0]):
                    best = (d, i, hx, hy)
    x1, y1, x2, y2 = box.as_xyxy()
    far_x, far_y = 0.5 * box.w, 0.5 * box.h  # "near the opposite side": a redraw
    if best is not None:
        _d, i, hx, hy = best
        ex, ey = rc[opposite[i]]
        ox, oy = (x2 if hx == "l" else x1), (y2 if hy == "t" else y1)
        if abs(ex - ox) < far_x and abs(ey - oy) < far_y:
            return None
        x1, x2 = (ex, x2) if hx == "l" else (x1, ex)
        y1, y2 = (ey, y2) if hy == "t" else (y1, ey)
        return Box.from_xyxy(x1, y1, x2, y2)
    # An edge: a rectangle corner on it, inside its span.
    for i, (px, py) in enumerate(rc):
        ex, ey = rc[opposite[i]]
        if box.y - tol <= py <= box.y2 + tol:
            if abs(px - box.x) <= tol and abs(ex - x2) >= far_x:
                return Box.from_xyxy(ex, y1, x2, y2)
            if abs(px - box.x2) <= tol and abs(ex - x1) >= far_x:
                return Box.from_xyxy(x1, y1, ex, y2)
        if box.x - tol <= px <= box.x2 + tol:
            if abs(py - box.y) <= tol and abs(ey - y2) >= far_y:
                return Box.from_xyxy(x1, ey, x2, y2)
            if abs(py - box.y2) <= tol and abs(ey - y1) >= far_y:
                return Box.from_xyxy(x1, y1, x2, ey)
    return None
