"""Re-detection by CNN appearance over a wide window (not in the paper): a Siamese-style search
with fixed ImageNet features.

The NCC recovery (:mod:`recovery`) looks near the last box with a grey template: a target that
re-enters the view far away (car14) or whose template is a few pixels of noise is never found.
Here the frame (or a wide window around the last box) is resized so that the target spans
``cells`` feature cells, pushed once through the truncated EfficientNet-Lite0 (the network the
CNN stage already ships), and the template's feature cells, cut from the first frame's own
feature map (with its context, as a Siamese tracker does), are correlated with it: the cosine
similarity of every box-sized window of the map. The peaks are candidates; the tracker verifies
the best one (unambiguous against the runner-up, colour) before resuming.

Cost: one forward pass of a region whose longer side is at most ``max_side`` px, whatever the
frame or box size; the tracker runs it only on lost frames, every ``every`` frames.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from drotrack_annotate.tracker.recovery import _peaks

if TYPE_CHECKING:
    import torch

    from drotrack_annotate.params import CNNParams
    from drotrack_annotate.tracker.features import FeatureExtractor

#: Output stride of the EfficientNet-Lite0 cuts (stage3: 8, stage4/5: 16).
STRIDE = {"stage3": 8, "stage4": 16, "stage5": 16, "stage6": 32}


def _load(params: "CNNParams", fut: "Future[FeatureExtractor | None]") -> None:
    from drotrack_annotate.tracker.features import load_extractor

    try:
        fut.set_result(load_extractor(params, None)[0])
    except BaseException as e:  # handed to whoever waits on it
        fut.set_exception(e)


def load_async(params: "CNNParams") -> "Future[FeatureExtractor | None]":
    """The extractor for ``params``, loaded on a background daemon thread (a short process does
    not wait for it at exit; the loader caches per process, so later trackers get the same
    model at once)."""
    fut: Future[FeatureExtractor | None] = Future()
    threading.Thread(target=_load, args=(params, fut), name="drotrack-redetect-load", daemon=True).start()
    return fut


@dataclass(frozen=True)
class Template:
    """Feature cells of the target, (C, kh, kw), and the scale they were cut at per box side."""

    kernel: "torch.Tensor"
    cells: int  # cells on the box's longer side


@dataclass(frozen=True)
class CNNPeak:
    """A peak of the similarity map: box centre in the searched frame's coordinates."""

    centre: tuple[float, float]
    sim: float


def scale_for(size: tuple[float, float], cells: int, stride: int) -> float:
    """Resize factor that makes the box's longer side ``cells`` feature cells."""
    return cells * stride / max(max(size), 1e-6)


def _features(ex: "FeatureExtractor", bgr: np.ndarray) -> "torch.Tensor":
    return ex.feature_map(bgr)


