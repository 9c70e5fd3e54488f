"""The queue's pure parts, signal by signal: each names itself, starts past its threshold, and
scores more the stronger it is; ``rank`` orders worst first. (End to end on a tracked
session: test_queue.py.) Thresholds are read from the module, so retuning them keeps these
tests valid; what they pin is the contract, not the weights.
"""

from __future__ import annotations

import math

import pytest

from drotrack_annotate import review_queue as rq
from drotrack_annotate.review_queue import QueueItem, box_iou, find_fb_error, rank, score_frames
from drotrack_annotate.types import Box, BoxSource, FrameLabel, TrackStatus

#: Larger than ``SMALL_SIDE``: the small-target signal stays out of the other signals' tests.
B = Box(100, 100, 40, 40)


def _prop(f: int, box: Box | None = B, conf: float | None = 0.99, status: TrackStatus = TrackStatus.TRACKING) -> FrameLabel:
    return FrameLabel(f, box, source=BoxSource.PROPOSAL, confidence=conf, status=status)


def _key(f: int, box: Box = B) -> FrameLabel:
    return FrameLabel(f, box, source=BoxSource.CORRECTED)


def _by_frame(labels: list[FrameLabel], extras: dict | None = None) -> dict[int, QueueItem]:
    """Each frame's own signals (the failure-start pass is tested on its own)."""
    return {it.frame: it for it in rq.signal_scores(labels, extras, track_id=7)}


# -- box_iou ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("a", "b", "expect"), [
    (Box(0, 0, 10, 10), Box(0, 0, 10, 10), 1.0),
    (Box(0, 0, 10, 10), Box(5, 0, 10, 10), 50 / 150),
    (Box(0, 0, 10, 10), Box(0, 5, 10, 10), 50 / 150),
    (Box(0, 0, 10, 10), Box(2, 3, 4, 5), 20 / 100),  # inside
    (Box(2, 3, 4, 5), Box(0, 0, 10, 10), 20 / 100),
    (Box(0, 0, 10, 10), Box(3, 4, 10, 20), (7 * 6) / (100 + 200 - 42)),
    (Box(0, 0, 10, 10), Box(10, 0, 10, 10), 0.0),  # touching edges
    (Box(0, 0, 10, 10), Box(0, 10, 10, 10), 0.0),
    (Box(0, 0, 10, 10), Box(20, 20, 5, 5), 0.0),
    (Box(0, 0, 10, 10), Box(5, 30, 10, 10), 0.0),  # overlapping in x only
    (Box(0, 0, 10, 10), Box(30, 5, 10, 10), 0.0),  # in y only
])
def test_box_iou_by_hand(a: Box, b: Box, expect: float) -> None:
    assert box_iou(a, b) == pytest.approx(expect, abs=1e-12)


def test_box_iou_of_degenerate_boxes_is_zero() -> None:
    assert box_iou(Box(0, 0, 0, 10), Box(0, 0, 0, 10)) == 0.0
    assert box_iou(Box(0, 0, 10, 10), Box(5, 5, 0, 0)) == 0.0


# -- find_fb_error ------------------------------------------------------------------------------
@pytest.mark.parametrize(("diag", "expect"), [
    (None, None), ({}, None), ({"flow": {"fb_error": 2.5}}, 2.5), ({"fb_error": 3}, 3.0),
    ({"flow": {"fb_error": float("nan")}}, None), ({"flow": {"fb_error": float("inf")}}, None),
    ({"flow": {"fb_error": "2"}}, None), ({"flow": {}}, None), ({"flow": 5, "fb_error": 1.5}, 1.5),
])
def test_find_fb_error(diag, expect) -> None:  # type: ignore[no-untyped-def]
    assert find_fb_error(diag) == expect


# -- signals --------------------------------------------------------------------------------------
def test_keyframes_and_unlabelled_frames_are_never_scored() -> None:
    labs = [_key(0), FrameLabel(1, None, source=BoxSource.NONE), _prop(2, conf=0.1), _key(3), _prop(4, conf=0.2)]
    by = _by_frame(labs)
    assert set(by) == {2, 4} and all(it.track_id == 7 for it in by.values())


