"""Reading and writing the plain ground-truth box files of UAV123 / OTB / DTB70.

Those files hold one ``x,y,w,h`` line per frame (comma, tab or space separated) in the
MATLAB/OTB convention: **1-based** pixels, so a box touching the left edge has ``x = 1``.
A row of ``NaN`` means the target is absent. Inside the library boxes are 0-based
(:class:`~drotrack_annotate.types.Box`); the conversion happens here and only here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from pathlib import Path

from drotrack_annotate.errors import InputError
from drotrack_annotate.fileio import atomic_write_text
from drotrack_annotate.types import Box

#: OTB/UAV123/DTB70 files are 1-based; the library is 0-based.
ONE_BASED_OFFSET = 1.0

_SPLIT = re.compile(r"[,\t ;]+")


def _parse_fields(text: str, where: str) -> list[float] | None:
    """Four floats from one line, or None for an absent (NaN) row."""
    fields = [f for f in _SPLIT.split(text.strip()) if f]
    if len(fields) != 4:
        raise InputError(f"{where}: expected 4 values x,y,w,h, got {len(fields)}: {text.strip()!r}")
    try:
        vals = [float(f) for f in fields]
    except ValueError:
        raise InputError(f"{where}: not a number in {text.strip()!r}") from None
    if any(math.isnan(v) for v in vals):
        return None
    if any(math.isinf(v) for v in vals):
        raise InputError(f"{where}: infinite value in {text.strip()!r}")
    return vals


def parse_box(text: str, one_based: bool = True) -> Box:
    """Parse ``"x,y,w,h"`` as a user types it on the command line (1-based by default)."""
    vals = _parse_fields(text, "box")
    if vals is None:
        raise InputError(f"box: NaN in {text!r}")
    x, y, w, h = vals
    if w <= 0 or h <= 0:
        raise InputError(f"box: width and height must be positive, got {w:g}x{h:g}")
    off = ONE_BASED_OFFSET if one_based else 0.0
    return Box(x - off, y - off, w, h)


def _box_or_absent(vals: list[float] | None, one_based: bool) -> Box | None:
    if vals is None:
        return None
    x, y, w, h = vals
    # Toolkits mark absent targets with zero-size rows as well as NaN rows.
    if w <= 0 or h <= 0:
        return None
    off = ONE_BASED_OFFSET if one_based else 0.0
    return Box(x - off, y - off, w, h)


def parse_boxes(text: str, name: str = "<boxes>", one_based: bool = True) -> list[Box | None]:
    """Parse a whole box file's text: one entry per non-empty line, ``None`` where absent."""
    out: list[Box | None] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        out.append(_box_or_absent(_parse_fields(line, f"{name}:{lineno}"), one_based))
    return out


def read_boxes(path: Path | str, one_based: bool = True, expected: int | None = None) -> list[Box | None]:
    """Read a ground-truth / results file. ``expected`` checks the line count (frame count)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a box file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    boxes = parse_boxes(text, str(path), one_based)
    if not boxes:
        raise InputError(f"{path}: no boxes in file")
    if expected is not None and len(boxes) != expected:
        raise InputError(f"{path}: {len(boxes)} lines but the sequence has {expected} frames")
    return boxes


def check_in_frame(boxes: Sequence[Box | None], width: int, height: int, where: str) -> None:
    """Refuse ground truth with a box entirely outside the ``width`` x ``height`` frame.

    Such a box cannot be meant: the usual cause is a file made for another resolution (the
    original of a downscaled video) or for another sequence. Boxes partly outside are kept
    (datasets do hold them). ``boxes[i]`` is frame ``i``, row ``i + 1`` of the file.
    """
    for i, b in enumerate(boxes):
        if b is not None and b.clipped(width, height).is_empty():
            raise InputError(
                f"{where}: row {i + 1} (frame {i}): box {format_box(b)} (1-based) lies outside the "
                f"{width}x{height} frame; is the file for another resolution or sequence?"
            )


def format_box(box: Box | None, one_based: bool = True, decimals: int = 2) -> str:
    """One ``x,y,w,h`` line; ``NaN,NaN,NaN,NaN`` for an absent box."""
    if box is None:
        return "NaN,NaN,NaN,NaN"
    off = ONE_BASED_OFFSET if one_based else 0.0
    vals = (box.x + off, box.y + off, box.w, box.h)
    return ",".join(_fmt(v, decimals) for v in vals)


def _fmt(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}"
    # Strip trailing zeros of the fraction only: "100" with decimals=0 must stay "100".
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def write_boxes(path: Path | str, boxes: Sequence[Box | None], one_based: bool = True, decimals: int = 2) -> None:
    """Write a box file atomically (temporary file, then rename)."""
    atomic_write_text(path, "".join(format_box(b, one_based, decimals) + "\n" for b in boxes))
