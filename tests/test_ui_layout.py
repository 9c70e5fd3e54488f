"""The letterbox and screen->image mapping: exact values, round trips, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box, BoxSource, FrameState
from drotrack_annotate.ui.layout import (
    Letterbox,
    image_to_screen,
    letterbox,
    rect_to_box,
    screen_to_image,
)
from drotrack_annotate.ui.render import (
    LruCache,
    Overlay,
    SOURCE_COLOURS,
    draw_overlay,
    outline_box,
    pad_to_letterbox,
    render_jpeg,
)
import cv2


@pytest.mark.parametrize(
    "w,h,aspect,expect",
    [
        (1280, 720, 16 / 9, (1280, 720, 0, 0)),  # same aspect: no bars
        (1280, 720, 2.0, (1440, 720, 80, 0)),  # wide canvas: bars left/right
        (1280, 720, 1.0, (1280, 1280, 0, 280)),  # square canvas: bars top/bottom
        (640, 360, 1000 / 900, (640, 576, 0, 108)),
        (720, 1280, 16 / 9, (2276, 1280, 778, 0)),  # portrait video in a landscape window
        (1280, 720, None, (1280, 720, 0, 0)),  # unknown aspect: none
        (1280, 720, float("nan"), (1280, 720, 0, 0)),
        (1280, 720, -3.0, (1280, 720, 0, 0)),
        (100, 100, 1000.0, (500, 100, 200, 0)),  # absurd aspect clamped to 5
    ],
)
def test_letterbox_values(w, h, aspect, expect):
    lb = letterbox(w, h, aspect)
    assert (lb.pad_w, lb.pad_h, lb.off_x, lb.off_y) == expect
    assert lb.image_w == w and lb.image_h == h


def test_letterbox_max_width_scales_output():
    lb = letterbox(1280, 720, 2.0, max_width=720)
    assert lb.scale == pytest.approx(0.5)
    assert lb.out_size == (720, 360)
    # The mapping is in image pixels, so it does not depend on the output scale.
    assert screen_to_image(lb, 0.5, 0.5) == screen_to_image(letterbox(1280, 720, 2.0), 0.5, 0.5)


@pytest.mark.parametrize("bad", [(0, 720), (1280, 0), (-1, 5)])
def test_letterbox_rejects_bad_image(bad):
    with pytest.raises(InputError, match="image size"):
        letterbox(*bad, 1.5)


def test_letterbox_validation():
    with pytest.raises(InputError, match="smaller than the image"):
        Letterbox(100, 100, 90, 100, 0, 0)
    with pytest.raises(InputError, match="scale"):
        Letterbox(100, 100, 100, 100, 0, 0, scale=0.0)


def test_screen_to_image_matches_viser_note():
    # From the viser notes: at 1000x900 a 1280x720 frame letterboxed; dragging image pixels
    # (320,160)-(640,480) must come back exactly.
    lb = letterbox(1280, 720, 1000 / 900)
    a = image_to_screen(lb, 320, 160)
    b = image_to_screen(lb, 640, 480)
    box = rect_to_box(lb, a, b)
    assert box is not None
    assert box.as_tuple() == pytest.approx((320, 160, 320, 320))


def test_rect_to_box_order_clip_and_clicks():
    lb = letterbox(640, 360, 2.0)  # pad 720x360, bars of 40 px
    # Corners given in reverse order still make a positive box.
    box = rect_to_box(lb, image_to_screen(lb, 300, 200), image_to_screen(lb, 100, 50))
    assert box.as_tuple() == pytest.approx((100, 50, 200, 150))
    # A drag starting in the left bar is clipped to the image.
    box = rect_to_box(lb, (0.0, 0.0), image_to_screen(lb, 50, 60))
    assert box.as_tuple() == pytest.approx((0, 0, 50, 60))
    # A click (no extent) or a drag entirely inside a bar is not a box.
    assert rect_to_box(lb, (0.3, 0.3), (0.3, 0.3)) is None
    assert rect_to_box(lb, (0.0, 0.1), (0.05, 0.9)) is None
    with pytest.raises(InputError, match="finite"):
        rect_to_box(lb, (float("nan"), 0.1), (0.5, 0.5))


@given(
    w=st.integers(16, 4000),
    h=st.integers(16, 4000),
    aspect=st.floats(0.2, 5.0),
    fx=st.floats(0, 1),
    fy=st.floats(0, 1),
)
def test_round_trip_and_image_inside_canvas(w, h, aspect, fx, fy):
    lb = letterbox(w, h, aspect)
    x, y = fx * w, fy * h
    u, v = image_to_screen(lb, x, y)
    assert 0.0 <= u <= 1.0 + 1e-9 and 0.0 <= v <= 1.0 + 1e-9
    x2, y2 = screen_to_image(lb, u, v)
    assert math.isclose(x, x2, abs_tol=1e-6) and math.isclose(y, y2, abs_tol=1e-6)
    # Uniform stretch: the padded picture has the canvas aspect to within one pixel.
    assert abs(lb.pad_w / lb.pad_h - aspect) <= max(1 / lb.pad_h, aspect / lb.pad_h) + 1e-9 or (
        lb.pad_w == w and lb.pad_h == h
    )


# -- rendering ---------------------------------------------------------------------------------


def _grey(w=320, h=180):
    return np.full((h, w, 3), 90, np.uint8)


@pytest.mark.parametrize("state", [FrameState.PRESENT, FrameState.OCCLUDED])
def test_draw_overlay_outlines_the_box_outside_it_leaving_every_box_pixel(state):
    """A 10 px drone target inside a box: the outline sits just outside, every pixel of the
    box (its edges included) is the frame's own."""
    src = np.random.default_rng(0).integers(0, 255, (180, 320, 3), dtype=np.uint8)
    box = Box(40, 30, 10, 8)
    img = draw_overlay(src, Overlay(box=box, source=BoxSource.CORRECTED, state=state))
    assert (img[30:38, 40:50] == src[30:38, 40:50]).all()  # the box's pixels untouched
    colour = np.array(SOURCE_COLOURS[BoxSource.CORRECTED])
    ring = np.concatenate([img[26:30, 36:54].reshape(-1, 3), img[38:42, 36:54].reshape(-1, 3)])
    assert (np.abs(ring.astype(int) - colour).max(axis=1) < 40).sum() >= 8  # drawn just outside
    assert (img[5:20, 5:20] == src[5:20, 5:20]).all()  # far away untouched
    ob = outline_box(box, 2)
    assert ob.x < box.x and ob.y < box.y and ob.x2 > box.x2 and ob.y2 > box.y2


