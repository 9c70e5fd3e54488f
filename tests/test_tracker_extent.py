"""The box's extent stage (tracker/extent.py ``fit_extent``/``pull``/``calibrate``, params
``extent``): the box's width and height pulled toward the target's extent measured on a
foreground map, each axis on its own.

Synthetic frames with exact ground truth (a textured target on synth.py's ground; synth's
turning car, whose box goes from portrait to landscape) and a real one (Gull2 opening its
wings, where the box used to keep its size).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.synth import make_turning
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import extent
from drotrack_annotate.types import Box

CX, CY = 160.0, 120.0


def _target_frame(w: int, h: int, seed: int = 0) -> np.ndarray:
    """A grass-like ground (smooth, faint grain) with a textured red ``w`` x ``h`` target
    centred at (CX, CY)."""
    rng = np.random.default_rng(seed + 1)
    grain = cv2.GaussianBlur(rng.normal(0, 6, (240, 320, 3)).astype(np.float32), (0, 0), 1.0)
    img = np.clip(np.array([60, 120, 70], np.float32) + grain, 0, 255).astype(np.uint8)
    x0, y0 = int(CX - w / 2), int(CY - h / 2)
    rng = np.random.default_rng(seed)
    img[y0 : y0 + h, x0 : x0 + w] = np.clip(np.array([40, 70, 215]) + rng.normal(0, 25, (h, w, 3)), 0, 255).astype(np.uint8)
    return img


def _on(p: DroTrackParams | str = "angular", **kw: object) -> DroTrackParams:
    base = preset(p) if isinstance(p, str) else p
    return DroTrackParams.from_dict({"extent": {"enabled": True, **kw}}, base)


def _off(p: str = "angular") -> DroTrackParams:
    return DroTrackParams.from_dict({"extent": {"enabled": False}}, preset(p))


@pytest.mark.parametrize("cue", ["edges", "colour", "both"])
def test_fit_measures_a_target_wider_than_its_box(cue: str) -> None:
    img = _target_frame(48, 24)
    lik = extent.target_likelihood(img, Box(CX - 24, CY - 12, 48, 24))
    fit = extent.fit_extent(img, (CX, CY), (24.0, 24.0), lik, cue, 2.5, 64)
    assert fit is not None and not fit.touches
    assert fit.contrast > 0.3, fit
    # Within 15 %: the edge cue reads the boundary's gradient, which spreads a pixel or two past it.
    assert abs(fit.size[0] / 48 - 1) <= 0.15 and abs(fit.size[1] / 24 - 1) <= 0.15, fit.size


def test_fit_on_a_box_larger_than_its_target_measures_the_target() -> None:
    img = _target_frame(20, 30)
    fit = extent.fit_extent(img, (CX, CY), (34.0, 40.0), None, "edges", 2.5, 64)
    assert fit is not None and not fit.touches
    assert abs(fit.size[0] / 20 - 1) <= 0.3 and abs(fit.size[1] / 30 - 1) <= 0.2, fit.size  # 25 x 34 measured: the boundary's gradient


def test_pull_moves_each_axis_on_its_own_and_refuses_unclear_fits() -> None:
    good = extent.ExtentFit(size=(48.0, 24.0), contrast=0.8, touches=False)
    kx, ky = extent.pull((24.0, 24.0), good, 0.1, 0.3, 2.5, 0.05)
    assert kx == pytest.approx(1.05) and ky == pytest.approx(1.0)  # 2 ** 0.1 = 1.07, capped
    kx, _ = extent.pull((40.0, 24.0), good, 0.1, 0.3, 2.5, 0.05)
    assert kx == pytest.approx(1.2**0.1)
    kx, ky = extent.pull((60.0, 24.0), good, 0.5, 0.3, 2.5, 0.05)
    assert kx == pytest.approx(1 / 1.05) and ky == pytest.approx(1.0)
    for bad, why in [
        (extent.ExtentFit((48.0, 24.0), 0.8, True), "touches the window's border"),
        (extent.ExtentFit((48.0, 24.0), 0.1, False), "low contrast"),
        (extent.ExtentFit((48.0, 24.0), float("nan"), False), "no contrast"),
        (extent.ExtentFit((100.0, 24.0), 0.8, False), "beyond max_ratio"),
        (None, "no fit"),
    ]:
        assert extent.pull((24.0, 24.0), bad, 0.1, 0.3, 2.5, 0.05) == (1.0, 1.0), why


def test_calibration_uses_a_cue_only_where_it_shows_the_reviewer_box() -> None:
    img = _target_frame(30, 30)
    box = Box(CX - 15, CY - 15, 30, 30)
    lik = extent.target_likelihood(img, box)
    cal = extent.calibrate(img, box, lik, ("edges", "colour"), 2.5, 64, 1.4, 0.3)
    assert cal is not None and cal.cue in ("edges", "colour")
    assert all(abs(b - 1) < 0.2 for b in cal.bias), cal
    # A box drawn on a patch of ground next to a target twice its size (truck4_1's palm tree):
    # no cue reproduces it, the stage stays off for the track.
    big = _target_frame(60, 60)
    assert extent.calibrate(big, Box(CX - 12, CY - 12, 24, 24), None, ("edges",), 2.5, 64, 1.4, 0.3) is None


def _track(params: DroTrackParams, frames, box: Box) -> list[Box | None]:  # type: ignore[no-untyped-def]
    t = DroTrack(params)
    return [t.init(frames[0], box).box] + [t.update(f).box for f in frames[1:]]


def test_the_box_turns_with_the_car() -> None:
    """synth's car turns a quarter circle: its box goes from 19x40 to 40x19 at the same area.
    Without the stage the box keeps its portrait shape (IoU ~0.4 at the end, as car14's 31x48
    against 49x32); with it the box follows the turn."""
    seq = make_turning(60)
    frames = list(seq)
    gt = seq.boxes
    tail = slice(45, 60)
    res = {}
    # The colour cue: the synthetic car is flat red, its edges are the road's as much as its own.
    for name, p in (("on", _on(cue="colour")), ("off", _off())):
        boxes = _track(p, frames, gt[0])
        assert all(b is not None for b in boxes), name
        ov = iou(boxes_to_array(boxes), boxes_to_array(gt))
        aspect = np.mean([b.w / b.h for b in boxes[tail]])  # type: ignore[union-attr]
        res[name] = (float(np.mean(ov[tail])), float(aspect))
    assert res["off"][1] < 1.0, res  # the premise: without the stage the box stays portrait
    assert res["on"][1] > 1.2, res  # ... with it, landscape (the truth: 2.1; 1.4 measured)
    assert res["on"][0] > res["off"][0] + 0.1, res  # 0.51 against 0.34 measured


def test_off_runs_nothing_of_the_stage(monkeypatch) -> None:
    def boom(*a: object, **k: object) -> None:
        raise AssertionError("extent stage ran while off")

    monkeypatch.setattr(extent, "fit_extent", boom)
    monkeypatch.setattr(extent, "calibrate", boom)
    seq = make_turning(12)
    for p in (_off(), preset("paper-angular")):
        _track(p, list(seq), seq.boxes[0])


def test_paper_presets_turn_it_off() -> None:
    for name in ("paper-angular", "paper-full"):
        assert not preset(name).extent.enabled


def test_gull2_box_grows_with_the_wings(shared_data: Path) -> None:
    """Gull2 frames 0-47: the gull opens its wings from 29x24 to ~50x45; the box kept ~31x26
    (IoU 0.39-0.63 on 24-47 with the stage off), the edges' extent grows it."""
    d = shared_data / "Gull2"
    files = sorted((d / "img").glob("*.jpg"))[:48]
    gt = read_boxes(d / "Gull2.txt", expected=len(sorted((d / "img").glob("*.jpg"))))[:48]
    frames = [cv2.imread(str(f)) for f in files]
    got = {}
    for name, p in (("on", _on()), ("off", _off())):
        boxes = _track(p, frames, gt[0])  # type: ignore[arg-type]
        ov = np.nan_to_num(iou(boxes_to_array(boxes), boxes_to_array(gt)))
        got[name] = float(ov[24:48].mean())
    assert got["off"] < 0.65, got  # the premise: without it the box stays small
    assert got["on"] > got["off"] + 0.15, got


