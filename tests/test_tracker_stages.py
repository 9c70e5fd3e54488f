"""Each DroTrack stage on synthetic images where the answer is known exactly."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from drotrack_annotate.params import CornerParams, FCMParams, FlowParams, ScalingParams
from drotrack_annotate.tracker.correction import anchor_offsets, corrected_centre, hull_centre
from drotrack_annotate.tracker.corners import color_hist, crop, hist_similarity, select_corners
from drotrack_annotate.tracker.fcm import hesitant, memberships, segments, sifcm
from drotrack_annotate.tracker.flow import roi_around, track_points
from drotrack_annotate.tracker.scaling import angular_scale, angular_weight, point_scale


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth random texture, uint8 (h, w): LK-friendly gradients at every scale."""
    rng = np.random.default_rng(seed)
    img = rng.random((h, w)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    m = np.array([[1, 0, dx], [0, 1, dy]], np.float32)
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


# -- stage 1: adaptive corners ----------------------------------------------------------------
def square_scene() -> np.ndarray:
    """Grey background, a red square whose four corners are Shi-Tomasi corners (BGR uint8)."""
    img = np.full((120, 160, 3), 90, np.uint8)
    cv2.rectangle(img, (60, 40), (99, 79), (30, 30, 220), -1)  # corners at (60,40)...(99,79)
    return img


def test_corners_closest_to_the_centre_are_kept() -> None:
    img = square_scene()
    # A box whose centre (64, 44) is nearest the square's top-left corner (60, 40).
    box = (44.0, 24.0, 40.0, 40.0)
    sel, d = select_corners(img, box, CornerParams(n_points=1))
    assert d.accepted and d.kept == 1 and d.found >= 1
    assert np.linalg.norm(sel.points[0] - np.array([60, 40])) <= 1.5
    assert d.beta <= 0.5 * (40 + 40) and d.alpha >= 0.5


def test_several_corners_give_their_hull_centre() -> None:
    img = square_scene()
    box = (50.0, 30.0, 60.0, 60.0)  # holds all four square corners; centre (80, 60)
    sel, d = select_corners(img, box, CornerParams(n_points=4))
    assert d.accepted and d.kept == 4
    cx, cy = hull_centre(sel.points)
    assert abs(cx - 79.5) < 1.5 and abs(cy - 59.5) < 1.5


def test_alpha_rejects_a_corner_whose_surroundings_do_not_look_like_the_template() -> None:
    img = square_scene()
    box = (44.0, 24.0, 40.0, 40.0)
    green = color_hist(np.full((20, 20, 3), (20, 200, 20), np.uint8), 8)
    sel, d = select_corners(img, box, CornerParams(n_points=1, max_iterations=3), [green])
    # Nothing looks green: the best candidate is taken and the diagnostics say so.
    assert not d.accepted and d.fallback == "best-candidate" and d.iterations == 3
    assert d.alpha < 0.5


def test_beta_rejects_corners_far_from_the_centre() -> None:
    img = square_scene()
    box = (44.0, 24.0, 40.0, 40.0)
    sel, d = select_corners(img, box, CornerParams(n_points=1, beta=0.01, max_iterations=2))
    assert not d.accepted and d.fallback == "best-candidate"


def test_flat_box_falls_back_to_its_centre() -> None:
    img = np.full((60, 60, 3), 128, np.uint8)
    sel, d = select_corners(img, (10.0, 10.0, 20.0, 20.0), CornerParams(max_iterations=2))
    assert d.fallback == "box-centre" and not d.accepted
    assert np.allclose(sel.points, [[20.0, 20.0]])


def test_histogram_similarity_is_opencv_correlation() -> None:
    a = np.zeros((10, 10, 3), np.uint8)
    a[:, :5] = (200, 10, 10)
    b = a.copy()
    assert hist_similarity(color_hist(a, 8), color_hist(b, 8)) == pytest.approx(1.0)
    c = np.full((10, 10, 3), (10, 10, 200), np.uint8)
    assert hist_similarity(color_hist(a, 8), color_hist(c, 8)) < 0.5
    assert crop(a, -5, -5, 3, 3).shape == (3, 3, 3)
    assert crop(a, 20, 20, 30, 30).size == 0


# -- stage 2: LK + forward-backward ------------------------------------------------------------
@pytest.mark.parametrize("dx, dy", [(3.0, -2.0), (2.5, 1.25), (-6.0, 4.5)])
def test_lk_recovers_a_known_shift(dx: float, dy: float) -> None:
    img = texture(120, 120)
    moved = shift(img, dx, dy)
    pts = np.array([[60, 60], [50, 70], [70, 50]], np.float32)
    new, good, d = track_points(img, moved, pts, FlowParams())
    assert good.all() and d.survived == 3 and d.status_ok == 3
    assert np.allclose(new - pts, [dx, dy], atol=0.1)
    assert d.fb_error < 0.1 and d.dx == pytest.approx(dx, abs=0.1) and d.dy == pytest.approx(dy, abs=0.1)


def test_lk_loses_points_on_a_blank_frame() -> None:
    img = texture(100, 100)
    blank = np.zeros_like(img)
    pts = np.array([[50, 50], [40, 60]], np.float32)
    _, good, d = track_points(img, blank, pts, FlowParams())
    assert not good.any() and d.survived == 0


def test_roi_is_clipped_and_empty_outside() -> None:
    p = FlowParams(roi_margin=1.0, roi_margin_min=10)
    assert roi_around((5, 5, 10, 10), 100, 80, p) == (0, 0, 25, 25)
    assert roi_around((500, 500, 10, 10), 100, 80, p) == (0, 0, 0, 0)


# -- stage 3: relative correction ---------------------------------------------------------------
def test_relative_correction_rescales_the_offset_by_the_height_ratio() -> None:
    # First frame: corner at (40, 30), box centre (50, 50), h0 = 20 -> Delta = (10, 20).
    pts0 = np.array([[40.0, 30.0]], np.float32)
    off = anchor_offsets(pts0, (50.0, 50.0), 20.0)
    # Later: corner at (100, 100), box now 30 high -> CP = F + Delta * 30/20 (Eq. 5-6).
    (cx, cy), d = corrected_centre(np.array([[100.0, 100.0]], np.float32), off, 30.0, 20.0, True)
    assert (cx, cy) == pytest.approx((115.0, 130.0))
    assert d.ratio == pytest.approx(1.5) and d.offset_x == pytest.approx(15.0) and d.offset_y == pytest.approx(30.0)
    # Without relative correction the box is centred on the corner itself.
    (cx, cy), d = corrected_centre(np.array([[100.0, 100.0]], np.float32), off, 30.0, 20.0, False)
    assert (cx, cy) == pytest.approx((100.0, 100.0)) and not d.enabled


def test_correction_median_ignores_one_slipped_point() -> None:
    pts0 = np.array([[0, 0], [10, 0], [0, 10]], np.float32)
    off = anchor_offsets(pts0, (5.0, 5.0), 10.0)
    moved = pts0 + 7.0
    moved[2] += 40.0  # one point slid away
    (cx, cy), _ = corrected_centre(moved, off, 10.0, 10.0, True)
    assert (cx, cy) == pytest.approx((12.0, 12.0))


# -- stage 4: FCM --------------------------------------------------------------------------------
def test_fcm_segments_a_two_colour_image_exactly() -> None:
    img = np.zeros((24, 32, 3), np.uint8)
    img[:, :] = (200, 40, 40)
    img[6:18, 10:22] = (30, 200, 60)  # a 12x12 square
    res = sifcm(img, FCMParams(clusters=2))
    square = np.zeros((24, 32), bool)
    square[6:18, 10:22] = True
    a = res.labels[6, 10]
    assert (res.labels[square] == a).all() and (res.labels[~square] == 1 - a).all()
    assert res.converged
    segs = segments(res.labels, 2, kernel=3)
    boxes = sorted(s.box for s in segs)
    assert (10, 6, 12, 12) in boxes


def test_fcm_memberships_and_hesitation_formulas() -> None:
    x = np.array([[0.0], [1.0], [3.0]], np.float32)
    v = np.array([[0.0], [2.0]], np.float32)
    u = memberships(x, v, 2.0)
    assert np.allclose(u.sum(axis=0), 1.0)
    # pixel on a centre: d = 0 is guarded, membership -> 1, no NaN.
    assert u[0, 0] == pytest.approx(1.0) and np.isfinite(u).all()
    # x=1 is equidistant: 1/2 each; x=3: d = (3, 1) -> u = 1/(1+9) for centre 0.
    assert u[:, 1] == pytest.approx([0.5, 0.5]) and u[0, 2] == pytest.approx(0.1)
    us = hesitant(u, 0.5)
    assert np.allclose(us, 1.5 * u / (1 + 0.5 * u))
    assert (us >= u - 1e-9).all()


def test_fcm_spatial_term_cleans_salt_noise() -> None:
    rng = np.random.default_rng(1)
    img = np.zeros((30, 30, 3), np.uint8)
    img[:, 15:] = 200
    noisy = img.copy()
    flips = rng.random((30, 30)) < 0.04
    noisy[flips] = 255 - noisy[flips]
    with_spatial = sifcm(noisy, FCMParams(clusters=2, q=2.0))
    without = sifcm(noisy, FCMParams(clusters=2, q=0.0))
    truth = (img[:, :, 0] > 100).astype(int)

    def errors(lab: np.ndarray) -> int:
        return int(min((lab != truth).sum(), (lab != 1 - truth).sum()))

    # Plain FCM (q = 0) labels every flipped pixel by its colour; the spatial function
    # relabels at least 80 % of them by their neighbours (the rest touch the boundary).
    assert errors(without.labels) == int(flips.sum())
    assert errors(with_spatial.labels) <= int(flips.sum()) // 5


# -- stage 6: angular scaling ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "dx, dy, case, weight",
    [
        (0.0, 0.0, "none", 0.0),
        (0.0, 5.0, "down", 1.0),
        (0.0, -5.0, "up", 1.0),
        (5.0, 5.0, "right-down", 0.5),
        (5.0, -5.0, "right-up", 0.5),
        (-5.0, -5.0, "left-up", 0.5),
        (-5.0, 5.0, "left-down", 0.5),
        (5.0, 5.0 * math.tan(math.radians(30)), "right-down", 30 / 90),
        (-5.0, 5.0 * math.tan(math.radians(30)), "left-down", 30 / 90),
        (5.0, 0.0, "horizontal", 0.0),
    ],
)
def test_the_seven_angular_cases(dx: float, dy: float, case: str, weight: float) -> None:
    c, w, theta = angular_weight(dx, dy)
    assert c == case and w == pytest.approx(weight)
    if case != "none":
        assert theta == pytest.approx(math.atan2(dy, dx))


