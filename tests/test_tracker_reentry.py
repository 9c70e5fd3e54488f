"""A target that leaves the view and comes back elsewhere (tracker/reentry.py, ``reentry``).

The camera's motion carries the lost box (a whole-frame homography from a grid of LK points on
a shrunk frame); a target whose motion takes it out of the frame is lost at once instead of
the box staying on whatever lies at the edge; the recovery window follows the carried box,
and a candidate the NCC finds is confirmed by the correlation filter. Checked on a synthetic
pan with exact boxes and on real footage (car14) seen through a panning view."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.params import DroTrackParams, ReentryParams, preset
from drotrack_annotate.synth import crop_view, make_reentry, pan_path, view_box
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import reentry
from drotrack_annotate.types import Box, TrackStatus

OFF = DroTrackParams.from_dict({"reentry": {"enabled": False}}, preset("angular"))


def _iou(a: Box | None, b: Box | None) -> float:
    return float(iou(boxes_to_array([a]), boxes_to_array([b]))[0]) if a is not None and b is not None else 0.0


def _centre_error(a: Box, b: Box) -> float:
    return float(np.hypot(a.x + a.w / 2 - b.x - b.w / 2, a.y + a.h / 2 - b.y - b.h / 2))


def _run(params: DroTrackParams | str, frames: list[np.ndarray], gt: list[Box | None]) -> list:
    t = DroTrack(params)
    return [t.init(frames[0], gt[0])] + [t.update(f) for f in frames[1:]]


def _texture(seed: int, h: int = 480, w: int = 640) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 2.0)


def test_camera_motion_of_a_pan_and_a_zoom() -> None:
    p = ReentryParams()
    img = _texture(1, 720, 1280)
    a, b = crop_view(img, (300, 200), (640, 360)), crop_view(img, (316, 191), (640, 360))
    hm = reentry.camera_homography(reentry.shrink(a, p), reentry.shrink(b, p), p)
    assert hm is not None
    (x, y), k = reentry.carry((600.0, 20.0), (30.0, 30.0), hm)
    # The view moved +16, -9: a ground point moves -16, +9 in the picture, even outside it.
    assert abs(x - 584) < 1.5 and abs(y - 29) < 1.5 and abs(k - 1) < 0.02, (x, y, k)
    (x, y), _ = reentry.carry((-200.0, 500.0), (30.0, 30.0), hm)
    assert abs(x + 216) < 3 and abs(y - 509) < 3, (x, y)
    # A 10 % zoom about the centre: the local scale follows it.
    big = cv2.resize(img, None, fx=1.1, fy=1.1, interpolation=cv2.INTER_LINEAR)
    c = crop_view(big, (round(940 * 1.1 - 320), round(560 * 1.1 - 180)), (640, 360))
    hm = reentry.camera_homography(reentry.shrink(crop_view(img, (620, 380), (640, 360)), p), reentry.shrink(c, p), p)
    assert hm is not None
    (x, y), k = reentry.carry((320.0, 180.0), (30.0, 30.0), hm)
    assert abs(k - 1.1) < 0.03 and abs(x - 320) < 3 and abs(y - 180) < 3, (x, y, k)
    # A blank frame (a dropped signal) gives no motion rather than a wild guess.
    assert reentry.camera_homography(reentry.shrink(a, p), reentry.shrink(np.zeros_like(a), p), p) is None


def test_pan_path_and_view_box() -> None:
    assert pan_path([(0, 0), (10, 0), (10, 4)], [2, 2]) == [(0, 0), (5, 0), (10, 0), (10, 2), (10, 4)]
    with pytest.raises(InputError):
        pan_path([(0, 0), (1, 1)], [0])
    b = Box(100.0, 50.0, 20.0, 20.0)
    assert view_box(b, (90, 40), (64, 48)) == Box(10.0, 10.0, 20.0, 20.0)
    assert view_box(b, (105, 40), (64, 48)) == Box(0.0, 10.0, 15.0, 20.0)  # 75 % inside: clipped
    assert view_box(b, (111, 40), (64, 48)) is None  # 45 % inside: absent


@pytest.mark.parametrize("preset_name", ["angular", "angular-hs"])
def test_target_that_left_the_view_is_found_where_it_comes_back(preset_name: str) -> None:
    frames, gt = make_reentry()
    absent = [i for i, g in enumerate(gt) if g is None]
    back = next(i for i in range(absent[0], len(gt)) if gt[i] is not None and gt[i].h >= 29)  # wholly in view again
    assert absent[0] > 10 and back - absent[-1] <= 3 and len(absent) > 25
    res = _run(preset_name, frames, gt)
    # A box only where the target is: none on any absent frame (each would be a state fix).
    assert all(res[i].box is None and res[i].status is TrackStatus.LOST for i in absent)
    assert all(_iou(res[i].box, gt[i]) > 0.7 for i in range(absent[0]) if gt[i].w > 25)
    found = next((i for i in range(absent[-1] + 1, len(gt)) if res[i].box is not None), None)
    assert found is not None and found <= back + 3, (found, back)
    # On the target from then on (centre within a third of its size); re-initialised on a target
    # cut by the frame's edge, the box may sit a few pixels off it.
    err = [_centre_error(res[i].box, gt[i]) / 30 for i in range(found, len(gt))]
    assert max(err) < 0.34 and min(_iou(res[i].box, gt[i]) for i in range(found, len(gt))) > 0.4, err
    # Re-found by the recovery (the search, or the check at the carried box), reported uncertain.
    assert res[found].status is TrackStatus.UNCERTAIN and res[found].diagnostics.corners.reason.startswith("recover")
    # Where it came back is ~250 px from where it left: outside any window around the last box.
    left = res[absent[0] - 1].box
    assert left is not None and abs(gt[back].x - left.x) > 200


def test_without_the_switch_the_target_is_never_found_again() -> None:
    frames, gt = make_reentry()
    res = _run(OFF, frames, gt)
    last = max(i for i, g in enumerate(gt) if g is None)
    assert all(r.box is None for r in res[last + 1 :])  # why the switch exists


def test_a_target_driving_out_of_the_view_is_lost_at_once(shared_data) -> None:
    """car14 (UAV123) frames 305-364 through a 640x360 view that pans so the car (~20 px)
    drives out through the left edge, then comes back from the top ~380 px to the right. The
    frame after it is out is lost (before this, the coasting and the filter took the road at
    the edge for eight frames at confidence 0.8); it is re-found where it came back (the
    camera-carried box, confirmed by the filter) and followed."""
    from drotrack_annotate.boxio import read_boxes

    d = shared_data / "car14"
    files = sorted((d / "img").glob("*.jpg"))
    gt_all = read_boxes(d / "car14.txt", expected=len(files))
    path = pan_path([(280, 35), (280, 35), (640, 35), (640, 250), (150, 250), (150, 100), (150, 100)], [4, 12, 8, 16, 10, 10])
    view = (640, 360)
    frames = [crop_view(cv2.imread(str(files[305 + i])), o, view) for i, o in enumerate(path)]
    gt = [view_box(gt_all[305 + i], o, view) for i, o in enumerate(path)]
    absent = [i for i, g in enumerate(gt) if g is None]
    res = _run("angular", frames, gt)
    assert all(res[i].box is None for i in absent), [i for i in absent if res[i].box is not None]
    found = next((i for i in range(absent[-1] + 1, len(gt)) if res[i].box is not None), None)
    assert found is not None and found <= absent[-1] + 10, found
    # On the car (centre within half its size); the size is the recovery's nearest of three.
    err = [_centre_error(res[i].box, gt[i]) / max(gt[i].w, gt[i].h) for i in range(found, len(gt))]
    ious = [_iou(res[i].box, gt[i]) for i in range(found, len(gt))]
    assert max(err) < 0.5 and min(ious) > 0.3, (err, ious)
    v = res[found].diagnostics.recovery
    assert v.accepted and any(np.isfinite(v.psr)) and max(x for x in v.psr if np.isfinite(x)) >= ReentryParams().verify_psr
    off = _run(OFF, frames, gt)
    # Without it: a box on the road at the edge (one coasting frame now that the extent shrinks
    # the box to the car and LK gives up; eight before it) and the car never found again.
    assert any(off[i].box is not None for i in absent)
    assert all(off[i].box is None for i in range(absent[-1] + 1, len(gt)))


def test_paper_presets_and_params() -> None:
    assert not preset("paper-angular").reentry.enabled and preset("angular").reentry.enabled
    with pytest.raises(InputError, match="reentry.leave_below"):
        DroTrackParams.from_dict({"reentry": {"leave_below": 2}}, preset("angular"))
    with pytest.raises(InputError, match="reentry.side"):
        ReentryParams(side=10)
