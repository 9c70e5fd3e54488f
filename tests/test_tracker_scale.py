"""The box's size under a camera zoom and from its appearance (eighth round, zoom):
``scaling.camera`` (the ground's zoom, from the re-centring's similarity of the background,
bounds the size factor; a ``hold`` track follows it alone) and ``scalefilter`` (a DSST-style
1-D scale filter, tracker/scalefilter.py). Both off by default (benchmarks/FAILURES.md).

Synthetic frames with exact ground truth: a small target driving over textured ground while
the camera zooms in or out (the box's truth is the reviewer's box carried by the zoom), and a
textured target at known scales for the filter.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DroTrackParams, ScaleFilterParams, preset
from drotrack_annotate.stress import similarity
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import scalefilter
from drotrack_annotate.tracker import scaling
from drotrack_annotate.tracker import drotrack as drotrack_mod
from drotrack_annotate.types import Box

W, H = 320, 240


def _ground(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Multi-scale grey-green noise: texture at every scale, so the camera's corners hold."""
    acc = np.zeros((h, w), np.float32)
    for cell, amp in ((24, 60.0), (6, 30.0), (2, 14.0)):
        g = rng.random((h // cell + 2, w // cell + 2)).astype(np.float32)
        acc += amp * cv2.resize(g, (g.shape[1] * cell, g.shape[0] * cell), interpolation=cv2.INTER_CUBIC)[:h, :w]
    return np.clip(np.stack([acc * 0.8 + 30, acc + 40, acc * 0.9 + 35], 2), 0, 255).astype(np.uint8)


def _zooming(zoom: float, n: int = 90, speed: float = 0.8, seed: int = 0) -> tuple[list[np.ndarray], list[Box]]:
    """A 6x5 px red target driving over the ground at ``speed`` px a frame while the camera
    zooms by ``zoom`` over the clip. The reviewer's box is 12x10 (mostly ground: no foreground
    map reproduces it, so the track is a ``hold`` one, truck4_1's case); its truth is that box
    carried by the zoom about the target."""
    rng = np.random.default_rng(seed)
    world = _ground(rng, 2 * H, 2 * W)
    frames, boxes = [], []
    for i in range(n):
        tx, ty = W - 20 + speed * i, H + 0.3 * speed * i
        img = world.copy()
        x0, y0 = int(round(tx - 3)), int(round(ty - 2.5))
        img[y0 : y0 + 5, x0 : x0 + 6] = (40, 90, 230)
        s = zoom ** (i / (n - 1))
        m = similarity(s, 0.0, (W - 20 + speed * i * 0.7, H), (W / 2, H / 2))
        frames.append(cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT))
        cx, cy = m[:, :2] @ (x0 + 3.0, y0 + 2.5) + m[:, 2]
        boxes.append(Box(cx - 6 * s, cy - 5 * s, 12 * s, 10 * s))
    return frames, boxes


def _size_ratio(p: DroTrackParams, frames: list[np.ndarray], gt: list[Box]) -> float:
    t = DroTrack(p)
    t.init(frames[0], gt[0])
    r = None
    for f in frames[1:]:
        r = t.update(f)
    assert r is not None and r.box is not None
    return math.sqrt(r.box.w * r.box.h / (gt[-1].w * gt[-1].h))


def _camera(on: bool) -> DroTrackParams:
    return DroTrackParams.from_dict({"scaling": {"camera": on}}, preset("angular"))


def test_camera_zoom_reads_a_similarity_s_scale() -> None:
    assert scaling.camera_zoom(similarity(1.2, 0.3, (5.0, 7.0), (1.0, 2.0))) == pytest.approx(1.2)
    assert math.isnan(scaling.camera_zoom(None))
    assert math.isnan(scaling.camera_zoom(np.zeros((2, 3))))


def test_about_camera_bounds_the_corners_factor_about_the_zoom() -> None:
    assert scaling.about_camera(1.005, 1.0, 0.01, 0.05) == 1.005  # within the band: as is
    assert scaling.about_camera(1.04, 1.0, 0.01, 0.05) == pytest.approx(1.01)
    assert scaling.about_camera(0.9, 1.02, 0.01, 0.05) == pytest.approx(1.02 / 1.01)
    assert scaling.about_camera(0.9, 1.02, 0.0, 0.05) == pytest.approx(1.02)  # band 0: the zoom alone
    assert scaling.about_camera(1.0, 1.2, 0.0, 0.05) == pytest.approx(1.05)  # still max_step a frame
    assert scaling.about_camera(0.97, float("nan"), 0.0, 0.05) == 0.97  # no camera measured


@pytest.mark.parametrize("zoom", [1.6, 0.6])
def test_a_hold_track_s_size_follows_the_camera_s_zoom(zoom: float) -> None:
    """The corners of a tiny box are on two motion layers (the target and the ground it
    drives over): their spread drifts (measured: the box 1.35x the truth zooming in, 2.75x
    zooming out); the ground's zoom gives the size (within 1 % measured)."""
    frames, gt = _zooming(zoom)
    off = _size_ratio(_camera(False), frames, gt)
    on = _size_ratio(_camera(True), frames, gt)
    assert abs(math.log(off)) > math.log(1.25), off  # the premise: the old size drifts
    assert abs(math.log(on)) < math.log(1.05), on


def test_the_camera_switch_off_reads_no_camera(monkeypatch) -> None:
    def boom(*a: object, **k: object) -> float:
        raise AssertionError("scaling.camera read the camera while off")

    monkeypatch.setattr(drotrack_mod, "camera_zoom", boom)
    frames, gt = _zooming(1.6, n=12)
    for p in (_camera(False), preset("angular"), preset("paper-angular")):
        _size_ratio(p, frames, gt)
    monkeypatch.undo()
    with pytest.raises(AssertionError):  # ... and the check can fail: on, it is read
        monkeypatch.setattr(drotrack_mod, "camera_zoom", boom)
        _size_ratio(_camera(True), frames, gt)


def _textured(scale: float) -> np.ndarray:
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (200, 200, 3)).astype(np.uint8), (0, 0), 2)
    img = np.full((H, W, 3), (60, 120, 70), np.uint8)
    t = cv2.resize(tex, None, fx=0.2 * scale, fy=0.15 * scale, interpolation=cv2.INTER_AREA)
    h, w = t.shape[:2]
    img[120 - h // 2 : 120 - h // 2 + h, 160 - w // 2 : 160 - w // 2 + w] = t
    return img


def test_the_scale_filter_reads_the_direction_of_a_size_change() -> None:
    """Learnt on one frame's 40x30 target, it reads the same target 8 % larger as larger and
    8 % smaller as smaller (one frame's estimate is biased toward 1, as DSST's: 1.02-1.04
    measured for 1.08), and the unchanged target as unchanged."""
    p = ScaleFilterParams(enabled=True, n_scales=33)
    m = scalefilter.init_model(_textured(1.0), (160.0, 120.0), (40.0, 30.0), p)
    same = scalefilter.estimate(m, _textured(1.0), (160.0, 120.0), (40.0, 30.0), p)
    up = scalefilter.estimate(m, _textured(1.08), (160.0, 120.0), (40.0, 30.0), p)
    down = scalefilter.estimate(m, _textured(1 / 1.08), (160.0, 120.0), (40.0, 30.0), p)
    assert same.factor == pytest.approx(1.0, abs=0.003)
    assert up.factor > 1.01 and down.factor < 0.99, (up, down)
    assert up.margin >= 1.0 and down.margin >= 1.0


def test_the_scale_filter_off_runs_nothing(monkeypatch) -> None:
    def boom(*a: object, **k: object) -> None:
        raise AssertionError("scale filter ran while off")

    for name in ("init_model", "estimate", "learn"):
        monkeypatch.setattr(scalefilter, name, boom)
    frames, gt = _zooming(1.6, n=8)
    for p in (preset("angular"), preset("paper-angular")):
        _size_ratio(p, frames, gt)
    on = DroTrackParams.from_dict({"scalefilter": {"enabled": True}}, preset("angular"))
    with pytest.raises(AssertionError):
        _size_ratio(on, frames, gt)


def test_paper_presets_turn_both_off() -> None:
    for name in ("paper-angular", "paper-full"):
        assert not preset(name).scaling.camera and not preset(name).scalefilter.enabled


@pytest.mark.parametrize(
    "group,field,value",
    [("scaling", "camera", "yes"), ("scaling", "camera_band", 2.0), ("scalefilter", "n_scales", 4), ("scalefilter", "step", 1.0),
     ("scalefilter", "margin", 0.5), ("scalefilter", "mode", "both"), ("scalefilter", "side", 4), ("scalefilter", "enabled", 1)],
)
def test_bad_parameters_are_refused_by_name(group: str, field: str, value: object) -> None:
    with pytest.raises(InputError, match=f"{group}.{field}"):
        DroTrackParams.from_dict({group: {field: value}}, preset("angular"))