def test_moving_down_enlarges_and_up_shrinks() -> None:
    p = ScalingParams(point_weight=0.0, max_step=0.5)
    (w, h), d = angular_scale((100, 100), (100, 110), (20, 10), (640, 480), p, 4.0)
    assert w == pytest.approx(22.0) and h == pytest.approx(11.0) and d.case == "down" and d.ratio == pytest.approx(1.1)
    (w, h), d = angular_scale((100, 100), (100, 90), (20, 10), (640, 480), p, 4.0)
    assert w == pytest.approx(18.0) and d.case == "up"
    (w, h), d = angular_scale((100, 100), (110, 100), (20, 10), (640, 480), p, 4.0)
    assert (w, h) == (20, 10) and d.factor == 1.0  # horizontal: no change
    # the per-frame clamp (not a clamp against the first frame)
    (w, _), d = angular_scale((100, 100), (100, 150), (20, 10), (640, 480), ScalingParams(point_weight=0.0, max_step=0.05), 4.0)
    assert w == pytest.approx(21.0)


def test_point_scale_measures_a_known_zoom() -> None:
    pts = np.array([[0, 0], [10, 0], [0, 10], [10, 10]], np.float32)
    assert point_scale(pts, pts * 1.2 + 5) == pytest.approx(1.2)
    assert math.isnan(point_scale(pts[:1], pts[:1]))
    p = ScalingParams(point_weight=1.0, max_step=0.5)
    (w, h), d = angular_scale((5, 5), (20, 5), (20, 10), (640, 480), p, 4.0, points_factor=1.2)
    assert (w, h) == pytest.approx((24.0, 12.0)) and d.points == pytest.approx(1.2)


