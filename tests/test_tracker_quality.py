"""Where the reviewer has to correct the default engine (benchmarks/FAILURES.md, fifth round).

Each stage on the real frames whose failure it was made for, against the stage off:
``hold`` (a tiny box drawn mostly on background keeps its size near the reviewer's: truck4_1),
``fresh`` (the correlation filter may overrule corners selected on the reviewer's box in the
first frames: Gull2's crossing gull), ``recentre.reach`` (the colour centroid over the box grown
by half, so a held box still finds the truck it slid off).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.effort import simulate_corrections
from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import evaluate, iou
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.types import Box


def _clip(shared_data: Path, name: str, stop: int | None = None) -> tuple[list[np.ndarray], list[Box | None]]:
    d = shared_data / name
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / f"{name}.txt", expected=len(files))
    files, gt = files[:stop], gt[:stop]
    return [cv2.imread(str(f)) for f in files], gt


def _params(**groups: dict) -> DroTrackParams:
    return DroTrackParams.from_dict(groups, preset("angular"))


def _run(params: DroTrackParams, frames: list[np.ndarray], box: Box) -> list[Box | None]:
    t = DroTrack(params)
    return [t.init(frames[0], box).box] + [t.update(f).box for f in frames[1:]]


def _iou(a: Box | None, b: Box) -> float:
    return 0.0 if a is None else float(iou(np.array([a.as_tuple()]), np.array([b.as_tuple()]))[0])


def test_paper_presets_keep_the_stages_off() -> None:
    for name in ("paper-angular", "paper-fcm", "paper-full"):
        p = preset(name)
        assert not p.hold.enabled and not p.fresh.enabled
    p = preset("angular")
    assert p.hold.enabled and p.fresh.enabled


def test_bad_values_are_refused() -> None:
    for groups in ({"hold": {"max_step": 2.0}}, {"hold": {"tiny": -1}}, {"fresh": {"frames": -1}}, {"recentre": {"reach": 0.5}}):
        with pytest.raises(InputError):
            _params(**groups)


def test_truck4_1_needs_fewer_corrections_with_the_size_held(shared_data: Path) -> None:
    """The 11x8 px truck between palm trees: its box's corners are the trees' and the road's,
    their spread grows the box ~1 % a frame past the truck (18.8x10.6 for 13x10 px, 29 frames
    after a correction), and the reviewer corrects every 2-29 frames. Held: 16 -> 11."""
    frames, gt = _clip(shared_data, "truck4_1")

    def corrections(on: bool) -> int:
        t = DroTrack(_params(hold={"enabled": on}))
        return simulate_corrections("x", t.init, lambda f: t.update(f).box, enumerate(frames), gt).corrections

    off, on = corrections(False), corrections(True)
    assert off >= 15, off  # the premise: the box grows off the truck
    assert on <= off - 3, (on, off)


def test_the_held_size_changes_at_most_max_step_a_frame(shared_data: Path) -> None:
    frames, gt = _clip(shared_data, "truck4_1", 40)
    frames, gt = frames[8:], gt[8:]  # a correction at frame 8 (16x9 px)

    def steps(on: bool) -> np.ndarray:
        boxes = _run(_params(hold={"enabled": on}), frames, gt[0])  # type: ignore[arg-type]
        w = np.array([b.w for b in boxes if b is not None])
        return w[1:] / w[:-1]

    assert steps(False).max() > 1.03  # the premise: the corners' spread moves it faster
    assert steps(True).max() <= 1.01 + 1e-9


@pytest.mark.parametrize("name", ["Gull2", "wakeboard10"])
def test_the_hold_leaves_other_tracks_alone(shared_data: Path, name: str) -> None:
    """Gull2's box is larger than two LK windows; wakeboard10's 9 px rider is tiny but its
    colours reproduce the reviewer's box (the extent's check): the corners are the rider's."""
    frames, gt = _clip(shared_data, name, 40)
    on = _run(_params(hold={"enabled": True}), frames, gt[0])  # type: ignore[arg-type]
    off = _run(_params(hold={"enabled": False}), frames, gt[0])  # type: ignore[arg-type]
    assert on == off


def test_gull2_correction_as_the_second_gull_crosses_stays_on_the_gull(shared_data: Path) -> None:
    """Frame 50: the reviewer corrects the box while the second gull overlaps the first; the
    corners selected on the reviewer's box follow the second gull (4 of 4 by frame 52, IoU 0.23
    at confidence 0.93); the filter learnt on the reviewer's box stays on the gull."""
    frames, gt = _clip(shared_data, "Gull2", 56)
    frames, gt = frames[50:], gt[50:]

    def ious(on: bool) -> list[float]:
        boxes = _run(_params(fresh={"enabled": on}), frames, gt[0])  # type: ignore[arg-type]
        return [_iou(b, g) for b, g in zip(boxes, gt) if g is not None]

    off, on = ious(False), ious(True)
    assert min(off[1:]) < 0.3, off  # the premise: the box goes with the second gull
    assert min(on[1:]) >= 0.5, on


def test_the_fresh_override_ends_after_its_frames(shared_data: Path) -> None:
    """With no frames the stage is off bit for bit (the override's point gate as before)."""
    frames, gt = _clip(shared_data, "Gull2", 56)
    frames, gt = frames[50:], gt[50:]
    zero = _run(_params(fresh={"enabled": True, "frames": 0}), frames, gt[0])  # type: ignore[arg-type]
    off = _run(_params(fresh={"enabled": False}), frames, gt[0])  # type: ignore[arg-type]
    assert zero == off


def test_recentring_finds_the_truck_its_held_box_slid_off(shared_data: Path) -> None:
    """With the size held the box no longer grows over the truck it slid off; by the time the
    background lock fills (20 frames) the truck is partly outside it, and the colour centroid
    of the box alone has nothing to pull to. Over 1.5x the box it does. Frames 0-89."""
    frames, gt = _clip(shared_data, "truck4_1", 90)

    def p20(reach: float) -> float:
        boxes = _run(_params(recentre={"enabled": True, "reach": reach}), frames, gt[0])  # type: ignore[arg-type]
        return evaluate(boxes, gt).precision_20

    assert p20(1.0) < 0.5  # the premise
    assert p20(1.5) >= 0.9
