"""Test helpers for the session tests: small real sessions written through the real ingest path.

Frames are synthetic (a textured square moving over a textured background) so every box is
known exactly; they are written with :func:`drotrack_annotate.store.frames.write_frames`, the
same writer ``drotrack-annotate ingest`` uses.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from drotrack_annotate.store import mcapio
from drotrack_annotate.store.frames import FRAMES_KIND, IMAGE_TOPIC, frame_time_ns, write_frames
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


# Hostile files, made from real ones with a few bytes changed.
def small_jpeg(i: int = 0) -> bytes:
    frames, _ = moving_square(i + 1)
    return cv2.imencode(".jpg", frames[i], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def bomb_jpeg(w: int = 30000, h: int = 30000) -> bytes:
    """A real small JPEG whose SOF segment now declares ``w`` x ``h`` (libjpeg would allocate it)."""
    data = bytearray(cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 10])[1].tobytes())
    i = 2
    while data[i + 1] not in (0xC0, 0xC1, 0xC2):
        i += 2 + struct.unpack_from(">H", data, i + 2)[0]
    struct.pack_into(">HH", data, i + 5, h, w)
    return bytes(data)


def lying_frames_mcap(path: Path, n_frames: int, meta: dict, jpg: bytes | None = None) -> Path:
    """A frames.mcap of ``n_frames`` real frames whose metadata says ``meta`` (any lie)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        w = mcapio.open_writer(fh)
        c = mcapio.protobuf_channel(w, IMAGE_TOPIC, CompressedImage)
        fps = float(meta.get("fps", 30.0))
        for i in range(n_frames):
            t = frame_time_ns(i, fps if 0.1 <= fps <= 1000 else 30.0)  # the lie is in the metadata only
            w.add_message(c, t, CompressedImage(format="jpeg", data=jpg or small_jpeg()).SerializeToString(), t, i)
        mcapio.add_kind_metadata(w, FRAMES_KIND, 1, {"fps": 30.0, "width": 160, "height": 120, "frame_count": n_frames, **meta})
        w.finish()
    return path
