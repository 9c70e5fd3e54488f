"""NanoTrack v2's two ONNX nets run by hand (cv2.dnn, or ONNX Runtime: :mod:`.nanort`): a template encoded once, a search anywhere.

``cv2.TrackerNano`` keeps its own search centre and re-reads nothing but the next frame, so a
caller cannot ask "is the target at DroTrack's box?" or "is it anywhere in this wider window?"
without re-initialising it (which replaces the template with whatever box it is given).
:class:`NanoNets` exposes the pieces instead:

* :meth:`NanoNets.template`: the 127x127 exemplar crop around a box (context 0.5, the frame's
  mean colour as padding), through the backbone, once per reviewed box;
* :meth:`NanoNets.search`: a 255x255 crop centred anywhere, at any scale, through backbone +
  head, and the pysot/NanoTrack post-processing: softmax score map, scale and ratio penalty,
  Hanning window, box regression at the best cell and the learning-rate smoothing of the size.
  Besides the box it returns what the score map says about itself (:class:`SearchResult`: the
  raw peak, a distractor's peak, the map's sharpness), which the confidence of ``nano`` and
  ``hybrid`` is built from.

:class:`NanoTrackPy` is ``cv2.TrackerNano`` rebuilt on these pieces, with OpenCV 5's
arithmetic: the exemplar side from the integer ``w + h``, a search crop 255/127 of it, the
scale penalty against the target's size (OpenCV 4's source compared it with the target's
*position*, and cropped twice the exemplar), the tracking score as the windowed, penalised
score, the size clipped to [10, frame side]. One step equals cv2.TrackerNano's box and score
on the real sequences (``tests/test_nanosearch.py``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box

EXEMPLAR = 127
INSTANCE = 255
STRIDE = 16
SCORE_SIZE = 16  # (255 - 127) / 16 + 8: the head's output map


@dataclass(frozen=True)
class NanoSearchParams:
    """NanoTrack's post-processing constants (OpenCV's values)."""

    window_influence: float = 0.455  # weight of the Hanning window against the score
    penalty_k: float = 0.055  # scale / aspect change penalty
    lr: float = 0.37  # how fast the size follows the regression (times the cell's score)
    context: float = 0.5  # context around the box in the exemplar crop, in (w + h)

    def __post_init__(self) -> None:
        for name in ("window_influence", "penalty_k", "lr", "context"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 <= v <= 10.0:
                raise InputError(f"parameter nano.{name}={v!r}: must be a number in [0, 10]")


@dataclass(frozen=True)
class Template:
    """The backbone's features of one exemplar crop, and the box they were taken from."""

    features: np.ndarray  # (1, 48, 8, 8) float32
    box: Box


@dataclass(frozen=True)
class SearchResult:
    """One search: the box NanoTrack reports and what its score map says."""

    box: Box  # centre at the best cell, size smoothed by lr (what TrackerNano reports, unclipped to ints)
    regressed: Box  # the best cell's own regressed box (no smoothing)
    score: float  # softmax score of the best cell, in [0, 1]
    pscore: float  # the best cell's penalised, windowed score (cv2's getTrackingScore)
    peak: float  # the raw map's maximum (wherever it is)
    second: float  # the best raw score off the chosen box: a look-alike
    sharpness: float  # peak minus the map's mean: a flat map has seen nothing
    scale: float  # full-res px per search-crop px (the crop's reach / 255)
    lr: float  # how far ``box``'s size moved from the given size to ``regressed``'s
    ms: float

    @property
    def margin(self) -> float:
        """How far the chosen cell stands above any distractor (in score)."""
        return self.score - self.second


def hanning_window() -> np.ndarray:
    # cv2.createHanningWindow: sqrt of the outer product (TrackerNano's window).
    return cv2.createHanningWindow((SCORE_SIZE, SCORE_SIZE), cv2.CV_32F)


def instance_side(cells: int) -> int:
    """The search crop's side (px) whose features give a ``cells`` x ``cells`` score map
    (255 for NanoTrack's 16: the exemplar's 127 plus a 16 px stride per cell beyond 8)."""
    return EXEMPLAR + (cells - 8) * STRIDE