def test_draw_overlay_absent_draws_no_box_and_keeps_input():
    src = _grey()
    img = draw_overlay(src, Overlay(box=Box(40, 30, 100, 60), state=FrameState.ABSENT))
    assert (img == 90).all()
    assert src is not img


def test_draw_overlay_corners_and_bad_frame():
    img = draw_overlay(_grey(), Overlay(corners=((100.0, 100.0),)))
    assert tuple(img[100, 100]) == (0, 255, 255)
    with pytest.raises(InputError, match="uint8"):
        draw_overlay(np.zeros((10, 10), np.uint8), Overlay())


def test_pad_and_jpeg_places_frame_in_letterbox():
    frame = np.zeros((180, 320, 3), np.uint8)
    frame[:, :] = (0, 0, 255)
    lb = letterbox(320, 180, 2.0)  # pad to 360x180, 20-px bars
    padded = pad_to_letterbox(frame, lb)
    assert padded.shape == (180, 360, 3)
    assert tuple(padded[90, 10]) != (0, 0, 255) and tuple(padded[90, 30]) == (0, 0, 255)
    dec = cv2.imdecode(np.frombuffer(render_jpeg(frame, Overlay(), lb), np.uint8), 1)
    assert dec.shape == (180, 360, 3)
    assert dec[90, 180, 2] > 200 and dec[90, 5, 2] < 60
    with pytest.raises(InputError, match="letterbox expects"):
        pad_to_letterbox(np.zeros((10, 10, 3), np.uint8), lb)


