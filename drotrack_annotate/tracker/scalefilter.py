"""A 1-D scale filter (not in the paper): the box's size from its appearance, DSST-style.

Danelljan et al.'s DSST (BMVC 2014) learns, beside the translation filter, a correlation
filter along *scale*: the target's region is sampled at ``n`` sizes ``step**k`` around the
box, each resized to one small fixed patch, and a filter over the scale axis (one per feature)
is taught that the middle sample is the target. At the next frame the same samples around the
new centre are correlated with it; the peak's scale is the size change. It reads the whole
patch's appearance, not a few corners' spread, so a smear (the corners slide along it), a
magnified blob (no corners) or two motion layers (corners on the target and on the road)
do not move it.

Kept small, so that it costs a fraction of a millisecond: the samples are ``side`` px patches
(``side`` x ``side`` with the box's aspect), their grey level and gradient magnitude under a
2-D cosine window are the features, all ``n`` samples are resized and filtered as one stack.
Coordinates are full-resolution pixels. Every function is pure: :func:`learn` returns a new
model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import ScaleFilterParams


@dataclass(frozen=True)
class ScaleModel:
    """A learnt scale filter: ``num`` (d, n//2+1) complex, ``den`` (n//2+1,) float, the
    label's half spectrum ``label`` and the patch geometry ``patch`` (w, h) px."""

    num: np.ndarray
    den: np.ndarray
    label: np.ndarray
    patch: tuple[int, int]
    window: np.ndarray  # (h, w) float32 cosine window over the patch
    scale_window: np.ndarray  # (n,) float32 Hann window over the scales


@dataclass(frozen=True)
class ScaleEstimate:
    """The filter's answer: the size factor at its peak (sub-sample), and how clearly it beat
    the current size (the peak's response over the response at factor 1, >= 1)."""

    factor: float
    margin: float


def _geometry(size: tuple[float, float], side: int) -> tuple[int, int]:
    w, h = max(size[0], 1.0), max(size[1], 1.0)
    k = side / math.sqrt(w * h)
    return max(4, int(round(w * k))), max(4, int(round(h * k)))


def _factors(p: ScaleFilterParams) -> np.ndarray:
    half = p.n_scales // 2
    return p.step ** np.arange(-half, p.n_scales - half, dtype=np.float64)


def features(frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], patch: tuple[int, int], window: np.ndarray, p: ScaleFilterParams) -> np.ndarray:
    """(d, n) float32: each of the ``n`` scale samples' features as a column."""
    fh, fw = frame.shape[:2]
    pw, ph = patch
    stack = np.empty((p.n_scales * ph, pw), np.float32)
    for i, f in enumerate(_factors(p)):
        w, h = size[0] * f * p.padding, size[1] * f * p.padding
        x0, y0 = int(math.floor(centre[0] - w / 2)), int(math.floor(centre[1] - h / 2))
        x1, y1 = x0 + max(1, int(round(w))), y0 + max(1, int(round(h)))
        a, b, c, d = max(0, x0), max(0, y0), min(fw, x1), min(fh, y1)
        if c <= a or d <= b:
            stack[i * ph : (i + 1) * ph] = 0.0
            continue
        roi = frame[b:d, a:c]
        if (a, b, c, d) != (x0, y0, x1, y1):
            roi = cv2.copyMakeBorder(roi, b - y0, y1 - d, a - x0, x1 - c, cv2.BORDER_REPLICATE)
        step = int(min(roi.shape[1] / pw, roi.shape[0] / ph) / 2)
        if step >= 2:
            roi = roi[::step, ::step]  # a large box: subsample first (the patch is tiny)
        g = cv2.cvtColor(cv2.resize(roi, patch, interpolation=cv2.INTER_AREA if roi.shape[1] > pw else cv2.INTER_LINEAR), cv2.COLOR_BGR2GRAY)
        stack[i * ph : (i + 1) * ph] = g
    stack *= 1.0 / 255.0
    gx = cv2.Sobel(stack, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(stack, cv2.CV_32F, 0, 1, ksize=1)
    mag = cv2.magnitude(gx, gy)
    grey = stack.reshape(p.n_scales, ph, pw)
    grey = grey - grey.mean(axis=(1, 2), keepdims=True)
    f = np.concatenate([(grey * window).reshape(p.n_scales, -1), (mag.reshape(p.n_scales, ph, pw) * window).reshape(p.n_scales, -1)], axis=1)
    return f.T  # (d, n)


def _spectrum(model: ScaleModel, f: np.ndarray) -> np.ndarray:
    return np.fft.rfft(f * model.scale_window[None, :], axis=1)


def init_model(frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: ScaleFilterParams) -> ScaleModel:
    """A scale filter learnt from one frame's box (the reviewer's)."""
    patch = _geometry(size, p.side)
    window = np.outer(np.hanning(patch[1] + 2)[1:-1], np.hanning(patch[0] + 2)[1:-1]).astype(np.float32)
    n = p.n_scales
    sigma = p.sigma * math.sqrt(n)
    k = np.arange(n) - n // 2
    g = np.roll(np.exp(-0.5 * (k / sigma) ** 2), -(n // 2))  # the peak at index 0 = the middle sample
    label = np.fft.rfft(g)
    sw = np.hanning(n + 2)[1:-1].astype(np.float32)
    sw = np.roll(sw, -(n // 2))  # the samples are rolled too, middle first
    model = ScaleModel(num=np.zeros(1), den=np.zeros(1), label=label, patch=patch, window=window, scale_window=sw)
    x = _spectrum(model, _rolled(features(frame, centre, size, patch, window, p), n))
    return ScaleModel(num=label[None, :] * np.conj(x), den=(x.real**2 + x.imag**2).sum(axis=0), label=label, patch=patch, window=window, scale_window=sw)


def _rolled(f: np.ndarray, n: int) -> np.ndarray:
    # The middle scale at column 0, so that "no change" is the response's index 0.
    return np.roll(f, -(n // 2), axis=1)


def learn(model: ScaleModel, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: ScaleFilterParams) -> ScaleModel:
    """``model`` updated with the box at ``centre`` of ``size`` (rate ``p.learning_rate``)."""
    x = _spectrum(model, _rolled(features(frame, centre, size, model.patch, model.window, p), p.n_scales))
    r = p.learning_rate
    num = (1 - r) * model.num + r * model.label[None, :] * np.conj(x)
    den = (1 - r) * model.den + r * (x.real**2 + x.imag**2).sum(axis=0)
    return ScaleModel(num=num, den=den, label=model.label, patch=model.patch, window=model.window, scale_window=model.scale_window)


def estimate(model: ScaleModel, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], p: ScaleFilterParams) -> ScaleEstimate:
    """The size change at ``centre`` from a box of ``size``: the response's peak over the
    ``n`` scales (parabolic sub-sample), and its margin over the response at factor 1."""
    n = p.n_scales
    z = _spectrum(model, _rolled(features(frame, centre, size, model.patch, model.window, p), n))
    resp = np.fft.irfft((model.num * z).sum(axis=0) / (model.den + p.lam), n=n)
    resp = np.roll(resp, n // 2)  # back in scale order: index n // 2 is factor 1
    i = int(np.argmax(resp))
    off = 0.0
    if 0 < i < n - 1:
        a, b, c = resp[i - 1], resp[i], resp[i + 1]
        d = a - 2 * b + c
        off = 0.0 if d >= 0 else float(np.clip(0.5 * (a - c) / d, -0.5, 0.5))
    factor = p.step ** (i - n // 2 + off)
    mid = float(resp[n // 2])
    peak = float(resp[i])
    margin = peak / mid if mid > 1e-12 else (math.inf if peak > 0 else 1.0)
    return ScaleEstimate(factor=float(factor), margin=float(margin))
