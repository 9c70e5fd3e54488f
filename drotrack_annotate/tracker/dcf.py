"""A discriminative correlation filter (not in the paper): the target's appearance as a
translation filter, learnt online, beside the corner flow.

DroTrack's corners fail where a correlation filter holds: a target faster than LK's window
(wakeboard4's rider, 25-30 px/frame in spray) and a target whose corners sit on something
else. This module is the multi-channel linear DCF of Danelljan et al. (DSST, BMVC 2014) /
the linear kernel of Henriques et al. (KCF, TPAMI 2015), written with numpy's FFT:

- a search window ``padding`` times the box (at least ``min_window`` px on each side, so a
  small fast target stays inside it), resized once to a fixed grid of ``cell``-px cells
  (``model_side`` px on its longer side), so one frame costs the same whatever the box size;
- features per cell: 9 unsigned gradient-orientation channels (HOG-like, block-normalised),
  the mean grey level and, optionally, Lab's a/b; times a cosine window;
- the filter ``H = Y conj(X) / (sum |X|^2 + lambda)``, its numerator and denominator updated
  with rate ``learning_rate`` on the frames the tracker trusts;
- its confidence is the peak-to-sidelobe ratio (PSR, Bolme et al., MOSSE, CVPR 2010) of the
  response: high on a clear single peak, low when the target is occluded or gone.

Coordinates are full-resolution pixels (the window is resized to the grid anyway, so the
tracker's half-size mode changes nothing here). Every function is pure: the model is a frozen
value and :func:`learn` returns a new one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import DCFParams

_BINS = 9  # unsigned gradient orientations, as in HOG
#: An angle in [0, 2 pi] times _BINS / pi falls in [0, 18]: its unsigned orientation bin.
_MOD_BINS = np.arange(2 * _BINS + 1, dtype=np.intp) % _BINS


@functools.lru_cache(maxsize=64)
def _cell_offsets(hh: int, ww: int, cell: int, gw: int) -> np.ndarray:
    """(hh, ww) intp: each pixel's cell index times _BINS (the grid is fixed per model, so
    this is built once, not on every frame). Read-only: callers add to a copy."""
    out = ((np.arange(hh) // cell)[:, None] * gw + (np.arange(ww) // cell)[None, :]) * _BINS
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class DCFModel:
    """A learnt filter and the geometry it was learnt with.

    Spectra are real-input half spectra (``rfft2``: gw // 2 + 1 columns). ``num``:
    (gh, gw//2+1, C) complex128, the numerator ``Y * conj(X)`` (running average); ``den``:
    (gh, gw//2+1) float64, ``sum_c |X_c|^2`` (running average); ``label``: (gh, gw//2+1)
    complex128, the spectrum of the desired Gaussian response (peak at cell (0, 0));
    ``window``: (gh, gw) float32 cosine window; ``grid``: (gw, gh) cells; ``pad``: the search
    window's size over the box's (x, y), fixed at init so the window follows the box's scale.
    """

    num: np.ndarray
    den: np.ndarray
    label: np.ndarray
    window: np.ndarray
    grid: tuple[int, int]
    pad: tuple[float, float]


@dataclass(frozen=True)
class DCFDetection:
    """One detection: where the response peaks and how clearly."""

    centre: tuple[float, float]  # full-res px
    psr: float  # peak-to-sidelobe ratio of the response
    peak: float  # the response's maximum (about 1 on the training patch itself)
    scale: float = 1.0  # the window scale that gave the peak (1 when only one is searched)
    # The searched window's windowed features' half spectrum, (gh, gw//2+1, C) complex, and
    # the peak's offset from the window centre in cells (x, y): :func:`learn_at_peak` reuses
    # them instead of sampling the frame again.
    xf: np.ndarray | None = None
    offset: tuple[float, float] = (0.0, 0.0)


def geometry(size: tuple[float, float], p: DCFParams) -> tuple[tuple[int, int], tuple[float, float]]:
    """The grid (gw, gh) in cells and the window/box ratio (x, y) for a box of ``size``."""
    w, h = max(size[0], 1.0), max(size[1], 1.0)
    ww, wh = max(p.padding * w, p.min_window), max(p.padding * h, p.min_window)
    k = p.model_side / max(ww, wh)
    gw = max(4, int(round(ww * k / p.cell)))
    gh = max(4, int(round(wh * k / p.cell)))
    return (gw, gh), (ww / w, wh / h)


def patch(frame: np.ndarray, centre: tuple[float, float], wsize: tuple[float, float], out: tuple[int, int]) -> np.ndarray:
    """The ``wsize`` (w, h) window of ``frame`` around ``centre`` resized to ``out`` (w, h) px.

    Parts outside the frame repeat its border (a target near the edge keeps a full window).
    """
    fh, fw = frame.shape[:2]
    x0 = int(math.floor(centre[0] - wsize[0] / 2))
    y0 = int(math.floor(centre[1] - wsize[1] / 2))
    x1 = x0 + max(1, int(round(wsize[0])))
    y1 = y0 + max(1, int(round(wsize[1])))
    a, b, c, d = max(0, x0), max(0, y0), min(fw, x1), min(fh, y1)
    if c <= a or d <= b:
        # Entirely outside: the nearest border pixels stand in (the response will be flat).
        a, b = min(max(0, x0), fw - 1), min(max(0, y0), fh - 1)
        c, d = a + 1, b + 1
    roi = frame[b:d, a:c]
    if (a, b, c, d) != (x0, y0, x1, y1):
        roi = cv2.copyMakeBorder(roi, b - y0 if b > y0 else 0, y1 - d if y1 > d else 0, a - x0 if a > x0 else 0, x1 - c if x1 > c else 0, cv2.BORDER_REPLICATE)
    step = int(min(roi.shape[1] / out[0], roi.shape[0] / out[1]) / 2)
    if step >= 2:
        # A large window (boat1: 800x390 px into 96x48) is first subsampled to about twice the
        # grid (cells pool 4x4 px anyway): INTER_AREA over the full crop cost ~2 ms a frame.
        roi = roi[::step, ::step]
    interp = cv2.INTER_AREA if roi.shape[1] > out[0] else cv2.INTER_LINEAR
    return cv2.resize(roi, out, interpolation=interp)


def features(img: np.ndarray, grid: tuple[int, int], color: bool) -> np.ndarray:
    """(gh, gw, C) float32 cell features of a BGR uint8 patch of exactly ``gw * cell`` x
    ``gh * cell`` px (grid ``(gw, gh)`` cells).

    Channels: 9 gradient orientations (magnitude-weighted, averaged per cell, normalised by the
    gradient energy of the 3x3 cells around, clipped), the cell's mean grey level (centred),
    and with ``color`` Lab's a and b (centred).
    """
    gw, gh = grid
    hh, ww = img.shape[:2]
    cell = ww // gw
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32) * (1.0 / 255.0)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    # One bincount over (cell, orientation) pools every channel at once; the orientation is
    # folded to unsigned (opposite gradients alike) by a table instead of a modulo.
    b = _MOD_BINS.take((ang * (_BINS / math.pi)).astype(np.int32))
    b += _cell_offsets(hh, ww, cell, gw)
    hog = np.bincount(b.ravel(), weights=mag.ravel(), minlength=gh * gw * _BINS)
    hog = hog.reshape(gh, gw, _BINS).astype(np.float32) * (1.0 / (cell * cell))
    energy = cv2.blur((hog * hog).sum(axis=2), (3, 3), borderType=cv2.BORDER_REFLECT)
    hog = np.minimum(hog / np.sqrt(energy + 1e-4)[..., None], 0.4)  # clipped as HOG's 0.2 of a 4-cell block
    # Each cell's mean: INTER_AREA at an integer factor is the same sums (checked bit for bit
    # against ``reshape(gh, cell, gw, cell).mean(axis=(1, 3))``) at a ninth of numpy's cost.
    mean = cv2.resize(gray, (gw, gh), interpolation=cv2.INTER_AREA)
    chans = [hog, (mean - 0.5)[..., None]]
    if color:
        lab = cv2.cvtColor(img, cv2.COLOR_BGR2Lab).astype(np.float32).reshape(gh, cell, gw, cell, 3).mean(axis=(1, 3))
        chans.append((lab[..., 1:] - 128.0) * (1.0 / 128.0))
    return np.concatenate(chans, axis=2)


def _cosine(grid: tuple[int, int]) -> np.ndarray:
    gw, gh = grid
    return np.outer(np.hanning(gh + 2)[1:-1], np.hanning(gw + 2)[1:-1]).astype(np.float32)


def _label(grid: tuple[int, int], sigma: float) -> np.ndarray:
    """FFT of a Gaussian of ``sigma`` cells peaking at cell (0, 0) (circularly)."""
    gw, gh = grid
    ys = np.arange(gh) - gh // 2
    xs = np.arange(gw) - gw // 2
    g = np.exp(-0.5 * (ys[:, None] ** 2 + xs[None, :] ** 2) / sigma**2)
    g = np.roll(g, (-(gh // 2), -(gw // 2)), axis=(0, 1))
    return np.fft.rfft2(g)


def _sample(frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], grid: tuple[int, int], pad: tuple[float, float], p: DCFParams) -> np.ndarray:
    gw, gh = grid
    wsize = (size[0] * pad[0], size[1] * pad[1])
    return features(patch(frame, centre, wsize, (gw * p.cell, gh * p.cell)), grid, p.color)


def init_model(frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: DCFParams) -> DCFModel:
    """A filter learnt from one frame (the reviewer's box): the geometry is fixed here."""
    grid, pad = geometry(size, p)
    k = grid[0] / (size[0] * pad[0])  # cells per px
    sigma = max(0.5, math.sqrt(size[0] * size[1]) * k * p.sigma_factor)
    window = _cosine(grid)
    label = _label(grid, sigma)
    x = np.fft.rfft2(_sample(frame, centre, size, grid, pad, p) * window[..., None], axes=(0, 1))
    return DCFModel(num=label[..., None] * np.conj(x), den=(x.real**2 + x.imag**2).sum(axis=2), label=label, window=window, grid=grid, pad=pad)


def learn(model: DCFModel, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: DCFParams) -> DCFModel:
    """``model`` updated with the box at ``centre`` of ``size`` (rate ``p.learning_rate``)."""
    return _update(model, _spectrum(model, _sample(frame, centre, size, model.grid, model.pad, p)), p.learning_rate)


def _update(model: DCFModel, x: np.ndarray, r: float) -> DCFModel:
    # The numerator in place on a fresh array: the same operations, fewer (large) temporaries.
    num = model.label[..., None] * np.conj(x)
    num *= r
    num += (1 - r) * model.num
    den = (1 - r) * model.den + r * (x.real**2 + x.imag**2).sum(axis=2)  # its dtype follows x's
    return DCFModel(num=num, den=den, label=model.label, window=model.window, grid=model.grid, pad=model.pad)


def learn_at_peak(model: DCFModel, det: DCFDetection, p: DCFParams) -> DCFModel:
    """``model`` updated with the window centred on ``det``'s peak, made by shifting the
    searched window's spectrum (a phase ramp, sub-cell) instead of sampling the frame again:
    half the stage's cost. The wrapped-around border is where the cosine window is near zero
    for the few-cell shifts of one frame; a scale other than 1 or a missing spectrum samples
    again (``learn``) -- the caller passes the frame for that."""
    assert det.xf is not None
    gh, gw = model.window.shape
    u = np.fft.rfftfreq(gw)[None, :]
    v = np.fft.fftfreq(gh)[:, None]
    ramp = np.exp(2j * np.pi * (u * det.offset[0] + v * det.offset[1]))
    return _update(model, det.xf * ramp[..., None], p.learning_rate)


def _spectrum(model: DCFModel, feats: np.ndarray) -> np.ndarray:
    # Real input: the half spectrum (rfft) is all there is, at half the cost.
    return np.fft.rfft2(feats * model.window[..., None], axes=(0, 1))


def _response_f(model: DCFModel, z: np.ndarray, lam: float) -> np.ndarray:
    return np.fft.irfft2((model.num * z).sum(axis=2) / (model.den + lam), s=model.window.shape)


def response(model: DCFModel, feats: np.ndarray, lam: float) -> np.ndarray:
    """(gh, gw) float64 correlation response; cell (0, 0) = no displacement."""
    return _response_f(model, _spectrum(model, feats), lam)


def psr(resp: np.ndarray, exclude: int) -> float:
    """Peak-to-sidelobe ratio: (peak - mean) / std of the response outside the
    ``(2 * exclude + 1)``-cell square around the peak (circularly)."""
    gh, gw = resp.shape
    iy, ix = np.unravel_index(int(np.argmax(resp)), resp.shape)
    ys = sorted({(iy + k) % gh for k in range(-exclude, exclude + 1)})
    xs = sorted({(ix + k) % gw for k in range(-exclude, exclude + 1)})
    sq = resp[np.ix_(ys, xs)]
    n = resp.size - sq.size
    if n < 2:
        return 0.0
    # The sidelobe's moments from the whole map's minus the square's (no mask to build).
    m1 = (float(resp.sum()) - float(sq.sum())) / n
    m2 = (float((resp * resp).sum()) - float((sq * sq).sum())) / n
    return float((resp[iy, ix] - m1) / (math.sqrt(max(m2 - m1 * m1, 0.0)) + 1e-9))


def _subpixel(resp: np.ndarray, iy: int, ix: int) -> tuple[float, float]:
    """Parabolic refinement of the peak along each axis (circular neighbours), in cells."""
    gh, gw = resp.shape

    def off(a: float, b: float, c: float) -> float:
        d = a - 2 * b + c
        return 0.0 if d >= 0 else float(np.clip(0.5 * (a - c) / d, -0.5, 0.5))

    dy = off(resp[(iy - 1) % gh, ix], resp[iy, ix], resp[(iy + 1) % gh, ix])
    dx = off(resp[iy, (ix - 1) % gw], resp[iy, ix], resp[iy, (ix + 1) % gw])
    return dx, dy


def detect(model: DCFModel, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: DCFParams) -> DCFDetection:
    """The filter's peak in the window around ``centre`` (the box's ``size`` sets its scale).

    With ``p.scales`` > 1 the window is also searched at ``scale_step**k`` of the size; the
    best peak (a scale other than 1 pays ``scale_penalty``) gives the centre and the scale.
    """
    gw, gh = model.grid
    best: tuple[float, np.ndarray, float, np.ndarray] | None = None
    half = p.scales // 2
    for k in range(-half, half + 1):
        s = p.scale_step**k
        sz = (size[0] * s, size[1] * s)
        z = _spectrum(model, _sample(frame, centre, sz, model.grid, model.pad, p))
        r = _response_f(model, z, p.lam)
        v = float(r.max()) * (1.0 if k == 0 else p.scale_penalty)
        if best is None or v > best[0]:
            best = (v, r, s, z)
    assert best is not None
    _, r, s, z = best
    iy, ix = np.unravel_index(int(np.argmax(r)), r.shape)
    fx, fy = _subpixel(r, int(iy), int(ix))
    cx_cells = (ix if ix <= gw // 2 else ix - gw) + fx
    cy_cells = (iy if iy <= gh // 2 else iy - gh) + fy
    px = size[0] * s * model.pad[0] / gw  # px per cell
    py = size[1] * s * model.pad[1] / gh
    excl = max(1, int(round(0.1 * max(gw, gh))))
    return DCFDetection(
        centre=(centre[0] + cx_cells * px, centre[1] + cy_cells * py), psr=psr(r, excl), peak=float(r.max()), scale=s,
        xf=z if s == 1.0 else None, offset=(float(cx_cells), float(cy_cells)),
    )