def test_lost_and_uncertain_add_to_low_confidence() -> None:
    labs = [_key(0), _prop(1, conf=None, status=TrackStatus.LOST), _prop(2, conf=None, status=TrackStatus.UNCERTAIN),
            _prop(3, conf=0.3, status=TrackStatus.LOST), _prop(4, conf=0.3)]
    by = _by_frame(labs)
    assert by[1].reasons == ("tracker lost the target",) and by[2].reasons == ("tracker uncertain",)
    assert by[1].score > by[2].score > 0
    assert by[3].reasons == ("tracker lost the target", "low confidence 0.30")
    assert by[3].score == pytest.approx(by[1].score + by[4].score)  # signals add up


def test_confidence_scores_its_doubt_and_names_it_below_the_threshold() -> None:
    low, edge, high = rq.LOW_CONFIDENCE - 0.01, rq.LOW_CONFIDENCE, 0.9
    by = _by_frame([_key(0), _prop(1, conf=low), _prop(2, conf=edge), _prop(3, conf=high), _prop(4, conf=1.0)])
    assert by[1].reasons == (f"low confidence {low:.2f}",)
    assert by[2].reasons == (f"confidence {edge:.2f}",)  # not "low" at the threshold itself
    assert by[1].score > by[2].score > by[3].score > 0
    assert by[3].score == pytest.approx(1 - high) and 4 not in by  # full confidence: nothing to say


def test_forward_backward_error_past_its_threshold_grows_then_saturates() -> None:
    t = rq.FB_ERROR_PX
    labs = [_key(0)] + [_prop(f) for f in range(1, 6)]
    extras = {1: {"fb_error": t}, 2: {"fb_error": t * 1.5}, 3: {"fb_error": t * 3}, 4: {"fb_error": t * 50}, 5: {"fb_error": t * 80}}
    by = _by_frame(labs, extras)
    assert not any("forward-backward" in r for r in by[1].reasons), "at the threshold: no signal"
    assert f"forward-backward error {t * 1.5:.1f} px" in by[2].reasons
    assert by[1].score < by[2].score < by[3].score < by[4].score
    assert by[4].score == by[5].score, "saturates: one bad frame cannot drown the queue"


def test_disagreeing_passes_weighed_by_the_distance_to_the_anchors() -> None:
    labs = [_key(0)] + [_prop(f) for f in range(1, 6)]
    extras = {1: {"fb_iou": 0.5}, 2: {"fb_iou": 0.4}, 3: {"fb_iou": 0.1}, 4: {"fb_iou": 0.1, "fb_amb": 0.05},
              5: {"fb_iou": 0.1, "fb_amb": 0.5}}
    by = _by_frame(labs, extras)
    assert not any("disagree" in r for r in by[1].reasons), "IoU 0.5 is agreement"
    assert any("passes disagree (IoU 0.40)" in r for r in by[2].reasons)
    assert by[3].score > by[5].score > by[4].score  # next to an anchor its own pass is right
    assert not any("disagree" in r for r in by[4].reasons), "a weak signal is not named"
    base = _by_frame([_key(0), _prop(1)])[1].score
    assert by[3].score == pytest.approx(base + 0.9) and by[5].score == pytest.approx(base + 0.45)


