"""Drawing a frame's labels into the frame and encoding the letterboxed JPEG sent to a browser.

viser has no 2D overlay API (scene objects live in 3D and drift off the background when the
camera moves), so boxes, tracked corners, search area and segment are drawn into the pixels
with cv2, then the picture is padded to the client's canvas aspect and JPEG-encoded once.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Generic, TypeVar

import cv2
import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box, BoxSource, FrameState, TrackStatus
from drotrack_annotate.ui.layout import Letterbox, ViewWindow

#: BGR colour per label source: what a reviewer must tell apart at a glance.
SOURCE_COLOURS: dict[BoxSource, tuple[int, int, int]] = {
    BoxSource.PROPOSAL: (0, 200, 255),  # amber: tracker output, not yet reviewed
    BoxSource.CORRECTED: (255, 0, 255),  # magenta: a reviewer drew it
    BoxSource.ACCEPTED: (0, 220, 0),  # green: a reviewer accepted the proposal
    BoxSource.IMPORTED: (255, 200, 0),  # cyan-blue: imported ground truth
    BoxSource.INTERPOLATED: (200, 200, 200),  # grey: between keyframes
    BoxSource.NONE: (128, 128, 128),
}
CORNER_COLOUR = (0, 255, 255)  # yellow dots: the corners the tracker follows
SEARCH_COLOUR = (255, 128, 0)  # blue: the search area
SEGMENT_COLOUR = (0, 128, 255)  # orange: the FCM segment
GHOST_COLOUR = (255, 255, 255)  # white dashes: the box of the run chosen in "Show run"
BAR_COLOUR = (24, 24, 24)  # letterbox bars: dark, not black, so they read as "outside"


@dataclass(frozen=True, slots=True)
class Overlay:
    """What to draw on one frame. Hashable, so that a rendered JPEG can be cached by it.

    ``corners`` is a tuple of ``(x, y)`` image pixels; ``segment`` a polygon as ``(x, y)``
    tuples (or a box's four corners).
    """

    box: Box | None = None
    source: BoxSource = BoxSource.NONE
    state: FrameState = FrameState.PRESENT
    confidence: float | None = None
    status: TrackStatus | None = None
    corners: tuple[tuple[float, float], ...] = ()
    search_area: Box | None = None
    segment: tuple[tuple[float, float], ...] = ()
    ghost: Box | None = None  # another run's box for the same frame, to compare (dashed)
    caption: str = ""


def _pt(x: float, y: float) -> tuple[int, int]:
    return (int(round(x)), int(round(y)))


def _thickness(img: np.ndarray) -> int:
    # 2 px up to 1280 wide: visible (and surviving JPEG's chroma subsampling); the outline is
    # drawn outside the box, so even a 10 px target keeps every one of its pixels.
    return max(2, round(img.shape[1] / 640))


def outline_box(box: Box, t: int) -> Box:
    """Where a box's outline of thickness ``t`` is drawn: just outside it (a 1 px gap), so
    the line never covers the box's own pixels (small drone targets are a few pixels)."""
    o = t // 2 + 1.5
    return Box(box.x - o, box.y - o, box.w + 2 * o, box.h + 2 * o)


def _dashed_rect(img: np.ndarray, box: Box, colour: tuple[int, int, int], t: int) -> None:
    x1, y1, x2, y2 = (int(round(v)) for v in box.as_xyxy())
    dash = max(4, 4 * t)
    for a, b, horiz, fixed in ((x1, x2, True, y1), (x1, x2, True, y2), (y1, y2, False, x1),
                               (y1, y2, False, x2)):
        for s in range(a, b, 2 * dash):
            e = min(s + dash, b)
            p, q = ((s, fixed), (e, fixed)) if horiz else ((fixed, s), (fixed, e))
            cv2.line(img, p, q, colour, t, cv2.LINE_8)  # no anti-aliasing bleeding into the box


def draw_overlay(frame_bgr: np.ndarray, ov: Overlay) -> np.ndarray:
    """A copy of ``frame_bgr`` (H, W, 3) uint8 BGR with ``ov`` drawn into it."""
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or frame_bgr.dtype != np.uint8:
        raise InputError(f"frame must be (H, W, 3) uint8, got {frame_bgr.shape} {frame_bgr.dtype}")
    img = frame_bgr.copy()
    t = _thickness(img)
    if ov.search_area is not None and not ov.search_area.is_empty():
        _dashed_rect(img, ov.search_area, SEARCH_COLOUR, max(1, t - 1))
    if len(ov.segment) >= 3:
        pts = np.array([_pt(x, y) for x, y in ov.segment], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, SEGMENT_COLOUR, max(1, t - 1), cv2.LINE_AA)
    r = max(2, t)
    for x, y in ov.corners:
        cv2.circle(img, _pt(x, y), r, CORNER_COLOUR, -1, cv2.LINE_AA)
    if ov.ghost is not None and not ov.ghost.is_empty():
        _dashed_rect(img, ov.ghost, GHOST_COLOUR, max(1, t - 1))
    colour = SOURCE_COLOURS.get(ov.source, SOURCE_COLOURS[BoxSource.NONE])
    if ov.box is not None and not ov.box.is_empty() and ov.state in (
        FrameState.PRESENT, FrameState.OCCLUDED
    ):
        out = outline_box(ov.box, t)
        if ov.state is FrameState.OCCLUDED or ov.status is TrackStatus.LOST:
            _dashed_rect(img, out, colour, t)  # dashed: "the box is a guess"
        else:
            x1, y1, x2, y2 = out.as_xyxy()
            cv2.rectangle(img, _pt(x1, y1), _pt(x2, y2), colour, t, cv2.LINE_8)
    caption = ov.caption
    if caption:
        scale = img.shape[1] / 1600
        (tw, th), base = cv2.getTextSize(caption, cv2.FONT_HERSHEY_SIMPLEX, scale, 1 + t // 2)
        # Top-right: clear of viser's toasts (top-left) and its axes gizmo (bottom-left).
        x0 = max(0, img.shape[1] - tw - 16)
        cv2.rectangle(img, (x0, 0), (img.shape[1], th + base + 12), (0, 0, 0), -1)
        cv2.putText(img, caption, (x0 + 8, th + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, colour,
                    1 + t // 2, cv2.LINE_AA)
    return img


def pad_to_letterbox(img_bgr: np.ndarray, lb: Letterbox) -> np.ndarray:
    """``img_bgr`` (image_h, image_w, 3) padded to ``lb`` and resized by ``lb.scale``."""
    h, w = img_bgr.shape[:2]
    if (w, h) != (lb.image_w, lb.image_h):
        raise InputError(f"frame is {w}x{h}, letterbox expects {lb.image_w}x{lb.image_h}")
    right = lb.pad_w - lb.image_w - lb.off_x
    bottom = lb.pad_h - lb.image_h - lb.off_y
    out = img_bgr
    if lb.off_x or lb.off_y or right or bottom:
        out = cv2.copyMakeBorder(img_bgr, lb.off_y, bottom, lb.off_x, right,
                                 cv2.BORDER_CONSTANT, value=BAR_COLOUR)
    if lb.scale < 1.0:
        # The whole padded picture is scaled (not the frame, then padded) so that the frame's
        # place stays exactly where layout.py says, with no rounding of the bars. Linear is
        # 7x faster than area at 1280->956 and indistinguishable above half size.
        interp = cv2.INTER_LINEAR if lb.scale >= 0.5 else cv2.INTER_AREA
        out = cv2.resize(out, lb.out_size, interpolation=interp)
    return out


def encode_jpeg(img_bgr: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of a BGR uint8 image (q80: sharp box edges at ~60 KiB for 1280x720)."""
    ok, buf = cv2.imencode(".jpg", img_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"could not JPEG-encode a {img_bgr.shape} image")
    return buf.tobytes()


def render_jpeg(frame_bgr: np.ndarray, ov: Overlay, lb: Letterbox | ViewWindow, quality: int = 80) -> bytes:
    """The letterboxed (or zoomed) JPEG a client is shown for one frame and its overlay."""
    if isinstance(lb, ViewWindow) and lb.zoom > 1.0:
        return encode_jpeg(render_zoomed(frame_bgr, ov, lb), quality)
    if isinstance(lb, ViewWindow):
        raise InputError("render a zoom-1 view through its Letterbox")
    return encode_jpeg(pad_to_letterbox(draw_overlay(frame_bgr, ov), lb), quality)


def _map_box(b: Box | None, s: float, x0: float, y0: float) -> Box | None:
    if b is None:
        return None
    return Box((b.x - x0) * s, (b.y - y0) * s, b.w * s, b.h * s)


def render_draft(half_bgr: np.ndarray, ov: Overlay, win: ViewWindow, quality: int = 80) -> bytes:
    """The JPEG of ``win`` (any zoom, usually a :func:`~drotrack_annotate.ui.layout.draft_window`)
    made from the frame decoded at half size (``FrameStore.frame(i, half=True)``): playback's
    frames when full ones cannot be rendered in time (decoding at half size is 3x cheaper).
    ``ov`` and ``win`` stay in full-frame pixels."""
    return encode_jpeg(render_zoomed(half_bgr, ov, win, src_scale=0.5), quality)


def render_zoomed(frame_bgr: np.ndarray, ov: Overlay, win: ViewWindow, src_scale: float = 1.0) -> np.ndarray:
    """The window ``win`` of the frame, magnified to ``win.out_w`` x ``win.out_h``, with the
    overlay drawn afterwards in screen pixels (outlines stay thin at any zoom). ``frame_bgr``
    is the frame scaled by ``src_scale`` (0.5: decoded at half size)."""
    s = win.scale
    k = s / src_scale  # output pixels per pixel of frame_bgr
    m = np.array([[k, 0.0, -win.x0 * s], [0.0, k, -win.y0 * s]], np.float64)
    # Nearest above 3x: a zoomed-in reviewer wants to see the pixels, not a blur of them.
    interp = cv2.INTER_NEAREST if s >= 3 else cv2.INTER_LINEAR
    img = cv2.warpAffine(frame_bgr, m, (win.out_w, win.out_h), flags=interp,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=BAR_COLOUR)
    mp = lambda pts: tuple(((x - win.x0) * s, (y - win.y0) * s) for x, y in pts)  # noqa: E731
    mapped = Overlay(
        box=_map_box(ov.box, s, win.x0, win.y0), source=ov.source, state=ov.state,
        confidence=ov.confidence, status=ov.status, corners=mp(ov.corners),
        search_area=_map_box(ov.search_area, s, win.x0, win.y0), segment=mp(ov.segment),
        ghost=_map_box(ov.ghost, s, win.x0, win.y0),
        caption=f"{ov.caption}  zoom {win.zoom:g}x" if win.zoom > 1 else ov.caption,
    )
    return draw_overlay(img, mapped)


K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class LruCache(Generic[K, V]):
    """A small thread-safe LRU cache (viser callbacks run on a thread pool)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise InputError(f"cache capacity must be >= 1, got {capacity}")
        self._cap = capacity
        self._d: OrderedDict[K, V] = OrderedDict()
        self._pending: dict[K, threading.Event] = {}
        self._lock = threading.Lock()

    def get_or_make(self, key: K, make: Callable[[], V]) -> V:
        """The cached value, or ``make()``'s (made once even if several threads ask at once:
        a prefetch and the step it anticipated must not both decode the frame)."""
        while True:
            with self._lock:
                if key in self._d:
                    self._d.move_to_end(key)
                    return self._d[key]
                pending = self._pending.get(key)
                if pending is None:
                    pending = self._pending[key] = threading.Event()
                    break
            pending.wait(10.0)  # then look again (made, or the maker failed: make it here)
        try:
            value = make()  # outside the lock: decoding/encoding must not serialise all clients
            with self._lock:
                self._d[key] = value
                self._d.move_to_end(key)
                while len(self._d) > self._cap:
                    self._d.popitem(last=False)
            return value
        finally:
            with self._lock:
                self._pending.pop(key, None)
            pending.set()

    def peek(self, key: K) -> V | None:
        """The cached value or None, never making it (the player asks what is ready)."""
        with self._lock:
            return self._d.get(key)

    def discard_where(self, pred: Callable[[K], bool]) -> None:
        with self._lock:
            for k in [k for k in self._d if pred(k)]:
                del self._d[k]

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)