def context(frame: np.ndarray, box: tuple[float, float, float, float]) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The box with one box of context on every side (a copy) and the box in its coordinates:
    what :func:`make_template` needs, kept instead of the frame until a search needs it."""
    x, y, w, h = box
    fh, fw = frame.shape[:2]
    x0, y0 = max(0, int(np.floor(x - w))), max(0, int(np.floor(y - h)))
    x1, y1 = min(fw, int(np.ceil(x + 2 * w))), min(fh, int(np.ceil(y + 2 * h)))
    return frame[y0:y1, x0:x1].copy(), (x - x0, y - y0, w, h)


def make_template(ex: "FeatureExtractor", region: np.ndarray, box: tuple[float, float, float, float], cells: int, stride: int) -> Template | None:
    """The feature cells of ``box`` (x, y, w, h in ``region``'s px) cut from the feature map
    of ``region`` (the box with its context, see :func:`context`) resized so the box's longer
    side is ``cells`` cells."""
    x, y, w, h = box
    r = scale_for((w, h), cells, stride)
    rw, rh = max(stride, round(region.shape[1] * r)), max(stride, round(region.shape[0] * r))
    fmap = _features(ex, cv2.resize(region, (rw, rh), interpolation=cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR))
    c0, r0 = int(round(x * r / stride)), int(round(y * r / stride))
    kw, kh = max(1, int(round(w * r / stride))), max(1, int(round(h * r / stride)))
    k = fmap[:, r0 : r0 + kh, c0 : c0 + kw]
    if k.shape[1] < 1 or k.shape[2] < 1:
        return None
    return Template(kernel=k.clone(), cells=cells)


def similarity_map(ex: "FeatureExtractor", region: np.ndarray, r: float, tpls: list[Template]) -> np.ndarray:
    """Cosine similarity of the templates (one shape: the same box) with every window of
    ``region`` resized by ``r``, the best of them per window: (H', W') float32, element [i, j]
    the window whose top-left cell is (j, i)."""
    import torch
    import torch.nn.functional as F

    rw, rh = max(1, round(region.shape[1] * r)), max(1, round(region.shape[0] * r))
    fmap = _features(ex, cv2.resize(region, (rw, rh), interpolation=cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR))
    best: np.ndarray | None = None
    for tpl in tpls:
        k = tpl.kernel
        if fmap.shape[1] < k.shape[1] or fmap.shape[2] < k.shape[2]:
            continue
        with torch.inference_mode():
            dot = F.conv2d(fmap[None], k[None])[0, 0]
            energy = F.conv2d((fmap * fmap).sum(0, keepdim=True)[None], torch.ones((1, 1, *k.shape[1:]), device=fmap.device))[0, 0]
            sim = (dot / (torch.sqrt(energy.clamp_min(1e-12)) * torch.linalg.vector_norm(k).clamp_min(1e-12))).cpu().numpy().astype(np.float32)
        # Templates cut at another aspect give another map shape: compare over the common part.
        if best is None:
            best = sim
        else:
            h, w = min(best.shape[0], sim.shape[0]), min(best.shape[1], sim.shape[1])
            best = np.maximum(best[:h, :w], sim[:h, :w])
    return best if best is not None else np.full((0, 0), -1.0, np.float32)


def search(
    ex: "FeatureExtractor",
    frame: np.ndarray,
    centre: tuple[float, float],
    size: tuple[float, float],
    tpls: list[Template],
    stride: int,
    max_side: int,
    k: int = 2,
) -> tuple[list[CNNPeak], tuple[int, int, int, int]]:
    """The ``k`` best similarity peaks (more than a box apart) for a box of ``size`` around
    ``centre`` (frame px): the window is the whole frame when it fits ``max_side`` px at the
    target's scale, else the ``max_side``-px window centred there. Returns peaks and window."""
    tpl = tpls[0]
    r = scale_for(size, tpl.cells, stride)
    fh, fw = frame.shape[:2]
    half = max_side / r / 2
    x0, y0 = max(0, int(centre[0] - half)), max(0, int(centre[1] - half))
    x1, y1 = min(fw, int(centre[0] + half)), min(fh, int(centre[1] + half))
    # Keep the full span when the window hits a frame edge.
    x0, x1 = max(0, min(x0, x1 - int(2 * half))), min(fw, max(x1, x0 + int(2 * half)))
    y0, y1 = max(0, min(y0, y1 - int(2 * half))), min(fh, max(y1, y0 + int(2 * half)))
    sim = similarity_map(ex, frame[y0:y1, x0:x1], r, tpls)
    if sim.size == 0:
        return [], (x0, y0, x1, y1)
    kh, kw = tpl.kernel.shape[1:]
    out = []
    for px, py, v in _peaks(sim, k, max(1, kw), max(1, kh)):
        cx = x0 + (px + kw / 2) * stride / r
        cy = y0 + (py + kh / 2) * stride / r
        out.append(CNNPeak((cx, cy), v))
    return out, (x0, y0, x1, y1)
