"""synth.py: deterministic drone-like sequences whose ground truth matches the drawn pixels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.synth import (
    OCCLUDED_FRACTION,
    index_frames,
    make_sequence,
    make_small,
    read_frame_index,
    stamp_frame_index,
    write_folder,
    write_video,
)
from drotrack_annotate.video import open_source


@pytest.fixture(scope="module")
def seq():  # type: ignore[no-untyped-def]
    return make_small(64, seed=0)


def _car_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the cars' red paint (BGR ~ (40, 40, 200)); nothing else in the world is that red."""
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return (r > 150) & (b < 90) & (g < 90)


def test_deterministic(seq) -> None:  # type: ignore[no-untyped-def]
    again = make_small(64, seed=0)
    assert again.boxes == seq.boxes and again.occluded == seq.occluded
    assert np.array_equal(again.frame(10), seq.frame(10))
    assert np.array_equal(seq.frame(10), seq[10])  # rendered the same on every call
    other = make_small(64, seed=1)
    assert other.boxes != seq.boxes and not np.array_equal(other.frame(10), seq.frame(10))


def test_frames_shape_and_count(seq) -> None:  # type: ignore[no-untyped-def]
    assert len(seq) == len(seq.boxes) == len(seq.occluded) == len(seq.visible) == 64
    f = seq.frame(0)
    assert f.shape == (240, 320, 3) and f.dtype == np.uint8
    assert sum(1 for _ in seq) == 64
    with pytest.raises(IndexError):
        seq.frame(64)


def test_boxes_match_the_drawn_target(seq) -> None:  # type: ignore[no-untyped-def]
    """On unoccluded frames the red pixels near the target fill exactly its gt box."""
    checked = 0
    for i in range(0, 64, 3):
        box = seq.boxes[i]
        d = seq.distractor_boxes[i]
        if seq.visible[i] < 1.0 or (d is not None and d.x < box.x2 + 6 and box.x < d.x2 + 6
                                     and d.y < box.y2 + 6 and box.y < d.y2 + 6):
            continue
        img = seq.frame(i)
        x1, y1 = int(box.x) - 4, int(box.y) - 4
        x2, y2 = int(np.ceil(box.x2)) + 4, int(np.ceil(box.y2)) + 4
        ys, xs = np.nonzero(_car_mask(img[max(y1, 0):y2, max(x1, 0):x2]))
        xs, ys = xs + max(x1, 0), ys + max(y1, 0)
        # Anti-aliased edges: the painted extent is within 1 px of the continuous box.
        assert abs(xs.min() - box.x) <= 1.0 and abs(xs.max() + 1 - box.x2) <= 1.0, i
        assert abs(ys.min() - box.y) <= 1.0 and abs(ys.max() + 1 - box.y2) <= 1.0, i
        checked += 1
    assert checked >= 10


def test_drone_like_motion(seq) -> None:  # type: ignore[no-untyped-def]
    first, last = seq.boxes[0], seq.boxes[-1]
    assert last.area / first.area > 1.5  # the camera descends: the target grows
    cx = [b.cx for b in seq.boxes]
    assert max(cx) - min(cx) > 20  # the target moves in the frame (loose follow camera)
    # The background moves (pan): the top-left corner changes between frames.
    assert np.abs(seq.frame(0)[:40, :40].astype(int) - seq.frame(30)[:40, :40].astype(int)).mean() > 10


def test_occlusion_is_brief_and_partial(seq) -> None:  # type: ignore[no-untyped-def]
    occ = [i for i, o in enumerate(seq.occluded) if o]
    assert 2 <= len(occ) <= 16
    assert occ == list(range(occ[0], occ[-1] + 1))  # one contiguous episode
    worst = min(seq.visible)
    assert 0.3 < worst < 1 - OCCLUDED_FRACTION  # partial, never total
    i = int(np.argmin(seq.visible))
    # The red paint visible in the box really is reduced by about the stated fraction.
    box = seq.boxes[i]
    region = seq.frame(i)[int(box.y):int(np.ceil(box.y2)), int(box.x):int(np.ceil(box.x2))]
    free = seq.boxes[0]
    region0 = seq.frame(0)[int(free.y):int(np.ceil(free.y2)), int(free.x):int(np.ceil(free.x2))]
    ratio = (_car_mask(region).sum() / box.area) / (_car_mask(region0).sum() / free.area)
    assert abs(ratio - worst) < 0.2


def test_distractor_passes_close(seq) -> None:  # type: ignore[no-untyped-def]
    gaps = [np.hypot(d.cx - b.cx, d.cy - b.cy) / b.w for b, d in zip(seq.boxes, seq.distractor_boxes) if d is not None]
    assert gaps and min(gaps) < 1.5
    assert make_small(64, seed=0).distractor_boxes == seq.distractor_boxes
    alone = make_sequence(20, 320, 240, seed=0, distractor=False, occlusion=False)
    assert all(d is None for d in alone.distractor_boxes) and not any(alone.occluded)


def test_index_strip_survives_jpeg_and_half_size() -> None:
    for i, img in enumerate(index_frames(5, 320, 240)):
        assert read_frame_index(img) == i
    img = stamp_frame_index(make_small(3).frame(1), 54321)
    for q in (50, 90):
        dec = cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])[1], cv2.IMREAD_REDUCED_COLOR_2)
        assert read_frame_index(dec) == 54321
    with pytest.raises(ValueError, match="no frame-index strip"):
        read_frame_index(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(InputError):
        stamp_frame_index(np.zeros((240, 320, 3), np.uint8), 2**16)
    with pytest.raises(InputError, match="too small"):
        stamp_frame_index(np.zeros((8, 64, 3), np.uint8), 1)


def test_stamped_sequence(tmp_path: Path) -> None:
    s = make_small(12, seed=2, stamp_index=True)
    assert write_video(s, tmp_path / "s.mp4", 30.0) == 12
    with open_source(tmp_path / "s.mp4") as src:
        assert [read_frame_index(f) for _, f in src.iter_frames()] == list(range(12))
    assert write_folder(s, tmp_path / "img", ".jpg") == 12
    assert sorted(p.name for p in (tmp_path / "img").iterdir())[:2] == ["000001.jpg", "000002.jpg"]


def test_bad_arguments() -> None:
    with pytest.raises(InputError):
        make_sequence(0)
    with pytest.raises(InputError):
        make_sequence(10, 32, 24)


def test_hd_variant_is_cheap() -> None:
    s = make_sequence(1500, 1280, 720, seed=3)
    assert len(s) == 1500 and s.frame(1499).shape == (720, 1280, 3)
    assert s._world.nbytes < 64 * 2**20  # the world texture does not grow with length
