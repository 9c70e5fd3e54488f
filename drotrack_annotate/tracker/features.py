"""Stage 5: CNN features for the segment-vs-template similarity (paper Eq. 7).

VGG16 ImageNet weights (torchvision's ``vgg16-397923af.pth``) are **never downloaded**. They
are looked up, in order, at an explicit path (``--weights``), the ``DROTRACK_WEIGHTS``
environment variable, and torch hub's cache (``torch.hub.get_dir()/checkpoints``). When none
exists the CNN stage is unavailable: :func:`load_extractor` returns ``None`` with the reason,
a warning is logged once per process, and the tracker falls back to colour-histogram
similarity (recorded in the diagnostics). Random weights are never used silently.

Speed: the network is truncated (``layer``, default pool3: 256 channels, enough for
template-vs-segment matching at 32x32), all crops go through one batched forward pass under
``torch.inference_mode()``, the template embedding is computed once at init, and CUDA is used
when available.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from drotrack_annotate.errors import WeightsUnavailable
from drotrack_annotate.params import CNNParams

log = logging.getLogger(__name__)

VGG16_FILE = "vgg16-397923af.pth"
WEIGHTS_ENV = "DROTRACK_WEIGHTS"

# torchvision's VGG16 "D" configuration; module indices match torchvision's ``features``.
_VGG16_CFG: list[int | str] = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
#: Number of ``features`` modules to keep for each cut (pool2 = features[:10], ...).
LAYER_END = {"pool2": 10, "pool3": 17, "conv4_3": 23, "pool4": 24}

_IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
_IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)

_warned_lock = threading.Lock()
_warned = False
_cache_lock = threading.Lock()
_cache: dict[tuple[str, str, str], "FeatureExtractor"] = {}


def vgg16_features(end: int) -> nn.Sequential:
    """torchvision-compatible VGG16 ``features[:end]`` (uninitialised weights are overwritten)."""
    layers: list[nn.Module] = []
    cin = 3
    for v in _VGG16_CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
        else:
            layers += [nn.Conv2d(cin, int(v), kernel_size=3, padding=1), nn.ReLU(inplace=True)]
            cin = int(v)
    return nn.Sequential(*layers[:end])


def find_weights(explicit: str | Path | None = None) -> tuple[Path | None, str]:
    """The weights file to use and where it came from, or ``(None, why not)``.

    An explicit path or environment variable that does not exist is an error (the user asked
    for that file); a missing hub cache file is not.
    """
    if explicit:
        p = Path(explicit)
        if not p.is_file():
            raise WeightsUnavailable(f"{p}: weights file not found")
        return p, "--weights"
    env = os.environ.get(WEIGHTS_ENV)
    if env:
        p = Path(env)
        if not p.is_file():
            raise WeightsUnavailable(f"{p}: weights file not found (from ${WEIGHTS_ENV})")
        return p, f"${WEIGHTS_ENV}"
    p = Path(torch.hub.get_dir()) / "checkpoints" / VGG16_FILE
    if p.is_file():
        return p, "torch hub cache"
    return None, (
        f"VGG16 weights not found ({p}; set --weights or ${WEIGHTS_ENV}); "
        "CNN similarity off, FCM segments are chosen by colour-histogram similarity"
    )


def _state_for(path: Path, end: int) -> dict[str, torch.Tensor]:
    """The ``features[:end]`` tensors from a full VGG16 state dict or a features-only one."""
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a bad file; all mean "unusable"
        raise WeightsUnavailable(f"{path}: not a readable PyTorch weights file ({type(e).__name__})") from None
    if not isinstance(sd, dict):
        raise WeightsUnavailable(f"{path}: expected a state dict, got {type(sd).__name__}")
    out: dict[str, torch.Tensor] = {}
    for k, t in sd.items():
        key = k[len("features."):] if k.startswith("features.") else k
        idx = key.split(".", 1)[0]
        if idx.isdigit() and int(idx) < end and isinstance(t, torch.Tensor):
            out[key] = t
    return out


class FeatureExtractor:
    """Truncated VGG16 -> L2-normalised global-average-pooled embeddings of BGR crops."""

    def __init__(self, path: Path, layer: str, device: str = "auto", threads: int = 0) -> None:
        end = LAYER_END[layer]
        net = vgg16_features(end)
        state = _state_for(path, end)
        want = set(net.state_dict().keys())
        missing = sorted({int(k.split(".")[0]) for k in want - set(state)})
        if missing:
            raise WeightsUnavailable(f"{path}: no VGG16 tensors for features.{missing[0]} (needed up to {layer})")
        try:
            net.load_state_dict({k: state[k] for k in want}, strict=True)
        except RuntimeError as e:
            raise WeightsUnavailable(f"{path}: tensors do not fit VGG16 ({str(e).splitlines()[0]})") from None
        if threads > 0:
            torch.set_num_threads(threads)
        self.device = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else ("cpu" if device == "auto" else device))
        self.net = net.eval().to(self.device)
        self.path = path
        self.layer = layer
        self._lock = threading.Lock()  # one forward at a time per model (UI threads share it)

    def embed(self, crops: list[np.ndarray], size: int) -> np.ndarray:
        """(N, D) float32 unit vectors for N (h, w, 3) uint8 BGR crops, resized to size x size."""
        if not crops:
            return np.zeros((0, 0), np.float32)
        batch = np.stack([cv2.resize(c, (size, size), interpolation=cv2.INTER_AREA if min(c.shape[:2]) > size else cv2.INTER_LINEAR) for c in crops])
        rgb = batch[..., ::-1].astype(np.float32) / 255.0
        rgb = (rgb - _IMAGENET_MEAN) / _IMAGENET_STD
        t = torch.from_numpy(np.ascontiguousarray(rgb.transpose(0, 3, 1, 2))).to(self.device)
        with self._lock, torch.inference_mode():
            f = self.net(t).mean(dim=(2, 3))
            f = torch.nn.functional.normalize(f, dim=1)
        return f.cpu().numpy().astype(np.float32)


def load_extractor(params: CNNParams, weights: str | Path | None = None) -> tuple[FeatureExtractor | None, str]:
    """A (cached) extractor, or ``(None, reason)`` when no weights are on this machine.

    Raises :class:`WeightsUnavailable` for an explicit file that is missing or unusable.
    """
    global _warned
    path, why = find_weights(weights)
    if path is None:
        with _warned_lock:
            if not _warned:
                log.warning(why)
                _warned = True
        return None, why
    key = (str(path.resolve()), params.layer, params.device)
    with _cache_lock:
        ex = _cache.get(key)
        if ex is None:
            ex = FeatureExtractor(path, params.layer, params.device, params.threads)
            _cache[key] = ex
    return ex, f"{params.backbone} {params.layer} from {why} ({path})"


def cosine_similarities(template: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Cosine similarity (Eq. 7) of a (D,) template to (N, D) features -> (N,) float32."""
    t = template / max(float(np.linalg.norm(template)), 1e-12)
    n = np.maximum(np.linalg.norm(feats, axis=1), 1e-12)
    return (feats @ t) / n