def test_lru_cache_evicts_oldest():
    c: LruCache[int, int] = LruCache(2)
    calls = []
    for k in (1, 2, 1, 3, 2):
        c.get_or_make(k, lambda k=k: calls.append(k) or k * 10)
    assert calls == [1, 2, 3, 2]  # 1 was kept (recently used), 2 evicted by 3
    c.discard_where(lambda k: k == 3)
    assert len(c) == 1


def test_rect_to_box_removes_viser_half_pixel():
    # viser reports (x + 0.5) / clientWidth; with the canvas size known the box is exact.
    lb = letterbox(640, 360, 956 / 720)
    cw, ch = 956, 720
    def screen(x, y):  # what viser sends for a pointer exactly over image pixel edge (x, y)
        u, v = image_to_screen(lb, x, y)
        return ((u * cw + 0.5) / cw, (v * ch + 0.5) / ch)
    box = rect_to_box(lb, screen(8, 150), screen(68, 210), canvas_px=(cw, ch))
    assert box.as_tuple() == pytest.approx((8, 150, 60, 60), abs=1e-9)
    biased = rect_to_box(lb, screen(8, 150), screen(68, 210))
    assert biased.x == pytest.approx(8 + 0.5 * lb.pad_w / cw)


def test_ghost_box_of_another_run_is_drawn_dashed_white():
    img = draw_overlay(_grey(), Overlay(box=Box(40, 30, 100, 60), source=BoxSource.PROPOSAL,
                                        ghost=Box(150, 100, 80, 50)))
    top = img[100, 150:230]
    white = (top.min(axis=1) > 200).sum()
    assert 20 < white < 75  # dashes: some of the edge white, not all of it


