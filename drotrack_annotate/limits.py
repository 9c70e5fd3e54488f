"""Limits checked before anything is allocated: frame rate, frame size, image headers.

Frames and sessions come from elsewhere. A 629-byte JPEG can declare 30000x30000 pixels (2.7 GB
decoded), and a frames.mcap can declare any frame rate. Everything that decodes or allocates
checks these first, from the image's header or the file's metadata, so a hostile or broken
input is one clear error instead of a MemoryError or a machine that swaps.
"""

from __future__ import annotations

import math
import os
import struct

from drotrack_annotate.errors import InputError

#: Frame rates a session may have (frames per second). Below 0.1 fps a frame is more than 10 s
#: apart (time-lapse is still fine); above 1000 fps no camera a drone carries delivers, and
#: MCAP's nanosecond times stop being distinct for each frame far beyond it.
FPS_MIN = 0.1
FPS_MAX = 1000.0

#: The largest decoded frame (width x height) the tool accepts unless told otherwise: 8K video
#: (7680x4320, 33 MP) fits; one such frame is about 120 MB decoded. Raise it with
#: ``ingest --max-pixels`` or the ``DROTRACK_MAX_PIXELS`` environment variable (which every
#: command that opens frames honours).
DEFAULT_MAX_PIXELS = 40_000_000
MAX_PIXELS_ENV = "DROTRACK_MAX_PIXELS"


def parse_fps(text: str, where: str = "--fps") -> float:
    """A frame rate typed by a user (``track --fps``): a number within ``FPS_MIN .. FPS_MAX``,
    else one InputError naming ``where`` (zero, negative, ``abc``, ``nan``)."""
    try:
        fps = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{where}: frame rate must be a number, got {text!r}") from None
    return check_fps(fps, where)


def check_fps(fps: object, where: str = "fps") -> float:
    """``fps`` as a float within ``FPS_MIN .. FPS_MAX``; InputError naming ``where`` otherwise."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps):
        raise InputError(f"{where}: frame rate must be a number, got {fps!r}")
    if not FPS_MIN <= fps <= FPS_MAX:
        raise InputError(f"{where}: frame rate {fps:g} fps is outside {FPS_MIN:g}..{FPS_MAX:g} fps")
    return float(fps)


def max_pixels() -> int:
    """The frame-size limit in force: ``$DROTRACK_MAX_PIXELS`` if set, else the default."""
    raw = os.environ.get(MAX_PIXELS_ENV)
    if not raw:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(raw)
    except ValueError:
        raise InputError(f"${MAX_PIXELS_ENV}={raw!r}: not a whole number of pixels") from None
    if value < 1:
        raise InputError(f"${MAX_PIXELS_ENV}={raw!r}: must be at least 1")
    return value


def check_frame_size(width: int, height: int, where: str, limit: int | None = None) -> None:
    """InputError when a ``width x height`` frame is empty or larger than ``limit`` pixels."""
    limit = max_pixels() if limit is None else limit
    if width <= 0 or height <= 0:
        raise InputError(f"{where}: bad frame size {width}x{height}")
    if width * height > limit:
        raise InputError(
            f"{where}: frames are {width}x{height} ({width * height:,} pixels), above the limit of "
            f"{limit:,} pixels; if the source is trusted, raise it with --max-pixels or ${MAX_PIXELS_ENV}"
        )


# --------------------------------------------------------------------------------------------
# Image headers: sizes without decoding
# --------------------------------------------------------------------------------------------
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def jpeg_header(data: bytes) -> tuple[int, int, int] | None:
    """``(width, height, components)`` from a JPEG's SOF segment; None if not found."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # stand-alone markers
            i += 2
            continue
        (seg_len,) = struct.unpack_from(">H", data, i + 2)
        if marker in _SOF_MARKERS:
            if i + 10 > n:
                return None
            h, w, comps = struct.unpack_from(">HHB", data, i + 5)
            return (w, h, comps)
        if marker == 0xDA:  # start of scan before any SOF: broken
            return None
        i += 2 + seg_len
    return None


def png_header(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's IHDR chunk; None if not a PNG."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack_from(">II", data, 16)
        return (int(w), int(h))
    return None


def bmp_header(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a BMP's info header (negative height: top-down rows)."""
    if data[:2] == b"BM" and len(data) >= 26:
        w, h = struct.unpack_from("<ii", data, 18)
        return (abs(int(w)), abs(int(h)))
    return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` of JPEG, PNG or BMP bytes from their header alone; None for others."""
    for read in (png_header, bmp_header):
        size = read(data)
        if size is not None:
            return size
    jh = jpeg_header(data)
    return None if jh is None else (jh[0], jh[1])
