"""Test helpers for the session tests: small real sessions written through the real ingest path.

Frames are synthetic (a textured square moving over a textured background) so every box is
known exactly; they are written with :func:`drotrack_annotate.store.frames.write_frames`, the
same writer ``drotrack-annotate ingest`` uses.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from drotrack_annotate.store.frames import write_frames
from drotrack_annotate.types import Box


def moving_square(
    n: int, width: int = 160, height: int = 120, size: int = 28, step: float = 2.0, seed: int = 0,
    hidden: range = range(0),
) -> tuple[list[np.ndarray], list[Box]]:
    """``n`` BGR uint8 frames (H, W, 3) and the exact 0-based box of the square in each.

    On frames in ``hidden`` the square is not drawn (a full occlusion: the truth is still
    where it would be).
    """
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 2.0)
    tex = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
    tex = cv2.resize(cv2.resize(tex, (size // 4, size // 4)), (size, size), interpolation=cv2.INTER_NEAREST)
    frames, boxes = [], []
    for i in range(n):
        x = int(round(8 + step * i)) % (width - size)
        y = int(round(height / 2 - size / 2 + 10 * np.sin(i / 6)))
        im = bg.copy()
        if i not in hidden:
            im[y : y + size, x : x + size] = tex
        frames.append(im)
        boxes.append(Box(float(x), float(y), float(size), float(size)))
    return frames, boxes


def make_session(root: Path, n: int = 30, gt: bool = False, fps: float = 30.0, **kw) -> tuple[Path, list[Box]]:
    """Write ``root/frames.mcap`` (and the ingest ground truth when ``gt``); return the boxes."""
    root.mkdir(parents=True, exist_ok=True)
    frames, boxes = moving_square(n, **kw)
    jpgs = (cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for f in frames)
    h, w = frames[0].shape[:2]
    write_frames(root / "frames.mcap", jpgs, fps=fps, width=w, height=h, gt=boxes if gt else None, name="synthetic")
    return root, boxes
