"""DroTrack on the six real drone sequences of ../shared/data: accuracy pins, two-sided.

Each sequence's first ``N`` frames are decoded once and tracked from frame 0's ground-truth box
by the three paper variants (every departure off) and the default preset. A pin has a floor a
little under today's figure (a stage that breaks falls through it) and a ceiling above it (a
metric that breaks -- boxes compared with themselves, the ground truth leaking into the
tracker -- jumps through it). Pooled over the six, the default must beat the paper's variants
on AUC and on lost frames, and its confidence must rank wrong boxes first.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.metrics import boxes_to_array, evaluate, iou
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.types import Box

N = 150  # frames per sequence: each one's early failures (Gull2 ~50, wakeboard4 ~8-42, truck4_1 ~6) are inside
PRESETS = ("paper-angular", "paper-fcm", "paper-full", "angular")

# (P@20, AUC, lost fraction of target frames) on frames 0..N-1, measured on this code.
PINS: dict[tuple[str, str], tuple[float, float, float]] = {
    ("Gull2", "paper-angular"): (0.320, 0.217, 0.685),
    ("Gull2", "paper-fcm"): (0.320, 0.183, 0.685),
    ("Gull2", "paper-full"): (0.320, 0.220, 0.685),
    ("Gull2", "angular"): (0.987, 0.573, 0.000),  # 0.340, 0.207, 0.523 with dcf.enabled off
    ("wakeboard10", "paper-angular"): (1.000, 0.352, 0.000),
    ("wakeboard10", "paper-fcm"): (1.000, 0.350, 0.000),
    ("wakeboard10", "paper-full"): (1.000, 0.352, 0.000),
    ("wakeboard10", "angular"): (1.000, 0.575, 0.000),
    ("boat1", "paper-angular"): (0.233, 0.592, 0.000),
    ("boat1", "paper-fcm"): (0.167, 0.481, 0.000),
    ("boat1", "paper-full"): (0.247, 0.626, 0.000),
    ("boat1", "angular"): (0.880, 0.736, 0.000),
    ("truck4_1", "paper-angular"): (0.280, 0.064, 0.000),
    ("truck4_1", "paper-fcm"): (0.280, 0.064, 0.000),
    ("truck4_1", "paper-full"): (0.280, 0.064, 0.000),
    # 0.287, 0.069, 0.000 with recentre.enabled off: the box stays on the road and the palm
    # trees while the truck drives out (benchmarks/FAILURES.md, fourth round: drift; fifth: quality).
    ("truck4_1", "angular"): (1.000, 0.339, 0.000),
    ("car14", "paper-angular"): (1.000, 0.742, 0.000),
    ("car14", "paper-fcm"): (1.000, 0.688, 0.000),
    ("car14", "paper-full"): (1.000, 0.742, 0.000),
    ("car14", "angular"): (1.000, 0.846, 0.000),  # 0.727 with extent.enabled off (the box had shrunk below the car; its edges hold it)
    ("wakeboard4", "paper-angular"): (0.007, 0.006, 1.000),
    ("wakeboard4", "paper-fcm"): (0.007, 0.006, 1.000),
    ("wakeboard4", "paper-full"): (0.007, 0.006, 1.000),
    # 0.227, 0.154, 0.678 with dcf.enabled off; the filter's gain here swings with small changes
    # to it (0.64-0.89 P@20 over 150 frames): benchmarks/FAILURES.md, third round.
    ("wakeboard4", "angular"): (0.887, 0.529, 0.000),
}


def _load(shared_data: Path, name: str) -> tuple[list[np.ndarray], list[Box | None]]:
    d = shared_data / name
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / f"{name}.txt", expected=len(files))
    return [cv2.imread(str(f)) for f in files[:N]], gt[:N]


def _track(preset: str, frames: list[np.ndarray], box: Box) -> tuple[list[Box | None], np.ndarray]:
    t = DroTrack(preset)
    res = [t.init(frames[0], box)] + [t.update(f) for f in frames[1:]]
    return [r.box for r in res], np.array([r.confidence for r in res])


def _auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(a positive scores above a negative), ties half."""
    a, b = score[positive], score[~positive]
    return float((a[:, None] > b[None, :]).mean() + 0.5 * (a[:, None] == b[None, :]).mean())


