"""Where the default's box size goes wrong: the reported box's width and height against the
ground truth's over time, per sequence, and which stage moved it.

One OPE run per preset and sequence (from frame 0's gt box, as ``bench_quality.py``). For each
fifth of a clip (frames with a target and a box): the median log ratio box / gt of the width
and the height (+0.41 = 1.5x too large), the mean IoU, the mean IoU the same centres would get
with the gt's size ("gt size": what any size stage could reach on these centres), the median
centre error (px), the gt's size change over the fifth (log of sqrt(w h)) and the box's,
split into the corners' / angular factor (``ScalingDiagnostics.factor``) and the rest (the
extent stage's pull, re-selections, re-initialisations: the box's change over the frames it
was reported, divided by that factor).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_size.py
    ... -t angular,angular+sf --set 'angular+sf:scalefilter.enabled=true' --seqs Gull2,truck4_1
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_quality import SEQ_FPS, SEQS, load, make, parse_sets  # noqa: E402

from drotrack_annotate.types import Box  # noqa: E402

FIFTHS = 5


def _iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def run(trk, frames: np.ndarray, gt: list[Box | None]) -> list[tuple[Box | None, float]]:  # type: ignore[no-untyped-def]
    """(box, the scaling stage's factor) per frame 1..N-1 (factor 1 where the stage did not run)."""
    trk.init(np.ascontiguousarray(frames[0]), gt[0])
    out: list[tuple[Box | None, float]] = []
    for i in range(1, len(frames)):
        b = trk.update(np.ascontiguousarray(frames[i]))
        r = getattr(trk, "last_result", None)
        k = 1.0
        if r is not None and b is not None and r.diagnostics.scaling.enabled:
            k = float(r.diagnostics.scaling.factor)
        out.append((b, k if math.isfinite(k) and k > 0 else 1.0))
    return out


def fifth_rows(res: list[tuple[Box | None, float]], gt: list[Box | None]) -> list[str]:
    n = len(res)
    rows = []
    prev: Box | None = None
    for q in range(FIFTHS):
        lw, lh, ov, ov_gt, ce, side = [], [], [], [], [], []
        corners = rest = 0.0
        for i in range(q * n // FIFTHS, (q + 1) * n // FIFTHS):
            b, k = res[i]
            g = gt[i + 1]
            if b is not None and prev is not None:
                corners += math.log(k)
                rest += 0.5 * (math.log(b.w / prev.w) + math.log(b.h / prev.h)) - math.log(k)
            if b is not None:
                prev = b
            if g is not None:
                side.append(0.5 * math.log(g.w * g.h))
            if b is None or g is None:
                continue
            lw.append(math.log(b.w / g.w))
            lh.append(math.log(b.h / g.h))
            ov.append(_iou(b.as_tuple(), g.as_tuple()))
            cx, cy = b.x + b.w / 2, b.y + b.h / 2
            ov_gt.append(_iou((cx - g.w / 2, cy - g.h / 2, g.w, g.h), g.as_tuple()))
            ce.append(math.hypot(cx - g.x - g.w / 2, cy - g.y - g.h / 2))
        if not ov:
            rows.append(f"  {q + 1}/{FIFTHS}  (no frame with both a box and a target)")
            continue
        rows.append(
            f"  {q + 1}/{FIFTHS}  w {np.median(lw):+.2f}  h {np.median(lh):+.2f}  IoU {np.mean(ov):.2f}  gt size {np.mean(ov_gt):.2f}"
            f"  centre {np.median(ce):5.1f} px  size change: gt {side[-1] - side[0]:+.2f}, corners {corners:+.2f}, rest {rest:+.2f}"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-t", "--trackers", default="angular")
    ap.add_argument("--seqs", default=",".join(SEQS))
    ap.add_argument("--set", action="append", default=[], help="name:group.field=json (name may be base+tag)")
    a = ap.parse_args()
    sets = parse_sets(a.set)
    for s in a.seqs.split(","):
        frames, gt = load(s)
        for name in a.trackers.split(","):
            res = run(make(name, sets, SEQ_FPS[s]), frames, gt)
            print(f"{s} {name}  (median log box/gt; IoU; IoU with the gt's size on these centres)")
            print("\n".join(fifth_rows(res, gt)))
        print()


if __name__ == "__main__":
    main()