def test_imported_box_a_confident_tracker_disagrees_with() -> None:
    imp = [FrameLabel(0, B, source=BoxSource.IMPORTED), FrameLabel(1, B, source=BoxSource.IMPORTED),
           FrameLabel(2, B, source=BoxSource.IMPORTED), FrameLabel(3, B, source=BoxSource.IMPORTED)]
    extras = {0: {"prop_iou": 0.5, "prop_conf": 0.9}, 1: {"prop_iou": 0.2, "prop_conf": 0.9},
              2: {"prop_iou": 0.2, "prop_conf": 0.3}, 3: {"prop_iou": 0.0}}
    by = _by_frame(imp, extras)
    assert 0 not in by, "IoU 0.5 with the tracker: agreement"
    assert by[1].reasons[0] == "imported box disagrees with the tracker (IoU 0.20, tracker confidence 0.90)"
    assert by[1].score > by[3].score > by[2].score > 0  # missing confidence counts as 0.5
    # The same figures on a proposal are not an imported box's disagreement.
    assert 1 not in _by_frame([_key(0), _prop(1, conf=1.0)], {1: {"prop_iou": 0.0, "prop_conf": 1.0}})


def test_scale_and_centre_jumps_blame_the_outlier_only() -> None:
    big = Box(B.x, B.y, B.w * 1.6, B.h * 1.6)
    moved = Box(B.x + 30, B.y, B.w, B.h)
    labs = [_key(0), _prop(1), _prop(2, big), _prop(3), _prop(4, moved), _prop(5), _prop(6)]
    by = _by_frame(labs)
    assert any(r.startswith("scale jump x1.60") for r in by[2].reasons)
    assert any(r.startswith("centre jump") for r in by[4].reasons)
    assert not any("jump" in r for r in by[3].reasons + by[5].reasons), "jumping back is not a jump"
    assert by[2].score > by[1].score and by[4].score > by[6].score


#: A keyframe far away two frames before: the frame under test is never "back where it was".
FAR = Box(400, 400, 20, 20)


@pytest.mark.parametrize("factor", [1.0, 1.1, 0.9])
def test_a_small_scale_change_is_no_jump(factor: float) -> None:
    labs = [_key(0, FAR), _prop(1), _prop(2, Box(B.x, B.y, B.w * factor, B.h * factor))]
    assert not any("jump" in r for r in _by_frame(labs)[2].reasons)


def test_scale_jump_threshold_and_growth() -> None:
    s = math.sqrt(math.exp(rq.SCALE_JUMP))  # side ratio at the threshold
    sides = [s * 0.99, s * 1.05, 1.6, 2.5, 4.0, 9.0]
    scores = []
    for k in sides:
        labs = [_key(0, FAR), _prop(1), _prop(2, Box(B.x, B.y, B.w * k, B.h * k))]
        it = _by_frame(labs)[2]
        scores.append(it.score)
        assert any("scale jump" in r for r in it.reasons) == (k > s)
    assert scores[0] < scores[1] < scores[2] < scores[3] and scores[3] <= scores[4] == scores[5]
    shrink = _by_frame([_key(0, FAR), _prop(1), _prop(2, Box(B.x, B.y, B.w / 1.6, B.h / 1.6))])[2]
    assert shrink.score == pytest.approx(scores[2]), "shrinking counts like growing"


def test_centre_jump_threshold_in_box_diagonals() -> None:
    diag = math.hypot(B.w, B.h)
    for d, jump in ((rq.CENTRE_JUMP * 0.95, False), (rq.CENTRE_JUMP * 1.05, True)):
        labs = [_key(0), _prop(1), _prop(2, Box(B.x + d * diag, B.y, B.w, B.h))]
        assert any("centre jump" in r for r in _by_frame(labs)[2].reasons) == jump
    ds = [0.5, 0.8, 1.2, 3.0]
    scores = [_by_frame([_key(0), _prop(1), _prop(2, Box(B.x, B.y + d * diag, B.w, B.h))])[2].score for d in ds]
    assert scores[0] < scores[1] < scores[2] == scores[3], "grows, then saturates"
    up = _by_frame([_key(0), _prop(1), _prop(2, Box(B.x, B.y - 0.8 * diag, B.w, B.h))])[2]
    assert up.score == pytest.approx(scores[1]) and any("centre jump 0.80" in r for r in up.reasons)


