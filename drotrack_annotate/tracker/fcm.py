"""Stage 4: spatial intuitionistic fuzzy c-means segmentation (Tripathy, Basu & Govel 2014).

For pixel x_j and centre v_i with colour distance d_ij:

- FCM membership ``u_ij = 1 / sum_k (d_ij / d_kj)^(2/(m-1))``
- Sugeno non-membership ``nu = (1 - u) / (1 + lam*u)``, hesitation ``pi = 1 - u - nu``,
  ``u* = u + pi``
- spatial function ``h_ij = sum of u*_i over a window around j``
- ``msh_ij = u*^p h^q / sum_k u*_k^p h_k^q`` (properly normalised: the authors' code and
  ab93/SIFCM divide by an extra ``(j+1)`` that biases the argmax to cluster 0)
- centres ``v_i = sum_j msh^m x_j / sum_j msh^m``; iterate until ``max |msh - msh_old| < tol``.

Everything is vectorised over pixels (numpy, one small loop over the c clusters for the
window sums). ``d = 0`` (a pixel exactly on a centre) is guarded by a floor, which gives
the limit ``u -> 1`` for that cluster.

Then each cluster's mask is opened (erosion, then dilation) and split into connected
segments; every segment's bounding box is a candidate for the CNN (or histogram) test.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drotrack_annotate.params import FCMParams

_D_FLOOR = 1e-6


def init_centres(x: np.ndarray, c: int) -> np.ndarray:
    """Deterministic farthest-first initial centres. (N, C) pixels -> (c, C).

    The first centre is the pixel of median brightness; each next one the pixel farthest
    from the centres so far. Quantile seeds would put every centre in the background when
    the object covers less than 1/c of the area; farthest-first always seeds the object's
    colour.
    """
    lum = x.mean(axis=1)
    first = int(np.argsort(lum, kind="stable")[len(lum) // 2])
    idx = [first]
    dmin = ((x - x[first]) ** 2).sum(axis=1)
    for _ in range(1, c):
        j = int(np.argmax(dmin))
        idx.append(j)
        dmin = np.minimum(dmin, ((x - x[j]) ** 2).sum(axis=1))
    return x[idx].astype(np.float32).copy()


def _pow(a: np.ndarray, e: float) -> np.ndarray:
    """a**e with the common integer exponents done by multiplication (np.power is slow)."""
    if e == 1.0:
        return a
    if e == 2.0:
        return a * a
    if e == 3.0:
        return a * a * a
    return a**e


def memberships(x: np.ndarray, v: np.ndarray, m: float) -> np.ndarray:
    """Standard FCM memberships of (N, C) pixels to (c, C) centres -> (c, N), columns sum to 1.

    ``(d_ij / d_kj)^(2/(m-1))`` is computed from squared distances, ``d2^(1/(m-1))``, so no
    square root is needed (and none at all for m = 2).
    """
    # |x - v|^2 = |x|^2 - 2 x.v + |v|^2: one matrix product instead of a (c, N, C) array.
    d2 = (x * x).sum(axis=1)[None, :] - 2.0 * (v @ x.T) + (v * v).sum(axis=1)[:, None]
    d2 = np.maximum(d2, _D_FLOOR * _D_FLOOR)
    inv = _pow(1.0 / d2, 1.0 / (m - 1.0))
    return inv / inv.sum(axis=0, keepdims=True)


def hesitant(u: np.ndarray, lam: float) -> np.ndarray:
    """u* = u + pi with Sugeno non-membership: (1 + lam) u / (1 + lam u). Same shape."""
    nu = (1.0 - u) / (1.0 + lam * u)
    pi = 1.0 - u - nu
    return u + pi


def spatial(u_star: np.ndarray, shape: tuple[int, int], window: int) -> np.ndarray:
    """h_ij: the sum of u*_i over a window x window neighbourhood of each pixel. (c, N) -> (c, N)."""
    hh, ww = shape
    out = np.empty_like(u_star, dtype=np.float32)
    for i in range(u_star.shape[0]):
        img = np.ascontiguousarray(u_star[i].reshape(hh, ww), dtype=np.float32)
        # BORDER_REFLECT: pixels at the area's edge see a full window of plausible neighbours.
        out[i] = cv2.boxFilter(img, -1, (window, window), normalize=False, borderType=cv2.BORDER_REFLECT).reshape(-1)
    return out


def combined(u_star: np.ndarray, h: np.ndarray, p: float, q: float) -> np.ndarray:
    """msh = u*^p h^q / sum_k u*_k^p h_k^q -> (c, N)."""
    num = _pow(u_star, p) * _pow(np.maximum(h, 0.0), q)
    den = num.sum(axis=0, keepdims=True)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0 / u_star.shape[0])


@dataclass(frozen=True)
class FCMResult:
    labels: np.ndarray  # (H, W) int32 cluster index per pixel (argmax msh)
    centres: np.ndarray  # (c, C) float32
    iterations: int
    converged: bool


def sifcm(image: np.ndarray, params: FCMParams) -> FCMResult:
    """Segment an (H, W, C) image (any numeric dtype) into ``params.clusters`` clusters."""
    hh, ww = image.shape[:2]
    # float32 is plenty for 8-bit colours and halves the memory traffic.
    x = image.reshape(hh * ww, -1).astype(np.float32)
    c = min(params.clusters, max(1, hh * ww))
    v = init_centres(x, c)
    msh = None
    converged = False
    it = 0
    for it in range(1, params.max_iterations + 1):
        u = memberships(x, v, params.m)
        us = hesitant(u, params.lam)
        h = spatial(us, (hh, ww), params.window)
        new = combined(us, h, params.p, params.q)
        w = _pow(new, params.m)
        den = w.sum(axis=1, keepdims=True)
        v = np.where(den > 0, (w @ x) / np.where(den > 0, den, 1.0), v)
        if msh is not None and float(np.abs(new - msh).max()) < params.tolerance:
            msh = new
            converged = True
            break
        msh = new
    assert msh is not None
    labels = np.argmax(msh, axis=0).reshape(hh, ww).astype(np.int32)
    return FCMResult(labels=labels, centres=v, iterations=it, converged=converged)


@dataclass(frozen=True)
class Segment:
    """One connected segment: its bounding box (x, y, w, h) in the segmented image and its area."""

    box: tuple[int, int, int, int]
    label: int
    pixels: int


def segments(labels: np.ndarray, clusters: int, kernel: int, min_pixels: int = 1) -> list[Segment]:
    """Connected segments of every cluster after an opening (erosion then dilation)."""
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (kernel, kernel))
    out: list[Segment] = []
    for i in range(clusters):
        mask = (labels == i).astype(np.uint8)
        if kernel > 1:
            mask = cv2.dilate(cv2.erode(mask, k), k)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for j in range(1, n):
            x, y, w, h, a = (int(s) for s in stats[j])
            if a >= min_pixels:
                out.append(Segment(box=(x, y, w, h), label=i, pixels=a))
    return out