def _grid(cells: int) -> np.ndarray:
    return (np.arange(cells, dtype=np.float32) - cells // 2) * STRIDE + instance_side(cells) // 2


_GRID = _grid(SCORE_SIZE)

#: The head's last reshape of the pixel-wise correlation, ``[1, -1, 16, 16]`` as int64: the
#: only place its graph fixes the score map's size (the correlation itself takes any size).
_MAP_SHAPE = np.array([1, -1, SCORE_SIZE, SCORE_SIZE], "<i8").tobytes()


def read_cv2(raw: bytes) -> "cv2.dnn.Net":
    """An ONNX model's bytes as a cv2.dnn net (the default runtime; :mod:`.nanort` has another)."""
    return cv2.dnn.readNetFromONNX(np.frombuffer(raw, np.uint8))


def head_for(path: Path, cells: int, read: "Callable[[bytes], Any]" = read_cv2) -> "cv2.dnn.Net":
    """NanoTrack's head for a ``cells`` x ``cells`` search feature map: the ONNX file's map
    shape constant rewritten in memory (same weights; ``cells`` = 16 is the file as it is),
    loaded by ``read``. Raises ValueError when the file does not hold that constant exactly once."""
    raw = path.read_bytes()
    if cells == SCORE_SIZE:
        return read(raw)
    n = raw.count(_MAP_SHAPE)
    if n != 1:  # one initializer, shared by the cls and reg branches
        raise ValueError(f"{path.name}: the score map shape constant found {n} times, expected once")
    return read(raw.replace(_MAP_SHAPE, np.array([1, -1, cells, cells], "<i8").tobytes()))


def _crop(frame: np.ndarray, cx: float, cy: float, original: int, size: int) -> np.ndarray:
    """``original`` x ``original`` px around ``(cx, cy)`` resized to ``size``; outside the frame
    padded with the frame's mean colour (TrackerNano's getSubwindow, its integer rounding kept)."""
    h, w = frame.shape[:2]
    original = max(1, int(original))
    c = (original + 1) // 2
    x0, y0 = int(cx) - c, int(cy) - c
    x1, y1 = x0 + original, y0 + original
    if x0 >= 0 and y0 >= 0 and x1 <= w and y1 <= h:
        return cv2.resize(frame[y0:y1, x0:x1], (size, size))
    # The mean of the whole frame only where padding is needed: same pixels, less work.
    mean = np.array(cv2.mean(frame)[: frame.shape[2]])
    value = [float(v) for v in (mean.round() if frame.dtype == np.uint8 else mean)]
    sx0, sy0, sx1, sy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if sx0 < sx1 and sy0 < sy1:
        # copyMakeBorder, not a filled array and a copy: a large target's crop (boat1's, 937 px
        # square, most of it past the frame) costs 0.5 ms instead of 4.3.
        patch = cv2.copyMakeBorder(frame[sy0:sy1, sx0:sx1], sy0 - y0, y1 - sy1, sx0 - x0, x1 - sx1,
                                   cv2.BORDER_CONSTANT, value=value)
    else:
        patch = np.empty((original, original, frame.shape[2]), frame.dtype)
        patch[:] = np.array(value, dtype=frame.dtype)
    return cv2.resize(patch, (size, size))


def _blob(crop: np.ndarray) -> np.ndarray:
    """``cv2.dnn.blobFromImage(crop, 1.0, swapRB=True)``: the same floats at a fifth of its
    cost (0.1 against 0.55 ms on a 255x255 crop, a tenth of a search)."""
    return np.ascontiguousarray(crop[:, :, ::-1].transpose(2, 0, 1), dtype=np.float32)[None]


def _size_cal(w: np.ndarray | float, h: np.ndarray | float) -> np.ndarray | float:
    pad = (w + h) * 0.5
    return np.sqrt((w + pad) * (h + pad))


def _recip_max(r: np.ndarray) -> np.ndarray:
    return np.maximum(r, 1.0 / r)


def exemplar_side(w: float, h: float, context: float) -> float:
    """Side (px, full resolution) of the square the exemplar crop covers for a w x h target
    (TrackerNano's update: the context from the integer w + h)."""
    s = int(w + h) * context
    return math.sqrt((w + s) * (h + s))


class NanoNets:
    """The backbone and head nets, loaded once by ``read`` (``cv2.dnn`` by default; any object
    with cv2.dnn.Net's ``setInput`` / ``forward`` will do: :class:`.nanort.OrtNet`);
    stateless between calls."""

    def __init__(self, models_dir: Path, files: tuple[str, str], params: NanoSearchParams | None = None,
                 read: "Callable[[bytes], Any]" = read_cv2) -> None:
        self._read = read
        self.backbone = read((models_dir / files[0]).read_bytes())
        self.head = read((models_dir / files[1]).read_bytes())
        self._head_path = models_dir / files[1]
        self._heads: dict[int, "cv2.dnn.Net | None"] = {SCORE_SIZE: self.head}
        self.params = params or NanoSearchParams()
        self.window = hanning_window()
        self._windows = {SCORE_SIZE: self.window}
        self._grids = {SCORE_SIZE: _GRID}

    def head_of(self, cells: int) -> "cv2.dnn.Net | None":
        """The head for a ``cells`` x ``cells`` map (built once; None where this model file
        cannot be rewritten for it, and the full map is used)."""
        if cells not in self._heads:
            try:
                self._heads[cells] = head_for(self._head_path, cells, self._read)
            except (ValueError, cv2.error, RuntimeError):  # nanort.OrtNet raises RuntimeError for a model it cannot load
                self._heads[cells] = None
            # The smaller map is the full map's inner cells (its crop the full crop's centre, at
            # the same scale): the full map's window cut to them keeps the motion prior per px
            # (a window over the fewer cells would pull harder toward the centre).
            k = (SCORE_SIZE - cells) // 2
            self._windows[cells] = np.ascontiguousarray(self.window[k:k + cells, k:k + cells])
            self._grids[cells] = _grid(cells)
        return self._heads[cells]

    def template(self, frame: np.ndarray, box: Box) -> Template:
        """Encode ``box`` of ``frame`` as the exemplar (TrackerNano's init)."""
        p = self.params
        # TrackerNano gets an int Rect: its centre and size are the rounded box's.
        cx, cy = box.x + box.w * 0.5, box.y + box.h * 0.5
        s = p.context * (box.w + box.h)
        side = math.sqrt((box.w + s) * (box.h + s))
        crop = _crop(frame, cx, cy, int(side), EXEMPLAR)
        self.backbone.setInput(_blob(crop))
        feats = self.backbone.forward().copy()
        return Template(feats, box)

    def features(self, frame: np.ndarray, cx: float, cy: float, side: int, size: int = INSTANCE) -> np.ndarray:
        self.backbone.setInput(_blob(_crop(frame, cx, cy, side, size)))
        return self.backbone.forward()

    def search(self, frame: np.ndarray, tmpl: Template, cx: float, cy: float, w: float, h: float,
               reach: float = 1.0, window_influence: float | None = None, cells: int = SCORE_SIZE) -> SearchResult:
        """Search for ``tmpl`` around ``(cx, cy)`` for a target of about ``w`` x ``h``.

        ``reach`` > 1 widens the search crop by that factor (re-detection: the target then
        appears smaller in the crop, and the scale penalty expects it so). ``window_influence``
        replaces the Hanning window's weight (lower: trust the appearance over the motion prior).
        ``cells`` < 16 searches a smaller crop at the same scale (a ``cells`` x ``cells`` map,
        ``instance_side(cells)`` px: 159 for 10): the backbone's cost falls with the crop's
        area, for a check where the target is expected near the centre.
        """
        t0 = time.perf_counter()
        p = self.params
        head = self.head_of(cells) if cells != SCORE_SIZE else self.head
        if head is None:
            cells, head = SCORE_SIZE, self.head
        inst = instance_side(cells)
        side = exemplar_side(w, h, p.context)
        # Crop px per full-res px: cv2 takes 127 / side, not 255 / the crop it resized.
        scale_z_eff = EXEMPLAR / side / reach
        crop_side = int(side * inst / EXEMPLAR * reach)
        head.setInput(tmpl.features, "input1")
        head.setInput(self.features(frame, cx, cy, crop_side, inst), "input2")
        cls, loc = head.forward(["output1", "output2"])
        cls = cls.reshape(2, cells, cells)
        loc = loc.reshape(4, cells, cells)
        m = np.maximum(cls[0], cls[1])
        e0, e1 = np.exp(cls[0] - m), np.exp(cls[1] - m)
        score = e1 / (e0 + e1)
        grid = self._grids[cells]
        gx = grid[None, :]
        gy = grid[:, None]
        x1, y1, x2, y2 = gx - loc[0], gy - loc[1], gx + loc[2], gy + loc[3]
        pw, ph = x2 - x1, y2 - y1
        tw, th = w * scale_z_eff, h * scale_z_eff
        with np.errstate(divide="ignore", invalid="ignore"):
            ref = _size_cal(tw, th)
            sc = _recip_max(_size_cal(pw, ph) / ref)
            rc = _recip_max((w / h) / (pw / ph))
            penalty = np.exp(-(rc * sc - 1.0) * p.penalty_k)
        penalty = np.nan_to_num(penalty, nan=0.0, posinf=0.0, neginf=0.0)
        wi = p.window_influence if window_influence is None else window_influence
        pscore = penalty * score * (1.0 - wi) + self._windows[cells] * wi
        best = np.unravel_index(int(np.argmax(pscore)), pscore.shape)
        bx1, by1, bx2, by2 = (float(a[best]) for a in (x1, y1, x2, y2))
        s_best = float(score[best])
        lr = float(penalty[best]) * s_best * p.lr
        rcx = cx + ((bx1 + bx2) / 2 - inst // 2) / scale_z_eff
        rcy = cy + ((by1 + by2) / 2 - inst // 2) / scale_z_eff
        rw, rh = (bx2 - bx1) / scale_z_eff, (by2 - by1) / scale_z_eff
        nw, nh = rw * lr + (1 - lr) * w, rh * lr + (1 - lr) * h
        # The best raw score away from the chosen cell (a look-alike), and the map's contrast.
        # Cells whose centre lies on the chosen box (one cell of margin) are the target itself
        # (a large target covers many cells): only a peak beyond them is a look-alike.
        on = (gx >= bx1 - STRIDE) & (gx <= bx2 + STRIDE) & (gy >= by1 - STRIDE) & (gy <= by2 + STRIDE)
        far = np.where(on, 0.0, score)
        ms = (time.perf_counter() - t0) * 1000.0
        return SearchResult(
            box=_box_c(rcx, rcy, nw, nh), regressed=_box_c(rcx, rcy, max(rw, 1e-3), max(rh, 1e-3)),
            score=s_best, pscore=float(pscore[best]), peak=float(score.max()), second=float(far.max()),
            sharpness=float(score.max() - score.mean()), scale=1.0 / scale_z_eff, lr=lr, ms=ms,
        )


def _box_c(cx: float, cy: float, w: float, h: float) -> Box:
    w, h = max(float(w), 0.0), max(float(h), 0.0)
    return Box(cx - w / 2, cy - h / 2, w, h)


class NanoTrackPy:
    """``cv2.TrackerNano`` on :class:`NanoNets`, with its state open: the template stays fixed
    while :meth:`move` puts the search centre (and size) wherever the caller knows better."""

    def __init__(self, nets: NanoNets) -> None:
        self.nets = nets
        self.tmpl: Template | None = None
        self.cx = self.cy = self.w = self.h = 0.0
        self._shape = (0, 0)

    @property
    def initialised(self) -> bool:
        return self.tmpl is not None

    @property
    def box(self) -> Box:
        return _box_c(self.cx, self.cy, self.w, self.h)

    def init(self, frame: np.ndarray, box: Box) -> float:
        """New template and state on ``box`` (cv2's integer rectangle of it, as TrackerNano);
        returns milliseconds."""
        t0 = time.perf_counter()
        x, y = int(round(box.x)), int(round(box.y))
        w, h = max(1, int(round(box.w))), max(1, int(round(box.h)))
        ib = Box(x, y, w, h)
        self.tmpl = self.nets.template(frame, ib)
        self.cx, self.cy, self.w, self.h = x + w * 0.5, y + h * 0.5, float(w), float(h)
        self._shape = frame.shape[:2]
        return (time.perf_counter() - t0) * 1000.0

    def move(self, box: Box) -> None:
        """Put the next search at ``box`` (centre and size) without touching the template."""
        self.cx, self.cy, self.w, self.h = box.cx, box.cy, max(box.w, 1.0), max(box.h, 1.0)

    def update(self, frame: np.ndarray, reach: float = 1.0, window_influence: float | None = None) -> SearchResult:
        """One step: search at the current state, move the state to the result (cv2's clipping:
        centre inside the frame, sides in [10, frame side])."""
        if self.tmpl is None:
            raise InputError("nano: update() before init()")
        r = self.nets.search(frame, self.tmpl, self.cx, self.cy, self.w, self.h, reach, window_influence)
        fh, fw = frame.shape[:2]
        b = r.box
        self.cx = min(max(b.cx, 0.0), float(fw))
        self.cy = min(max(b.cy, 0.0), float(fh))
        self.w = min(max(b.w, 10.0), float(fw))
        self.h = min(max(b.h, 10.0), float(fh))
        return r

    def int_box(self) -> Box:
        """The state as TrackerNano's update() reports it (integer rectangle, truncated)."""
        return Box(int(self.cx - self.w / 2), int(self.cy - self.h / 2), int(self.w), int(self.h))