def test_disagreement_with_interpolation_between_keyframes() -> None:
    a, b = Box(0, 100, 20, 20), Box(100, 100, 20, 20)
    labs = [_key(0, a)] + [_prop(f, Box(5 * f, 100, 20, 20)) for f in range(1, 20)] + [_key(20, b)]
    labs[10] = _prop(10, Box(50, 135, 20, 20))  # off the line between the keyframes
    labs[11] = _prop(11, Box(55, 100, 20, 20))
    by = _by_frame(labs)
    assert any(r.startswith("disagrees with interpolation between keyframes 0 and 20") for r in by[10].reasons)
    assert not any("interpolation" in r for r in by[5].reasons + by[15].reasons), "on the line"
    assert by[10].score > by[5].score
    # After the last keyframe there is nothing to interpolate: no such signal.
    tail = labs[:21] + [_prop(21, Box(500, 0, 20, 20)), _prop(22, Box(500, 0, 20, 20))]
    assert not any("interpolation" in r for r in _by_frame(tail)[22].reasons)


def test_interpolation_counts_less_over_longer_gaps_and_not_beyond_the_limit() -> None:
    def score_mid(gap: int) -> float:
        a, b = Box(0, 100, 20, 20), Box(gap, 100, 20, 20)
        labs = [_key(0, a)] + [_prop(f, Box(f, 100, 20, 20)) for f in range(1, gap)] + [_key(gap, b)]
        mid = gap // 2
        labs[mid] = _prop(mid, Box(mid, 160, 20, 20))
        return _by_frame(labs)[mid].score

    assert score_mid(10) > score_mid(50) > score_mid(rq.INTERP_MAX_GAP) == score_mid(rq.INTERP_MAX_GAP + 20)


# -- rank -----------------------------------------------------------------------------------------
def test_rank_worst_first_ties_by_track_then_frame_and_cuts() -> None:
    items = [QueueItem(5, 0.5, ()), QueueItem(2, 0.9, ()), QueueItem(9, 0.5, (), 1), QueueItem(1, 0.5, ()),
             QueueItem(3, rq.MIN_SCORE, ()), QueueItem(4, rq.MIN_SCORE - 0.01, ())]
    assert [(it.frame, it.track_id) for it in rank(items, n=None)] == [(2, 0), (1, 0), (5, 0), (9, 1), (3, 0)]
    assert [it.frame for it in rank(items, n=2)] == [2, 1]
    assert rank(items, n=0) == [] and rank(items, n=-3) == []
    assert len(rank(items)) == 5 and len(rank([QueueItem(i, 1.0, ()) for i in range(30)])) == 20
    assert [it.frame for it in rank(items, n=None, min_score=0.6)] == [2]


# -- edges found by mutation testing (benchmarks/MUTATION.md) --------------------------------
def test_box_iou_of_slivers_and_tiny_boxes() -> None:
    assert box_iou(Box(0, 0, 10, 10), Box(9.5, 0, 10, 10)) == pytest.approx(5 / 195)  # 0.5 px overlap
    assert box_iou(Box(0, 0, 10, 10), Box(0, 9.5, 10, 10)) == pytest.approx(5 / 195)
    assert box_iou(Box(3, 3, 0.5, 0.5), Box(3, 3, 0.5, 0.5)) == 1.0  # union 0.25 px²


@pytest.mark.parametrize("axis", ["y", "w", "h"])
def test_interpolation_follows_every_coordinate(axis: str) -> None:
    """The interpolated box moves in y and grows in w, h as well as moving in x."""
    def box(t: float) -> Box:
        d = {"y": (0, 80 * t, 0, 0), "w": (0, 0, 60 * t, 0), "h": (0, 0, 0, 60 * t)}[axis]
        return Box(100 + d[0], 100 + d[1], 20 + d[2], 20 + d[3])

    labs = [_key(0, box(0))] + [_prop(f, box(f / 20)) for f in range(1, 20)] + [_key(20, box(1))]
    by = _by_frame(labs)
    assert not any("interpolation" in r for f in range(1, 20) for r in by.get(f, QueueItem(f, 0, ())).reasons)
    labs[10] = _prop(10, box(0))  # stayed at the first keyframe's box: off the line
    assert any("interpolation" in r for r in _by_frame(labs)[10].reasons)