# -- not in the paper: velocity prior, Median Flow grid, NCC refinement, coasting ---------------
def test_lk_velocity_prior_follows_a_shift_beyond_lk_reach() -> None:
    prev = texture(160, 240, seed=3)
    cur = shift(prev, 36.0, 0.0)
    pts = np.array([[100.0, 80.0], [110.0, 70.0], [90.0, 90.0]], np.float32)
    fp = FlowParams(max_level=0, win_size=11)  # no pyramid: LK alone reaches a few px
    _, good0, _ = track_points(prev, cur, pts, fp, 11)
    new, good, _ = track_points(prev, cur, pts, fp, 11, guess=(33.0, 2.0))
    assert not good0.all()
    assert good.all() and np.allclose(new - pts, [36.0, 0.0], atol=0.3)


def test_median_flow_grid_measures_a_known_shift_and_zoom() -> None:
    from drotrack_annotate.tracker.flow import grid_points, median_flow

    g = grid_points((10.0, 20.0, 40.0, 30.0), 5)
    assert g.shape == (25, 2) and g[:, 0].min() == pytest.approx(14.0) and g[:, 1].max() == pytest.approx(47.0)
    prev = texture(160, 240, seed=4)
    m = cv2.getRotationMatrix2D((120.0, 80.0), 0.0, 1.04)
    m[:, 2] += (3.0, -2.0)
    cur = cv2.warpAffine(prev, m, (240, 160), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    dx, dy, s, kept, fb = median_flow(prev, cur, (100.0, 60.0, 40.0, 40.0), 6, FlowParams(), 15)
    assert (dx, dy) == pytest.approx((3.0, -2.0), abs=0.3) and s == pytest.approx(1.04, abs=0.01)
    assert kept >= 4 and fb < 0.5
    assert median_flow(prev, np.zeros_like(prev), (100.0, 60.0, 40.0, 40.0), 6, FlowParams(), 15) is None


def test_ncc_refine_finds_the_template_and_scores_the_flow_place() -> None:
    from drotrack_annotate.params import RefineParams
    from drotrack_annotate.tracker.refine import ncc_refine, search_region

    img = texture(120, 160, seed=5)
    tmpl = img[40:70, 60:90].copy()  # centre (75, 55)
    rr = ncc_refine(img, [tmpl], (30.0, 30.0), (40.0, 60.0), RefineParams(template_side=30, max_side=256))
    assert rr is not None and rr.peak == pytest.approx((75.0, 55.0), abs=1.0) and rr.peak_ncc > 0.99
    assert rr.at_ncc < 0.5 and rr.second_ncc < rr.peak_ncc
    # Downscaled (the cost bound): the peak is still found to within the downscale step.
    rr = ncc_refine(img, [tmpl], (30.0, 30.0), (75.0, 55.0), RefineParams(template_side=10, max_side=64))
    assert rr is not None and rr.peak == pytest.approx((75.0, 55.0), abs=3.5) and rr.at_ncc == pytest.approx(rr.peak_ncc, abs=0.15)
    # Two copies: the distance penalty takes the one near the flow's place.
    two = img.copy()
    two[40:70, 10:40] = tmpl  # a copy centred at (25, 55)
    near = ncc_refine(two, [tmpl], (30.0, 30.0), (30.0, 50.0), RefineParams(template_side=30, max_side=256, distance_penalty=0.1))
    assert near is not None and near.peak == pytest.approx((25.0, 55.0), abs=1.0)
    assert ncc_refine(img[:10, :10], [tmpl], (30.0, 30.0), (5.0, 5.0), RefineParams()) is None
    assert search_region((50.0, 50.0), (20.0, 10.0), (160, 120), 1.0, 4.0) == (20, 25, 80, 75)
    assert search_region((5.0, 5.0), (20.0, 10.0), (160, 120), 1.0, 4.0) == (0, 0, 35, 30)


def _jump_clip() -> tuple[list[np.ndarray], list[tuple[float, float]]]:
    """A red textured 30x30 target on a grey texture, 2 px/frame, then a 26 px jump at frame 4."""
    bg = cv2.cvtColor(texture(160, 240, seed=6) // 2 + 60, cv2.COLOR_GRAY2BGR)
    patch = cv2.cvtColor(texture(30, 30, seed=7), cv2.COLOR_GRAY2BGR).astype(np.int16)
    patch = np.clip(patch * np.array([0.3, 0.3, 1.0]) + np.array([0, 0, 60]), 0, 255).astype(np.uint8)
    xs = [60.0, 62.0, 64.0, 66.0, 92.0, 94.0]
    frames = []
    for x in xs:
        f = bg.copy()
        f[60:90, int(x) : int(x) + 30] = patch
        frames.append(f)
    return frames, [(x, 60.0) for x in xs]


def test_coasting_carries_the_track_through_a_jump_the_flow_cannot_follow() -> None:
    from drotrack_annotate.params import DroTrackParams, preset
    from drotrack_annotate.tracker import DroTrack
    from drotrack_annotate.types import Box, TrackStatus

    frames, pos = _jump_clip()
    slow_lk = {"flow": {"max_level": 0, "velocity_rate": 0.0}}
    results = {}
    for name, extra in (("coast", {"refine": {"jump_when_uncertain": True}}), ("no refine", {"refine": {"enabled": False}})):
        t = DroTrack(DroTrackParams.from_dict({**slow_lk, **extra}, preset("angular")))
        t.init(frames[0], Box(pos[0][0], pos[0][1], 30, 30))
        results[name] = [t.update(f) for f in frames[1:]]
    r = results["coast"][3]  # frame 4, after the jump
    assert r.status is TrackStatus.UNCERTAIN and r.box is not None
    assert r.box.x == pytest.approx(pos[4][0], abs=2.0) and r.box.y == pytest.approx(60.0, abs=2.0)
    assert r.diagnostics.confidence.moved and r.diagnostics.confidence.ncc > 0.8
    assert 0 < r.confidence <= 0.5
    after = results["coast"][4]  # the track goes on from the new place
    assert after.box is not None and after.box.x == pytest.approx(pos[5][0], abs=2.0)
    # Without the refinement the flow's last point stays on the background where the target was.
    stale = results["no refine"][3]
    assert stale.box is None or stale.box.x < pos[3][0] + 5


def test_camera_motion_is_the_background_shift_not_the_target_s() -> None:
    from drotrack_annotate.tracker.flow import camera_motion

    prev = texture(200, 280, seed=8)
    cur = shift(prev, 5.0, -3.0)  # the camera's motion
    target = texture(40, 40, seed=9)
    prev[80:120, 120:160] = target
    cur[80:120, 132:172] = target  # the target moves its own way (+12, 0)
    got = camera_motion(prev, cur, (120.0, 80.0, 40.0, 40.0), FlowParams())
    assert got is not None and got == pytest.approx((5.0, -3.0), abs=0.3)
    assert camera_motion(np.zeros_like(prev), np.zeros_like(prev), (120.0, 80.0, 40.0, 40.0), FlowParams()) is None


def test_a_target_whose_colour_changes_stays_uncertain_with_its_box() -> None:
    """The flow holds (same texture), the colour histogram no longer matches (a turn, a shadow):
    reported ``uncertain`` with the right box, not ``lost`` (the paper's reading: lost)."""
    from drotrack_annotate.params import DroTrackParams, preset
    from drotrack_annotate.tracker import DroTrack
    from drotrack_annotate.types import Box, TrackStatus

    bg = cv2.cvtColor(texture(160, 240, seed=10) // 3 + 40, cv2.COLOR_GRAY2BGR)
    tex = cv2.cvtColor(texture(30, 30, seed=11), cv2.COLOR_GRAY2BGR).astype(np.float32)
    red = np.clip(tex * np.array([0.2, 0.2, 1.0]), 0, 255).astype(np.uint8)
    blue = np.clip(tex * np.array([1.0, 0.2, 0.2]), 0, 255).astype(np.uint8)
    frames = []
    for k in range(6):
        f = bg.copy()
        x = 80 + 2 * k
        f[60:90, x : x + 30] = red if k < 3 else blue
        frames.append(f)
    out = {}
    for keep in (True, False):
        t = DroTrack(DroTrackParams.from_dict({"confidence": {"keep_uncertain": keep}}, preset("angular")))
        t.init(frames[0], Box(80, 60, 30, 30))
        out[keep] = [t.update(f) for f in frames[1:]]
    kept = out[True][2]  # frame 3: blue
    assert kept.confidence < 0.05 and kept.status is TrackStatus.UNCERTAIN
    assert kept.box is not None and kept.box.x == pytest.approx(86.0, abs=2.0)
    assert out[False][2].status is TrackStatus.LOST and out[False][2].box is None


# -- the fast paths of the fifth round: the same values as the slow ones -------------------------
def test_flow_median_is_numpy_s_median_bit_for_bit() -> None:
    """flow.median replaces np.median on the per-frame few-point medians; a value that differed
    in the last bit would move boxes, so it must equal np.median exactly (dtype, ties, NaN)."""
    import warnings

    from drotrack_annotate.tracker.flow import median

    rng = np.random.default_rng(7)
    for t in range(4000):
        n = int(rng.integers(1, 30))
        dt = (np.float32, np.float64)[t % 2]
        v = rng.normal(size=(n, 2)).astype(dt) if t % 3 == 0 else (rng.integers(-3, 4, n) * 0.1).astype(dt)
        if t % 7 == 0:
            v.reshape(-1)[rng.integers(0, v.size)] = (np.nan, np.inf, -np.inf)[t % 3]
        for axis in (None, 0):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                want, got = np.median(v, axis=axis), median(v, axis=axis)
            assert np.asarray(got).dtype == np.asarray(want).dtype
            assert np.array_equal(got, want, equal_nan=True), (v, axis, want, got)


def test_row_norm_is_numpy_s_norm_bit_for_bit() -> None:
    """flow.row_norm replaces np.linalg.norm(axis=1) on the FB errors, the consistency filter's
    deviations and the camera fit's residuals: a last-bit difference would move boxes."""
    from drotrack_annotate.tracker.flow import row_norm

    rng = np.random.default_rng(11)
    for t in range(3000):
        n = int(rng.integers(0, 40))
        dt = (np.float32, np.float64)[t % 2]
        d = (rng.normal(size=(n, 2)) * 10.0 ** rng.integers(-6, 6)).astype(dt)
        if t % 5 == 0 and n:
            d.reshape(-1)[rng.integers(0, d.size)] = (np.nan, np.inf, -np.inf, 0.0, -0.0)[t // 5 % 5]
        want, got = np.linalg.norm(d, axis=1), row_norm(d)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want, equal_nan=True), (d, want, got)


def test_corrected_centre_is_the_numpy_median_of_the_estimates() -> None:
    """The relative correction's centre (the median of the points' centre estimates) comes from
    flow.median now: it must stay np.median's value to the bit, for float32 and float64 offsets."""
    from drotrack_annotate.tracker.correction import corrected_centre

    rng = np.random.default_rng(13)
    for t in range(500):
        n = int(rng.integers(1, 12))
        pts = (rng.uniform(0, 400, (n, 2))).astype(np.float32)
        offs = rng.normal(size=(n, 2)).astype((np.float32, np.float64)[t % 2])
        h = float(rng.uniform(5, 80))
        (cx, cy), diag = corrected_centre(pts, offs, h, h, True)
        want = np.median(pts + offs * h, axis=0)
        assert (cx, cy) == (float(want[0]), float(want[1])) and diag.cx == cx and diag.cy == cy


def test_split_rect_is_the_boolean_mask_split() -> None:
    """The spill and edge-spill diagnostics take the box's pixels as a slice and the ring by a
    mask with the box zeroed: the same values in the same order as the outer-AND mask they
    replaced, so the queue's means are bit for bit the same (and None where it gave none)."""
    from drotrack_annotate.tracker.extent import _split_rect

    rng = np.random.default_rng(17)
    for t in range(2000):
        h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        a = rng.normal(size=(h, w)).astype((np.float32, np.int32)[t % 2])
        if t % 3 == 0:
            a = a[:, ::2]  # a strided view, as the sampled frames are
            w = a.shape[1]
        ys, xs = np.arange(h), np.arange(w)
        y0, y1 = sorted(rng.uniform(-5, h + 5, 2))
        x0, x1 = sorted(rng.uniform(-5, w + 5, 2))
        rows, cols = (ys >= y0) & (ys < y1), (xs >= x0) & (xs < x1)
        inside = rows[:, None] & cols[None, :]
        got = _split_rect(a, rows, cols)
        if not inside.any() or inside.all():
            assert got is None
            continue
        assert got is not None
        assert np.array_equal(got[0], a[inside]) and np.array_equal(got[1], a[~inside])
        assert got[0].mean() == a[inside].mean() and got[1].mean() == a[~inside].mean()


def test_extra_points_in_the_target_s_lk_call_leave_its_results_unchanged() -> None:
    """The re-centring's background corners ride along the target's forward LK call
    (flow.track_points_with): the target's points come out exactly as alone, and the extra
    points follow the background's shift."""
    from drotrack_annotate.tracker.flow import track_points_with

    rng = np.random.default_rng(3)
    world = cv2.GaussianBlur(rng.integers(0, 255, (260, 260), np.uint8), (0, 0), 1.5)
    prev = world[20:220, 20:220].copy()
    cur = world[22:222, 19:219].copy()  # the scene moves by (+1, -2)
    target = np.array([[100.0, 100.0], [110.0, 95.0], [90.0, 108.0]], np.float32)
    extra = np.array([[30.0, 30.0], [170.0, 40.0], [40.0, 160.0], [160.0, 165.0]], np.float32)
    p = FlowParams()
    for guess in (None, (1.0, -2.0)):
        alone = track_points(prev, cur, target, p, 15, guess)
        new, good, diag, e1, est = track_points_with(prev, cur, target, extra, p, 15, guess)
        assert np.array_equal(new, alone[0]) and np.array_equal(good, alone[1]) and repr(diag) == repr(alone[2])
        assert est is not None and e1 is not None and (est.reshape(-1) == 1).all()
        np.testing.assert_allclose(e1.reshape(-1, 2) - extra, [[1.0, -2.0]] * 4, atol=0.1)


def test_dcf_features_cell_means_equal_numpy_s_reshape_mean() -> None:
    """dcf.features takes each cell's mean grey by INTER_AREA at the integer cell factor, which
    must stay numpy's reshape-mean bit for bit (the filter's responses, hence boxes, depend on it)."""
    from drotrack_annotate.tracker import dcf

    rng = np.random.default_rng(5)
    for gw, gh in ((24, 21), (12, 24), (4, 4), (17, 9)):
        img = rng.integers(0, 256, (gh * 4, gw * 4, 3), np.uint8)
        f = dcf.features(img, (gw, gh), False)
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32) * (1.0 / 255.0)
        assert np.array_equal(f[..., 9], grey.reshape(gh, 4, gw, 4).mean(axis=(1, 3)) - 0.5)
        assert f.shape == (gh, gw, 10) and f.dtype == np.float32


def test_without_the_queue_signals_every_box_and_diagnostic_but_the_spills_is_the_same(shared_data) -> None:  # noqa: ANN001
    # DroTrack.queue_signals = False (track on a folder: only boxes are written) skips the
    # spill and edge spill; nothing the tracker does reads them, so the rest is bit for bit.
    import dataclasses

    from drotrack_annotate.boxio import read_boxes
    from drotrack_annotate.tracker import DroTrack

    d = shared_data / "boat1"  # a large box: the spills' costliest case, and shown on every frame
    files = sorted((d / "img").glob("*.jpg"))
    frames = [cv2.imread(str(f)) for f in files[:60]]
    box = read_boxes(d / "boat1.txt", expected=len(files))[0]

    def run(signals: bool) -> list:
        t = DroTrack("angular")
        t.queue_signals = signals
        return [t.init(frames[0], box)] + [t.update(f) for f in frames[1:]]

    slow, fast = run(True), run(False)
    assert sum(math.isfinite(r.diagnostics.confidence.spill) for r in slow) > 50  # the slow path computes them
    for a, b in zip(slow, fast):
        assert (a.box, a.status, a.confidence) == (b.box, b.status, b.confidence)
        assert math.isnan(b.diagnostics.confidence.spill) and math.isnan(b.diagnostics.confidence.edges)
        same = lambda r: dataclasses.replace(r.diagnostics, timing=None, confidence=dataclasses.replace(r.diagnostics.confidence, spill=0.0, edges=0.0))  # noqa: E731
        assert repr(same(a)) == repr(same(b))
