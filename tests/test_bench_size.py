"""benchmarks/bench_size.py's per-fifth size table: its ratios and its gt-size ceiling."""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

from bench_size import fifth_rows  # noqa: E402

from drotrack_annotate.types import Box  # noqa: E402


def _field(row: str, name: str) -> float:
    return float(row.split(name, 1)[1].split()[0].rstrip(","))


def test_a_box_twice_the_target_on_its_centre_reads_log2_and_a_perfect_gt_size() -> None:
    # 10 frames: the gt grows 10x8 -> 19x17, the box is twice its size about the same centre.
    gt = [Box(100.0, 100.0, 10.0 + i, 8.0 + i) for i in range(11)]
    res = [(Box(g.x - g.w / 2, g.y - g.h / 2, 2 * g.w, 2 * g.h), 1.0) for g in gt[1:]]
    rows = fifth_rows(res, gt)
    assert len(rows) == 5
    for r in rows:
        assert math.isclose(_field(r, " w "), math.log(2), abs_tol=0.01)
        assert math.isclose(_field(r, " h "), math.log(2), abs_tol=0.01)
        assert math.isclose(_field(r, "IoU "), 0.25, abs_tol=0.01)
        assert math.isclose(_field(r, "gt size "), 1.0, abs_tol=0.01)
        assert _field(r, "centre ") == 0.0


def test_the_size_change_is_split_into_the_corners_factor_and_the_rest() -> None:
    # The box grows 10 % a frame, half of it (in log) from the scaling stage's factor.
    gt = [Box(50.0, 50.0, 20.0, 20.0)] * 11
    k = math.sqrt(1.1)
    res = [(Box(50.0, 50.0, 20.0 * 1.1**i, 20.0 * 1.1**i), k) for i in range(1, 11)]
    rows = fifth_rows(res, gt)
    # Frames 2-3 (the first frame of the clip has no previous box): two steps in the first fifth.
    later = rows[1]
    assert math.isclose(_field(later, "corners "), 2 * math.log(k), abs_tol=0.01)
    assert math.isclose(_field(later, "rest "), 2 * math.log(k), abs_tol=0.01)
    assert _field(later, "change: gt ") == 0.0


def test_a_fifth_without_boxes_says_so() -> None:
    gt = [Box(0.0, 0.0, 5.0, 5.0)] * 11
    res = [(None, 1.0)] * 10
    assert all("no frame" in r for r in fifth_rows(res, gt))