def test_frames_before_the_first_keyframe_are_not_interpolated() -> None:
    labs = [_prop(0, Box(300, 300, 20, 20)), _prop(1, Box(300, 300, 20, 20)), _key(2, Box(0, 0, 20, 20)),
            _prop(3, Box(10, 0, 20, 20)), _key(4, Box(20, 0, 20, 20))]
    assert not any("interpolation" in r for r in _by_frame(labs)[0].reasons)


def test_unlabelled_frames_are_not_scored_whatever_the_extras() -> None:
    labs = [_key(0), FrameLabel(1, None, source=BoxSource.NONE), _prop(2)]
    assert 1 not in _by_frame(labs, {1: {"fb_error": 50.0, "fb_iou": 0.0}})


def test_queue_items_are_frozen_and_default_to_track_0() -> None:
    import dataclasses

    it = score_frames([_key(0), _prop(1, conf=0.2)])[0]
    assert it.track_id == 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        it.score = 0.0  # type: ignore[misc]


def _interp_case(a_frame: int, b_frame: int, off: Box | None, at: int) -> QueueItem | None:
    """Keyframes at a_frame (x=100) and b_frame (x=300); proposals on the line, ``off`` at ``at``."""
    def on_line(f: int) -> Box:
        return Box(100 + 200 * (f - a_frame) / (b_frame - a_frame), 50, 20, 20)

    labs = [_prop(f, on_line(a_frame)) for f in range(a_frame)] + [_key(a_frame, on_line(a_frame))]
    labs += [_prop(f, on_line(f)) for f in range(a_frame + 1, b_frame)] + [_key(b_frame, on_line(b_frame))]
    if off is not None:
        labs[at] = _prop(at, off)
    return _by_frame(labs).get(at)


def test_interpolation_between_keyframes_not_at_frame_0() -> None:
    # Keyframes 10 (x=100) and 30 (x=300): frame 20 belongs at x=200.
    on = _interp_case(10, 30, Box(200, 50, 20, 20), 20)
    assert on is None or not any("interpolation" in r for r in on.reasons)
    off = _interp_case(10, 30, Box(200, 80, 20, 20), 20)
    assert any("between keyframes 10 and 30" in r for r in off.reasons)