def test_lru_cache_makes_a_value_once_for_concurrent_callers():
    import threading
    import time

    c: LruCache[int, int] = LruCache(4)
    calls = []

    def slow():
        calls.append(1)
        time.sleep(0.1)
        return 7

    out = []
    ts = [threading.Thread(target=lambda: out.append(c.get_or_make(1, slow))) for _ in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert out == [7, 7, 7, 7] and len(calls) == 1
    # A failing maker does not poison the key: the next caller makes it.
    with pytest.raises(ZeroDivisionError):
        c.get_or_make(2, lambda: 1 / 0)
    assert c.get_or_make(2, lambda: 5) == 5


def test_view_window_is_the_letterbox_at_zoom_1_and_maps_both_ways_at_any_zoom():
    from drotrack_annotate.ui.layout import image_to_screen, screen_to_image, view_window

    lb = letterbox(1280, 720, 956 / 720)
    w1 = view_window(lb)
    assert (w1.x0, w1.y0, w1.w, w1.h) == (-lb.off_x, -lb.off_y, lb.pad_w, lb.pad_h)
    for u, v in ((0.1, 0.2), (0.5, 0.5), (0.93, 0.77)):
        assert screen_to_image(w1, u, v) == pytest.approx(screen_to_image(lb, u, v))
    w4 = view_window(lb, 4.0, (300.0, 200.0))
    assert w4.w == pytest.approx(lb.pad_w / 4) and w4.h == pytest.approx(lb.pad_h / 4)
    assert screen_to_image(w4, 0.5, 0.5) == pytest.approx((300.0, 200.0))  # centred
    assert w4.w / w4.h == pytest.approx(956 / 720, abs=0.01)  # undistorted
    for x, y in ((290.0, 190.0), (330.5, 221.25)):
        assert screen_to_image(w4, *image_to_screen(w4, x, y)) == pytest.approx((x, y))
    # A drag on the zoomed screen is the box under it, to a fraction of an image pixel.
    box = rect_to_box(w4, image_to_screen(w4, 290, 190), image_to_screen(w4, 310, 205))
    assert box.as_tuple() == pytest.approx((290, 190, 20, 15))
    # The centre stays on the frame; absurd zooms are clamped; NaN refused.
    edge = view_window(lb, 8.0, (5000.0, -50.0))
    assert screen_to_image(edge, 0.5, 0.5) == pytest.approx((1280.0, 0.0))
    assert view_window(lb, 1000.0).zoom == 16.0 and view_window(lb, 0.1).zoom == 1.0
    with pytest.raises(InputError, match="zoom"):
        view_window(lb, float("nan"))


def test_zoomed_render_magnifies_the_window_and_keeps_the_outline_thin():
    from drotrack_annotate.ui.layout import view_window
    from drotrack_annotate.ui.render import render_zoomed

    frame = np.zeros((180, 320, 3), np.uint8)
    frame[90:100, 160:170] = (0, 0, 255)  # a 10 px red target
    lb = letterbox(320, 180, 16 / 9)
    win = view_window(lb, 4.0, (165.0, 95.0))
    img = render_zoomed(frame, Overlay(box=Box(160, 90, 10, 10), source=BoxSource.CORRECTED), win)
    assert img.shape == (180, 320, 3)
    # The target fills the middle 40x40 screen pixels, untouched by the outline.
    mid = img[72:108, 142:178]
    assert (np.abs(mid.astype(int) - (0, 0, 255)).max(axis=2) < 10).all()
    colour = np.array(SOURCE_COLOURS[BoxSource.CORRECTED])
    ring = img[66:70, 140:180].reshape(-1, 3)
    assert (np.abs(ring.astype(int) - colour).max(axis=1) < 40).any()
    assert (np.abs(img[60:66, 140:180].astype(int) - colour).max(axis=2) >= 40).all()  # 2-3 px, not 8


def test_edit_from_drag_resizes_by_corner_or_edge_and_otherwise_draws_anew():
    from drotrack_annotate.ui.layout import edit_from_drag

    b = Box(100, 100, 50, 40)  # x2 = 150, y2 = 140
    # Bottom-right corner dragged to (170, 160): the rectangle is (150,140)-(170,160).
    assert edit_from_drag(b, Box.from_xyxy(150, 140, 170, 160), 4).as_xyxy() == (100, 100, 170, 160)
    # Top-left corner dragged inwards to (110, 105).
    assert edit_from_drag(b, Box.from_xyxy(110, 105, 101, 99), 4).as_xyxy() == (110, 105, 150, 140)
    # Right edge (a point on it) dragged right to x = 180: only x2 moves.
    assert edit_from_drag(b, Box.from_xyxy(150, 120, 180, 125), 4).as_xyxy() == (100, 100, 180, 140)
    # Top edge dragged up to y = 80.
    assert edit_from_drag(b, Box.from_xyxy(120, 100, 126, 80), 4).as_xyxy() == (100, 80, 150, 140)
    # A corner dragged past the opposite one flips (normalised).
    assert edit_from_drag(b, Box.from_xyxy(150, 140, 60, 70), 4).as_xyxy() == (60, 70, 100, 100)
    # Nowhere near the box: a new box.
    assert edit_from_drag(b, Box.from_xyxy(200, 200, 260, 250), 4) is None
    # Started inside, away from the edges: a new box too.
    assert edit_from_drag(b, Box.from_xyxy(120, 115, 135, 130), 4) is None
    # A redraw of about the same box, started near its corner (or on its edge) and ended near
    # the opposite one: a new box, not a resize.
    assert edit_from_drag(b, Box.from_xyxy(103, 102, 148, 139), 4) is None
    assert edit_from_drag(b, Box.from_xyxy(100, 110, 152, 141), 4) is None


# -- zoom at the cursor ------------------------------------------------------------------------
@pytest.mark.parametrize("zoom0, centre0, u, v, zoom1", [
    (1.0, None, 0.25, 0.7, 2.0),          # from the fitted view, left of the middle
    (2.0, (300.0, 200.0), 0.8, 0.2, 3.5),  # zoomed, further in
    (4.0, (320.0, 180.0), 0.4, 0.6, 2.5),  # zooming out keeps the point too
])
def test_zoom_about_keeps_the_image_point_under_the_cursor(zoom0, centre0, u, v, zoom1):
    from drotrack_annotate.ui.layout import screen_to_image, view_window, zoom_about
    lb = letterbox(640, 360, 956 / 720)
    win0 = view_window(lb, zoom0, centre0)
    before = screen_to_image(win0, u, v)
    win1 = view_window(lb, zoom1, zoom_about(win0, u, v, zoom1, lb.pad_w))
    assert win1.zoom == zoom1
    assert screen_to_image(win1, u, v) == pytest.approx(before, abs=1e-9)


def test_zoom_about_at_the_frame_edge_keeps_the_frame_in_view_and_refuses_nan():
    from drotrack_annotate.ui.layout import view_window, zoom_about
    lb = letterbox(640, 360, 16 / 9)
    win = view_window(lb, 1.0)
    c = zoom_about(win, 0.0, 0.0, 8.0, lb.pad_w)  # the very corner
    w8 = view_window(lb, 8.0, c)
    assert w8.x0 + w8.w / 2 >= 0.0 and w8.y0 + w8.h / 2 >= 0.0  # the centre stays on the frame
    with pytest.raises(InputError):
        zoom_about(win, float("nan"), 0.5, 2.0, lb.pad_w)


def test_a_draft_is_the_same_view_at_half_the_pixels_and_looks_like_the_full_one():
    """Playback's draft (the frame decoded at half size, half the output pixels) maps the
    screen exactly as the full picture and shows the same image and box, only coarser."""
    from drotrack_annotate.ui.layout import draft_window, screen_to_image, view_window
    from drotrack_annotate.ui.render import render_draft, render_jpeg
    rng = np.random.default_rng(0)
    frame = cv2.GaussianBlur(rng.integers(0, 255, (360, 640, 3), dtype=np.uint8), (0, 0), 6)
    half = cv2.resize(frame, (320, 180), interpolation=cv2.INTER_AREA)
    lb = letterbox(640, 360, 956 / 720, 956)
    ov = Overlay(box=Box(200, 100, 40, 30), source=BoxSource.CORRECTED)
    for win in (view_window(lb), view_window(lb, 3.0, (220.0, 115.0))):
        d = draft_window(win)
        assert (d.out_w, d.out_h) == (win.out_w // 2, win.out_h // 2)
        for u, v in ((0.1, 0.2), (0.7, 0.9)):
            assert screen_to_image(d, u, v) == pytest.approx(screen_to_image(win, u, v))
        full = cv2.imdecode(np.frombuffer(render_jpeg(frame, ov, lb if win.zoom == 1 else win), np.uint8), 1)
        drf = cv2.imdecode(np.frombuffer(render_draft(half, ov, d), np.uint8), 1)
        assert drf.shape[:2] == (d.out_h, d.out_w)
        small = cv2.resize(full, (d.out_w, d.out_h), interpolation=cv2.INTER_AREA)
        diff = np.abs(small.astype(int) - drf.astype(int)).mean(axis=2)
        assert np.median(diff) < 6, np.median(diff)  # same picture, same place
        # The box outline is where the full picture has it (magenta): the same middle, the
        # same size but for the outline drawn just outside it (a few screen pixels).
        def magenta(img):
            m = (img[..., 2] > 180) & (img[..., 0] > 180) & (img[..., 1] < 90)
            m[: img.shape[0] // 8] = False  # the caption (top right) is in the box's colour
            ys, xs = np.nonzero(m)
            return np.array([xs.min() + xs.max(), ys.min() + ys.max()]) / 2, np.array(
                [xs.max() - xs.min(), ys.max() - ys.min()], float)
        (cd, sd), (cf, sf) = magenta(drf), magenta(small)
        assert cd == pytest.approx(cf, abs=1.0)
        assert sd == pytest.approx(sf, abs=6.0)  # the outline keeps its gap in screen pixels
