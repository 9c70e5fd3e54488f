"""The correlation-filter stage (tracker/dcf.py) on images whose answer is known exactly, and
its effect inside DroTrack: a target faster than LK is followed with it on, an occluded target
gives a low PSR, and with the switch off the tracker's boxes are the paper pipeline's, bit
for bit."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.params import DCFParams, DroTrackParams, paper_only, preset
from drotrack_annotate.synth import make_small
from drotrack_annotate.tracker import DroTrack
from drotrack_annotate.tracker import dcf
from drotrack_annotate.types import Box

ON = DCFParams(enabled=True)


def texture(h: int, w: int, seed: int, blur: float) -> np.ndarray:
    """Smooth random texture, uint8 (h, w), full 0..255 range."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), blur)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def scene(side: int = 32, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A low-contrast background (BGR 360x480) and a textured, reddish target (side x side)."""
    bg = cv2.cvtColor((texture(360, 480, seed + 1, 12.0) // 4 + 90).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    tgt = np.dstack([texture(side, side, seed + 2, 1.0)] * 3)
    tgt[..., 2] = 200
    return bg, tgt


def paste(bg: np.ndarray, tgt: np.ndarray, x: int, y: int) -> np.ndarray:
    f = bg.copy()
    f[y : y + tgt.shape[0], x : x + tgt.shape[1]] = tgt
    return f


def fast_sequence(n: int, step: float, seed: int, side: int = 32) -> tuple[list[np.ndarray], list[Box]]:
    """The target jumps up to ``step`` px per axis every frame in a random direction (so LK's
    motion prior cannot predict it); ground truth exact by construction."""
    rng = np.random.default_rng(seed)
    bg, tgt = scene(side, seed)
    x, y = 200.0, 160.0
    frames, boxes = [], []
    for _ in range(n):
        xi, yi = int(round(x)), int(round(y))
        frames.append(paste(bg, tgt, xi, yi))
        boxes.append(Box(xi, yi, side, side))
        dx, dy = rng.uniform(-step, step, 2)
        x = float(np.clip(x + dx, 20, 480 - side - 20))
        y = float(np.clip(y + dy, 20, 360 - side - 20))
    return frames, boxes


def track(params: DroTrackParams, frames: list[np.ndarray], box: Box):  # type: ignore[no-untyped-def]
    t = DroTrack(params)
    return [t.init(frames[0], box)] + [t.update(f) for f in frames[1:]]


def overlaps(results, gt: list[Box]) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.nan_to_num(iou(boxes_to_array([r.box for r in results]), boxes_to_array(gt)))


# -- the filter alone ----------------------------------------------------------------------------
@pytest.mark.parametrize("shift", [(0, 0), (7, -5), (-15, 11), (18, 3)])
def test_detect_finds_the_shifted_target(shift: tuple[int, int]) -> None:
    bg, tgt = scene()
    m = dcf.init_model(paste(bg, tgt, 200, 160), (216.0, 176.0), (32.0, 32.0), ON)
    d = dcf.detect(m, paste(bg, tgt, 200 + shift[0], 160 + shift[1]), (216.0, 176.0), (32.0, 32.0), ON)
    assert abs(d.centre[0] - (216 + shift[0])) <= 1.5 and abs(d.centre[1] - (176 + shift[1])) <= 1.5, d
    assert d.psr > 10.0, d


def test_psr_is_low_when_the_target_is_hidden() -> None:
    bg, tgt = scene()
    m = dcf.init_model(paste(bg, tgt, 200, 160), (216.0, 176.0), (32.0, 32.0), ON)
    seen = dcf.detect(m, paste(bg, tgt, 204, 158), (216.0, 176.0), (32.0, 32.0), ON)
    hidden = dcf.detect(m, bg, (216.0, 176.0), (32.0, 32.0), ON)  # the target is gone
    grey = paste(bg, np.full_like(tgt, 120), 204, 158)  # something flat in front of it
    covered = dcf.detect(m, grey, (216.0, 176.0), (32.0, 32.0), ON)
    assert seen.psr > 2.5 * max(hidden.psr, covered.psr), (seen.psr, hidden.psr, covered.psr)
    # The response's peak says the same: about 1 on the target, a fraction on anything else.
    assert seen.peak > 3 * max(hidden.peak, covered.peak), (seen.peak, hidden.peak, covered.peak)


def test_learning_moves_the_filter_toward_the_new_appearance() -> None:
    bg, tgt = scene()
    _, other = scene(seed=7)  # another texture: the target's appearance after a turn
    m = dcf.init_model(paste(bg, tgt, 200, 160), (216.0, 176.0), (32.0, 32.0), ON)
    before = dcf.detect(m, paste(bg, other, 200, 160), (216.0, 176.0), (32.0, 32.0), ON)
    fast = dataclasses.replace(ON, learning_rate=0.3)
    for _ in range(5):
        m = dcf.learn(m, paste(bg, other, 200, 160), (216.0, 176.0), (32.0, 32.0), fast)
    after = dcf.detect(m, paste(bg, other, 200, 160), (216.0, 176.0), (32.0, 32.0), fast)
    assert after.psr > before.psr + 5, (before.psr, after.psr)


def test_learning_at_the_peak_from_the_spectrum_matches_sampling_again() -> None:
    """learn_at_peak shifts the searched window's spectrum to the peak instead of sampling
    the frame there: the filter it learns finds the target where the sampled one does."""
    bg, tgt = scene()
    m = dcf.init_model(paste(bg, tgt, 200, 160), (216.0, 176.0), (32.0, 32.0), ON)
    moved = paste(bg, tgt, 206, 157)
    det = dcf.detect(m, moved, (216.0, 176.0), (32.0, 32.0), ON)
    fast = dataclasses.replace(ON, learning_rate=0.5)
    a = dcf.learn_at_peak(m, det, fast)
    b = dcf.learn(m, moved, det.centre, (32.0, 32.0), fast)
    nxt = paste(bg, tgt, 211, 161)
    da = dcf.detect(a, nxt, det.centre, (32.0, 32.0), ON)
    db = dcf.detect(b, nxt, det.centre, (32.0, 32.0), ON)
    assert abs(da.centre[0] - 227) <= 1.5 and abs(da.centre[1] - 177) <= 1.5, da
    assert np.hypot(da.centre[0] - db.centre[0], da.centre[1] - db.centre[1]) <= 1.0
    assert da.psr == pytest.approx(db.psr, rel=0.25)


def test_window_outside_the_frame_repeats_the_border() -> None:
    img = np.zeros((40, 50, 3), np.uint8)
    img[:, :, 1] = np.arange(50, dtype=np.uint8)[None, :]
    p = dcf.patch(img, (0.0, 20.0), (20.0, 20.0), (20, 20))
    assert p.shape == (20, 20, 3)
    assert (p[:, :10, 1] == 0).all() and p[0, 19, 1] == 9  # left half: column 0 repeated
    far = dcf.patch(img, (500.0, 500.0), (20.0, 20.0), (8, 8))  # nowhere near: the corner pixel
    assert far.shape == (8, 8, 3) and (far[..., 1] == 49).all()


def test_small_targets_get_the_minimum_window() -> None:
    (gw, gh), (px, py) = dcf.geometry((8.0, 9.0), ON)
    assert px * 8 >= ON.min_window and py * 9 >= ON.min_window
    assert max(gw, gh) * ON.cell == pytest.approx(ON.model_side, abs=ON.cell)
    (_, _), (px, _) = dcf.geometry((200.0, 100.0), ON)
    assert px == pytest.approx(ON.padding)


# -- inside DroTrack -----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_a_target_faster_than_lk_is_followed_with_the_filter_on(seed: int) -> None:
    frames, gt = fast_sequence(40, 18.0, seed)
    base = preset("angular")
    off = DroTrackParams.from_dict({"dcf": {"enabled": False}}, base)
    on = DroTrackParams.from_dict({"dcf": {"enabled": True, "override_psr": 8.0}}, base)
    ov_off = overlaps(track(off, frames, gt[0]), gt)
    res_on = track(on, frames, gt[0])
    ov_on = overlaps(res_on, gt)
    assert (ov_off < 0.5).any(), "the sequence no longer defeats LK: the test proves nothing"
    assert (ov_on >= 0.5).all(), np.flatnonzero(ov_on < 0.5)
    assert all(np.isfinite(r.diagnostics.confidence.psr) for r in res_on[1:])


def test_an_occluded_target_lowers_the_psr_in_the_tracker() -> None:
    bg, tgt = scene()
    frames = [paste(bg, tgt, 200 + 2 * i, 160) for i in range(12)]
    flat = np.full_like(tgt, 120)
    frames += [paste(bg, flat, 200 + 2 * i, 160) for i in range(12, 15)]  # hidden behind a flat panel
    on = DroTrackParams.from_dict({"dcf": {"enabled": True}}, preset("angular"))
    res = track(on, frames, Box(200, 160, 32, 32))
    seen = [r.diagnostics.confidence.psr for r in res[1:12]]
    hidden = [r.diagnostics.confidence.psr for r in res[12:]]
    assert min(seen) > 10.0, seen
    assert max(hidden) < min(seen) / 2, (seen, hidden)


def test_the_psr_lowers_the_confidence_of_a_half_hidden_target() -> None:
    """Half the target behind a flat panel: the box is kept, the filter's PSR falls and so
    does the confidence."""
    bg, tgt = scene()
    frames = [paste(bg, tgt, 200 + 2 * i, 160) for i in range(12)]
    half = tgt.copy()
    half[:, 16:] = 120
    frames += [paste(bg, half, 224 + 2 * i, 160) for i in range(3)]
    b = track(preset("angular"), frames, Box(200, 160, 32, 32))
    assert all(r.box is not None for r in b)
    psr_seen = min(r.diagnostics.confidence.psr for r in b[1:12])
    psr_half = max(r.diagnostics.confidence.psr for r in b[12:])
    assert psr_half < psr_seen, (psr_seen, psr_half)
    assert max(r.confidence for r in b[12:]) < min(r.confidence for r in b[1:12])


def _boxes(params: DroTrackParams, seq) -> list[tuple[float, ...] | None]:  # type: ignore[no-untyped-def]
    t = DroTrack(params)
    out = [t.init(seq.frame(0), seq.boxes[0]).box]
    out += [t.update(seq.frame(i)).box for i in range(1, len(seq))]
    return [None if b is None else b.as_tuple() for b in out]


def test_switch_off_gives_the_paper_boxes_bit_for_bit() -> None:
    """With ``dcf.enabled`` off nothing of the stage runs: the filter's other settings do not
    change a single box; the paper presets have it off."""
    seq = make_small(40)
    for name in ("paper-angular", "angular"):
        base = DroTrackParams.from_dict({"dcf": {"enabled": False}}, preset(name))
        tweaked = DroTrackParams.from_dict(
            {"dcf": {"enabled": False, "override_psr": 3.0, "take_psr": 0.0, "recover_psr": 1.0, "confidence_weight": 1.0, "padding": 4.0}}, base
        )
        assert _boxes(base, seq) == _boxes(tweaked, seq), name
    for name in ("paper-angular", "paper-fcm", "paper-full"):
        assert preset(name).dcf.enabled is False
    assert paper_only(DroTrackParams.from_dict({"dcf": {"enabled": True}})).dcf.enabled is False


def test_switch_on_changes_the_boxes_where_it_acts() -> None:
    frames, gt = fast_sequence(40, 18.0, 0)
    base = preset("angular")
    a = [r.box for r in track(DroTrackParams.from_dict({"dcf": {"enabled": False}}, base), frames, gt[0])]
    b = [r.box for r in track(DroTrackParams.from_dict({"dcf": {"enabled": True, "override_psr": 8.0}}, base), frames, gt[0])]
    assert a != b


@pytest.mark.parametrize(
    "field,value",
    [("padding", 0.5), ("min_window", 0.0), ("cell", 0), ("model_side", 8), ("lam", 0.0), ("learning_rate", 1.5),
     ("take_psr", -1.0), ("psr_high", 1.0), ("scales", 2), ("enabled", "yes"), ("blend", 2.0),
     ("blend_points", -1), ("blend_points", 1.5)],
)
def test_bad_dcf_parameters_are_refused_by_name(field: str, value: object) -> None:
    with pytest.raises(InputError, match=f"dcf.{field}"):
        DroTrackParams.from_dict({"dcf": {field: value}})


def test_the_filter_as_one_more_point_steadies_a_blurred_small_target(shared_data) -> None:  # type: ignore[no-untyped-def]
    """``dcf.blend_points`` (off in ``angular``: the plain six's corrections unchanged, but
    Gull2's OPE lower; FAILURES.md ninth round, stress2): wakeboard10 under the stress round's blur (the
    opening stretch from frame 0, 9-21 px here), the 8x8 rider with one LK point on
    the smear. LK's point slides 1-4 px a frame along the smear where the filter stays within
    ~1 px, so with the filter counted as a second point the simulated reviewer corrects fewer
    of the first 30 frames (6 -> 3 on this code)."""
    from drotrack_annotate.boxio import read_boxes
    from drotrack_annotate.effort import simulate_corrections
    from drotrack_annotate.stress import blur_plan, motion_blur

    d = shared_data / "wakeboard10"
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / "wakeboard10.txt", expected=len(files))
    n = 30
    first = cv2.imread(str(files[0]))
    plan = blur_plan(len(files), first.shape[1], 0)  # the whole clip's plan: bench_stress's frames
    frames = [motion_blur(cv2.imread(str(f)), plan[i]) for i, f in enumerate(files[:n])]
    assert all(plan[i].length > 8 for i in range(n)), "the opening stretch is no longer blurred"

    def corrections(blend_points: int) -> int:
        t = DroTrack(DroTrackParams.from_dict({"dcf": {"blend_points": blend_points}}, preset("angular")))
        return simulate_corrections("x", t.init, lambda f: t.update(f).box, enumerate(frames), gt[:n]).corrections

    off, on = corrections(0), corrections(1)
    assert off >= 4, f"the blur no longer costs the default corrections ({off}): the test proves nothing"
    assert on <= off - 2, (off, on)