def test_interpolation_at_exactly_half_overlap_or_the_longest_gap_says_nothing() -> None:
    # IoU exactly 0.5 with the interpolated box (its top half): agreement.
    half = _interp_case(10, 30, Box(200, 50, 20, 10), 20)
    assert half is None or not any("interpolation" in r for r in half.reasons)
    g = rq.INTERP_MAX_GAP
    far = _interp_case(0, g, Box(500, 500, 20, 20), g // 2)
    assert not any("interpolation" in r for r in far.reasons), "a gap of INTERP_MAX_GAP is too long"
    near = _interp_case(0, g - 1, Box(500, 500, 20, 20), g // 2)
    assert any("interpolation" in r for r in near.reasons)
    late = _interp_case(10, 10 + g - 1, Box(500, 500, 20, 20), 10 + g // 2)  # the gap, not the frame numbers
    assert any("interpolation" in r for r in late.reasons)


def test_interpolation_scores_more_the_less_it_overlaps() -> None:
    def score(dy: float, a: int = 10, b: int = 30) -> float:
        # Proposals on the line between keyframes a and b (2 px a frame: no jumps), except
        # the five frames around the middle, all off it by dy: the middle one has no jump
        # either, only the interpolation's disagreement.
        mid = (a + b) // 2

        def box(f: int) -> Box:
            return Box(100 + 2 * (f - a), 50 + (dy if abs(f - mid) <= 2 else 0), 20, 20)

        labs = [_prop(f, box(f)) for f in range(a)] + [_key(a, box(a))]
        labs += [_prop(f, box(f)) for f in range(a + 1, b)] + [_key(b, box(b))]
        it = _by_frame(labs)[mid]
        assert not any("jump" in r for r in it.reasons), it
        return it.score

    scores = [score(dy) for dy in (12, 16, 40)]
    assert scores[0] < scores[1] < scores[2]
    # ... and less over a longer gap between the keyframes (the prior weakens).
    assert score(40, 10, 30) > score(40, 10, 70) == score(40, 50, 110), "the gap counts, not the frame numbers"


def test_imported_disagreement_scores_more_the_less_it_overlaps() -> None:
    imp = [FrameLabel(f, B, source=BoxSource.IMPORTED) for f in range(3)]
    by = _by_frame(imp, {0: {"prop_iou": 0.4, "prop_conf": 0.8}, 1: {"prop_iou": 0.1, "prop_conf": 0.8},
                         2: {"prop_iou": 0.1, "prop_conf": 0.4}})
    assert by[1].score > by[0].score and by[1].score > by[2].score


def test_the_first_frames_never_compare_with_the_last() -> None:
    """Frame 0 has no previous frame and frame 1 no frame before that (no wrap-around)."""
    far = Box(400, 300, 20, 20)
    labs = [_prop(0, B), _prop(1, B), _prop(2, B), _prop(3, far)]
    assert not any("jump" in r for r in _by_frame(labs)[0].reasons)
    labs = [_key(0, B), _prop(1, far), _prop(2, far), _prop(3, far)]
    assert any("centre jump" in r for r in _by_frame(labs)[1].reasons), "not taken for a jump back"


def test_tiny_and_empty_boxes() -> None:
    one = Box(100, 100, 1, 1)
    labs = [_key(0, FAR), _prop(1, one), _prop(2, Box(100, 100, 3, 3))]
    assert any("scale jump" in r for r in _by_frame(labs)[2].reasons), "a 1 px target's growth is a jump"
    labs = [_key(0, FAR), _prop(1, Box(100, 100, 0, 0)), _prop(2, B), _prop(3, Box(100, 100, 20, 0))]
    by = _by_frame(labs)  # empty boxes: no jump can be measured, and nothing crashes
    assert not any("jump" in r for r in by[2].reasons + by[3].reasons)


def test_an_area_change_of_exactly_the_threshold_is_no_jump() -> None:
    k = round(math.exp(rq.SCALE_JUMP), 9)  # the area ratio at the threshold (1.25), exact
    labs = [_key(0, FAR), _prop(1), _prop(2, Box(B.x, B.y, B.w * k, B.h))]
    assert math.log(B.w * k * B.h / B.area) == rq.SCALE_JUMP
    assert not any("scale jump" in r for r in _by_frame(labs)[2].reasons)


def test_a_weak_disagreement_of_the_passes_at_the_naming_threshold_is_not_named() -> None:
    # (1 - 0.4) * 0.25 is exactly 0.15 in floating point: scored, not named.
    it = _by_frame([_key(0), _prop(1)], {1: {"fb_iou": 0.4, "fb_amb": 0.25}})[1]
    assert not any("disagree" in r for r in it.reasons)
    assert it.score == pytest.approx(_by_frame([_key(0), _prop(1)])[1].score + 0.15)


def test_a_return_on_frame_2_after_an_outlier_on_frame_1_is_not_blamed() -> None:
    labs = [_key(0, B), _prop(1, Box(300, 300, 20, 20)), _prop(2, B), _prop(3, B)]
    by = _by_frame(labs)
    assert any("centre jump" in r for r in by[1].reasons)
    assert not any("jump" in r for r in by[2].reasons)


def test_a_box_shrinking_to_one_pixel_is_a_jump() -> None:
    labs = [_key(0, FAR), _prop(1, Box(100, 100, 3, 3)), _prop(2, Box(101, 101, 1, 1))]
    assert any("scale jump" in r for r in _by_frame(labs)[2].reasons)


def test_small_targets_appearance_and_a_second_tracker_each_add_their_doubt() -> None:
    tiny = Box(100, 100, rq.SMALL_SIDE / 4, rq.SMALL_SIDE / 4)
    small = _by_frame([_key(0, tiny), _prop(1, tiny, conf=1.0)])[1]
    assert small.score == pytest.approx(rq.SMALL_WEIGHT * 0.75) and small.reasons == ("small target (6 px)",)
    labs = [_key(0), _prop(1, conf=1.0), _prop(2, conf=1.0), _prop(3, conf=1.0), _prop(4, conf=1.0),
            _prop(5, conf=1.0)]
    extras = {3: {"hist": 0.2}, 4: {"peer_iou": 0.1}, 5: {"peer_only": 1.0}}
    by = _by_frame(labs, extras)
    assert 1 not in by and 2 not in by, "a confident, large, unquestioned box: nothing to say"
    assert by[3].score == pytest.approx(rq.APPEARANCE_WEIGHT * 0.8)
    assert by[3].reasons == ("box looks unlike the target (appearance 0.20)",)
    assert by[4].score == pytest.approx(rq.PEER_WEIGHT * (1 - 0.1 / rq.PEER_IOU)) and by[4].reasons == ("NanoTrack disagrees (IoU 0.10)",)
    assert by[5].reasons == ("only NanoTrack sees the target (DroTrack lost it)",)


def test_a_run_of_suspicious_frames_is_led_by_its_first_frame() -> None:
    labs = [_key(0), _prop(1)] + [_prop(f, conf=None, status=TrackStatus.LOST) for f in range(2, 6)] + [_prop(6)]
    raw = _by_frame(labs)
    led = {it.frame: it for it in score_frames(labs, None, track_id=7)}
    assert led[2].reasons[0] == "failure starts: 4 lost frames 2-5"
    assert led[2].score == pytest.approx(max(raw[f].score for f in range(2, 6)) + 0.01)
    assert [it.frame for it in rank(list(led.values()), None)][0] == 2, "the start leads the queue"
    assert all(led[f] == raw[f] for f in (3, 4, 5)), "only the first frame is raised"


# -- the box's expected px error (px_error: the hybrid's) ----------------------------------------
@pytest.mark.parametrize(("w", "h", "px", "expect"), [
    (10, 10, 0, 1.0),
    (10, 10, 1, 81 / 119),  # (9 x 9) / (200 - 81)
    (8, 6, 2, 24 / 72),  # (6 x 4) / (96 - 24)
    (150, 150, 1.5, 148.5 ** 2 / (2 * 150 ** 2 - 148.5 ** 2)),
    (4, 4, 5, 0.0),  # moved past itself
    (0, 10, 1, 0.0),  # empty
])
def test_shifted_iou_by_hand(w: float, h: float, px: float, expect: float) -> None:
    assert rq.shifted_iou(w, h, px) == pytest.approx(expect, abs=1e-12)


def test_the_same_px_error_costs_a_small_box_more_than_a_large_one() -> None:
    """1.5 px off is IoU 0.54 on an 8 x 9 px rider and 0.98 on a 150 px boat: the queue adds
    the IoU lost, so the same error ranks the small box far above the large one."""
    small, large = Box(100, 100, 8, 9), Box(100, 100, 150, 150)
    out = {}
    for name, b in (("small", small), ("large", large)):
        plain = _by_frame([_key(0, b), _prop(1, b, conf=1.0)]).get(1)
        got = _by_frame([_key(0, b), _prop(1, b, conf=1.0)], {1: {"px_error": 1.5}})[1]
        out[name] = got.score - (plain.score if plain else 0.0)
        assert out[name] == pytest.approx(rq.PX_ERROR_WEIGHT * (1 - rq.shifted_iou(b.w, b.h, 1.5)), abs=1e-4)
    assert out["small"] > 10 * out["large"] > 0
    named = _by_frame([_key(0, small), _prop(1, small, conf=1.0)], {1: {"px_error": 1.5}})[1]
    assert any("1.5 px off would cost this box IoU" in r for r in named.reasons)
    # ... and a larger expected error costs more on the same box.
    more = _by_frame([_key(0, small), _prop(1, small, conf=1.0)], {1: {"px_error": 3.0}})[1]
    assert more.score > named.score


def test_the_hybrid_relative_colour_figure_replaces_both_histograms() -> None:
    """With ``queue_hist_relative`` the queue's colour figure is the hybrid's ``appearance``
    (DroTrack's histogram over its run's usual level), not DroTrack's own figure nor the
    reviewer's-box histogram; none where the hybrid has none (its box was NanoTrack's)."""
    d = {"confidence": {"hist": 0.1}, "hybrid": {"source": "drotrack", "ref_hist": 0.05, "appearance": 0.9,
                                                 "queue_hist_relative": True, "px_error": 2.5}}
    sig = rq.diagnostic_signals([d])
    assert sig["hist"] == pytest.approx(0.9) and sig["px_error"] == pytest.approx(2.5)
    d["hybrid"]["appearance"] = None  # type: ignore[index]
    assert "hist" not in rq.diagnostic_signals([d])
    d["hybrid"]["queue_hist_relative"] = False  # type: ignore[index]
    assert rq.diagnostic_signals([d])["hist"] == pytest.approx(0.05)  # the lower of the two, as before
    d["hybrid"].update(queue_hist_relative=True, appearance=0.9, queue_hist=False)  # type: ignore[attr-defined]
    assert "hist" not in rq.diagnostic_signals([d])
    # Two passes: the larger expected error counts.
    assert rq.diagnostic_signals([{"hybrid": {"px_error": 1.5}}, {"hybrid": {"px_error": 4.0}}])["px_error"] == 4.0


def test_the_px_prior_ranks_frames_but_starts_no_run_when_the_hybrid_says_so() -> None:
    """``px_in_runs`` 0 (the hybrid's ``px_in_runs`` off): the px term still adds to a frame's
    score, but a small box's right frames that only its px prior lifts past ``RUN_SCORE`` no
    longer join the lost frames after them into one run, so the run is led by its first lost
    frame, not by the clip's first frame."""
    small = Box(100, 100, 8, 9)
    labs = [_key(0, small)] + [_prop(f, small, conf=0.75) for f in (1, 2, 3)]
    labs += [_prop(f, small, conf=None, status=TrackStatus.LOST) for f in (4, 5, 6)] + [_prop(7, small)]
    plain = {f: {"px_error": 1.5} for f in range(1, 8)}
    raw = _by_frame(labs, plain)
    assert raw[1].score >= rq.RUN_SCORE > raw[1].score - rq.PX_ERROR_WEIGHT * (1 - rq.shifted_iou(8, 9, 1.5))
    led = {it.frame: it for it in score_frames(labs, plain)}
    assert led[1].reasons[0] == "failure starts: 6 suspicious frames 1-6"
    out = {f: {"px_error": 1.5, "px_in_runs": 0.0} for f in range(1, 8)}
    raw_out = _by_frame(labs, out)
    assert all(raw_out[f].score == raw[f].score for f in range(1, 8)), "the px term still ranks"
    led_out = {it.frame: it for it in score_frames(labs, out)}
    assert led_out[4].reasons[0] == "failure starts: 3 lost frames 4-6"
    assert all(led_out[f].score == raw[f].score for f in (1, 2, 3, 5, 6, 7))
    assert [it.frame for it in rank(list(led_out.values()), None)][0] == 4
    # The hybrid's diagnostics say so per frame; without the flag the term counts as before.
    assert rq.diagnostic_signals([{"hybrid": {"px_error": 1.5, "px_in_runs": False}}])["px_in_runs"] == 0.0
    assert "px_in_runs" not in rq.diagnostic_signals([{"hybrid": {"px_error": 1.5, "px_in_runs": True}}])
    assert "px_in_runs" not in rq.diagnostic_signals([{"hybrid": {"px_error": 1.5}}])