@pytest.fixture(scope="module")
def runs(shared_data: Path) -> dict[str, dict[str, tuple[list[Box | None], np.ndarray, list[Box | None]]]]:
    out: dict[str, dict[str, tuple[list[Box | None], np.ndarray, list[Box | None]]]] = {}
    for name in SEQS:
        frames, gt = _load(shared_data, name)
        out[name] = {}
        for p in PRESETS:
            boxes, conf = _track(p, frames, gt[0])  # type: ignore[arg-type]
            out[name][p] = (boxes, conf, gt)
        del frames
    return out


SEQS = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")


def _figures(boxes: list[Box | None], gt: list[Box | None]) -> tuple[float, float, float]:
    r = evaluate(boxes, gt)
    present = [i for i in range(1, len(gt)) if gt[i] is not None]
    lost = sum(boxes[i] is None for i in present) / max(len(present), 1)
    return r.precision_20, r.auc, lost


@pytest.mark.parametrize("name", SEQS)
@pytest.mark.parametrize("preset", PRESETS)
def test_real_sequence_pins(runs, name: str, preset: str) -> None:
    boxes, _, gt = runs[name][preset]
    p20, auc, lost = _figures(boxes, gt)
    want_p20, want_auc, want_lost = PINS[(name, preset)]
    assert want_p20 - 0.06 <= p20 <= min(1.0, want_p20 + 0.12), (name, preset, p20)
    assert want_auc - 0.05 <= auc <= want_auc + 0.10, (name, preset, auc)
    assert want_lost - 0.10 <= lost <= want_lost + 0.10, (name, preset, lost)


def test_default_beats_the_paper_variants_pooled(runs) -> None:
    def pooled(p: str) -> tuple[float, float]:
        f = [_figures(runs[n][p][0], runs[n][p][2]) for n in SEQS]
        return float(np.mean([x[1] for x in f])), float(np.mean([x[2] for x in f]))

    auc, lost = pooled("angular")
    for p in ("paper-angular", "paper-fcm", "paper-full"):
        pa, pl = pooled(p)
        assert auc > pa + 0.02, (p, auc, pa)
        assert lost < pl, (p, lost, pl)


def test_default_confidence_ranks_wrong_boxes_first(runs) -> None:
    """Pooled over the six: 1 - confidence vs failure (IoU < 0.5 or no box) over frames with a
    target, and among the frames where a box is shown (silent drift)."""
    scores, fails, shown = [], [], []
    for n in SEQS:
        boxes, conf, gt = runs[n]["angular"]
        ov = np.nan_to_num(iou(boxes_to_array(boxes), boxes_to_array(gt)))
        for i in range(1, len(gt)):
            if gt[i] is None:
                continue
            scores.append(1 - conf[i])
            fails.append(boxes[i] is None or ov[i] < 0.5)
            shown.append(boxes[i] is not None)
    s, f, sh = np.array(scores), np.array(fails), np.array(shown)
    # 0.80 before the correlation filter; with it Gull2's failures are shown boxes of the right
    # centre and the wrong size instead of lost frames, which the confidence does not rank
    # (benchmarks/FAILURES.md, third round): 0.78 measured.
    # 0.72 with the extent stage (the boxes grown with Gull2's wings hold more sky than the
    # first-frame template: lower colour similarity on right boxes; benchmarks/FAILURES.md,
    # fourth round).
    assert 0.68 <= _auroc(s, f) < 0.995, _auroc(s, f)
    assert 0.70 <= _auroc(s[sh], f[sh]) < 0.995, _auroc(s[sh], f[sh])
