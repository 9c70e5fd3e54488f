"""Reading a tracking run's per-frame diagnostics for display: the overlay geometry and a table.

The diagnostics dict is the tracker's ``FrameDiagnostics.to_dict()`` (one level per stage) as
stored in the run. These functions never trust its shape: a missing or oddly-typed field is
skipped, because a viewer must never crash on a run written by another version.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drotrack_annotate.types import Box

#: Where the tracker may put geometry, stage -> field names, tried in order.
_POINT_KEYS = (("flow", "points"), ("corners", "points"), ("flow", "corners"), ("corners", "corners"))
_SEARCH_KEYS = (("fcm", "search_area"), ("flow", "search_area"), ("search_area",), ("recovery", "window"))
_SEGMENT_KEYS = (("fcm", "segment"), ("fcm", "segment_box"), ("fcm", "box"))


def _get(d: Mapping[str, Any], path: tuple[str, ...]) -> Any:
    cur: Any = d
    for k in path:
        if not isinstance(cur, Mapping) or k not in cur:
            return None
        cur = cur[k]
    return cur


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _points(v: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, (list, tuple)):
        return ()
    out = []
    for p in v[:500]:  # a runaway list must not stall rendering
        if isinstance(p, (list, tuple)) and len(p) >= 2 and _finite(p[0]) and _finite(p[1]):
            out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _box(v: Any) -> Box | None:
    if isinstance(v, (list, tuple)) and len(v) == 4 and all(_finite(c) for c in v) and v[2] > 0 and v[3] > 0:
        return Box(*(float(c) for c in v))
    return None


def overlay_geometry(
    diag: Mapping[str, Any] | None,
) -> tuple[tuple[tuple[float, float], ...], Box | None, tuple[tuple[float, float], ...]]:
    """``(corners, search_area, segment_polygon)`` from a frame's diagnostics (empty if none)."""
    if not isinstance(diag, Mapping):
        return (), None, ()
    corners: tuple[tuple[float, float], ...] = ()
    for path in _POINT_KEYS:
        corners = _points(_get(diag, path))
        if corners:
            break
    search = None
    for path in _SEARCH_KEYS:
        search = _box(_get(diag, path))
        if search is not None:
            break
    segment: tuple[tuple[float, float], ...] = ()
    for path in _SEGMENT_KEYS:
        v = _get(diag, path)
        b = _box(v)
        if b is not None:
            segment = ((b.x, b.y), (b.x2, b.y), (b.x2, b.y2), (b.x, b.y2))
            break
        segment = _points(v)
        if len(segment) >= 3:
            break
        segment = ()
    return corners, search, segment


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "–"
    if isinstance(v, (list, tuple)):
        if len(v) > 6:
            return f"[{len(v)} values]"
        return ", ".join(_fmt(x) for x in v)
    s = str(v)
    # Markdown table cells: a pipe or newline from a stored string must not break the table.
    return s.replace("|", "/").replace("\n", " ")[:80]


def diagnostics_markdown(diag: Mapping[str, Any] | None, run_id: str | None = None) -> str:
    """Every stage's figures as one markdown table (stage | figure | value)."""
    if not isinstance(diag, Mapping) or not diag:
        return "*No tracker diagnostics for this frame* (not tracked yet, or a reviewer keyframe)."
    rows = []
    for stage, v in diag.items():
        if isinstance(v, Mapping):
            for k, x in v.items():
                rows.append(f"| {_fmt(stage)} | {_fmt(k)} | {_fmt(x)} |")
        else:
            rows.append(f"| | {_fmt(stage)} | {_fmt(v)} |")
    head = f"**Run** `{_fmt(run_id)}`\n\n" if run_id else ""
    return head + "| stage | figure | value |\n|---|---|---|\n" + "\n".join(rows)