def test_one_frame_s_flap_does_not_move_the_measurement() -> None:
    """The measurement is the median of the last fits: a single tall segment (a wing's
    up-stroke) does not count, a change that lasts does; touching fits enter nothing."""
    recent: tuple[tuple[float, float], ...] = ()
    for size in [(40.0, 30.0)] * 4:
        _, recent = extent.smoothed(recent, extent.ExtentFit(size, 0.8, False), 5)
    flap, recent = extent.smoothed(recent, extent.ExtentFit((40.0, 60.0), 0.8, False), 5)
    assert flap is not None and flap.size == (40.0, 30.0)
    touching = extent.ExtentFit((90.0, 90.0), 0.8, True)
    assert extent.smoothed(recent, touching, 5) == (touching, recent)
    for _ in range(3):
        last, recent = extent.smoothed(recent, extent.ExtentFit((40.0, 20.0), 0.8, False), 5)
    assert last is not None and last.size == (40.0, 20.0)


@pytest.mark.parametrize(
    "field,value",
    [("cue", "sobel"), ("padding", 1.0), ("max_side", 8), ("every", 0), ("rate", 1.5), ("max_ratio", 0.5), ("steady", 0.9), ("median_of", 0), ("tolerance", 0.5), ("enabled", "yes")],
)
def test_bad_extent_parameters_are_refused_by_name(field: str, value: object) -> None:
    from drotrack_annotate.errors import InputError

    with pytest.raises(InputError, match=f"extent.{field}"):
        DroTrackParams.from_dict({"extent": {field: value}})
