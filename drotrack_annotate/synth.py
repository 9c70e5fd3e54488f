"""Drone-like synthetic sequences with exact ground truth (sample data, tests, benchmarks).

A procedural ground (fields, roads, houses, grain; deterministic from the seed) is seen from
above by a camera that follows the target loosely, pans, rotates a few degrees and descends
(so the target grows). The target is a car driving along a road; a look-alike car (same
colour and shape) drives the other way in the other lane and passes it; a tree canopy over
the road hides part of the target for a few frames.

Ground truth is exact by construction: the target is a rectangle in world coordinates, the
camera an affine map, and the box is the axis-aligned bounds of the mapped corners (0-based
continuous pixels, clipped to the frame). ``occluded[i]`` is true when at least
``OCCLUDED_FRACTION`` of the target's pixels are under the tree, measured on the same
rasterisation the frame is drawn with.

Frames are rendered on demand (``seq.frame(i)``, ``iter(seq)``), so a long 1280x720 sequence
costs no memory beyond the ground texture.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drotrack_annotate.errors import InputError, SourceError
from drotrack_annotate.types import Box

#: A frame counts as occluded when this fraction of the target is hidden.
OCCLUDED_FRACTION = 0.10

# BGR colours.
_CAR = (40, 40, 200)
_GLASS = (70, 40, 30)
_ROAD = (95, 95, 100)
_FIELDS = np.array(
    [(60, 120, 70), (50, 100, 60), (80, 140, 110), (60, 150, 170), (70, 110, 140), (40, 90, 80)],
    np.float32,
)

_FIX = 16  # cv2 drawing with shift=4: sub-pixel vertices, so boxes match what is drawn
_SHIFT = 4

_Tree = tuple[float, float, float, tuple[int, int, int]]  # world x, y, radius, BGR colour


@dataclass(frozen=True, slots=True)
class _Pose:
    """Camera: image = s * R(angle) @ (world - centre) + (W/2, H/2)."""

    cx: float
    cy: float
    angle: float  # radians
    scale: float  # image pixels per world pixel

    def matrix(self, width: int, height: int) -> np.ndarray:
        """The 2x3 float64 affine world -> image."""
        c, s = math.cos(self.angle) * self.scale, math.sin(self.angle) * self.scale
        return np.array(
            [[c, -s, width / 2 - c * self.cx + s * self.cy], [s, c, height / 2 - s * self.cx - c * self.cy]],
            np.float64,
        )


def _apply(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 2x3 affine to ``(N, 2)`` points."""
    return pts @ m[:, :2].T + m[:, 2]


def _car_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """``(4, 2)`` world corners of a car centred at ``(x, y)`` pointing along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    half = np.array([[length / 2, width / 2], [length / 2, -width / 2], [-length / 2, -width / 2], [-length / 2, width / 2]])
    rot = np.array([[c, -s], [s, c]])
    return half @ rot.T + (x, y)


def _value_noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Smooth noise in [0, 1], float32 ``(h, w)``: a coarse random grid, bicubic upsampled."""
    gh, gw = max(2, h // cell + 2), max(2, w // cell + 2)
    grid = rng.random((gh, gw), dtype=np.float32)
    up = cv2.resize(grid, (gw * cell, gh * cell), interpolation=cv2.INTER_CUBIC)
    return np.clip(up[:h, :w], 0.0, 1.0)


@dataclass(frozen=True)
class SyntheticSequence(Sequence[np.ndarray]):
    """A rendered-on-demand sequence: ``seq[i]`` / ``seq.frame(i)`` is BGR uint8 ``(H, W, 3)``.

    ``boxes[i]`` is the target's exact box (0-based, continuous), ``occluded[i]`` whether the
    tree hides at least ``OCCLUDED_FRACTION`` of it, ``visible[i]`` the visible fraction and
    ``distractor_boxes[i]`` the look-alike's box (None when it is outside the frame).
    """

    width: int
    height: int
    fps: float
    seed: int
    boxes: list[Box]
    occluded: list[bool]
    visible: list[float]
    distractor_boxes: list[Box | None]
    stamp_index: bool
    _world: np.ndarray = field(repr=False)
    _poses: list[_Pose] = field(repr=False)
    _cars: list[tuple[np.ndarray, np.ndarray]] = field(repr=False)  # world corners: target, distractor
    _trees: list[_Tree] = field(repr=False)

    def __len__(self) -> int:
        return len(self.boxes)

    def __getitem__(self, i: int) -> np.ndarray:  # type: ignore[override]
        return self.frame(i)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self.frame(i)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` rendered: BGR uint8 ``(height, width, 3)``; same pixels every call."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range 0..{len(self) - 1}")
        m = self._poses[i].matrix(self.width, self.height)
        # warpAffine maps pixel centres (integer coordinates in cv2); ours are at i + 0.5.
        m_px = m.copy()
        m_px[:, 2] += m[:, :2] @ (0.5, 0.5) - 0.5
        img = cv2.warpAffine(self._world, m_px, (self.width, self.height), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT)
        target, distractor = self._cars[i]
        for corners in (distractor, target):
            _draw_car(img, _apply(m, corners))
        _draw_trees(img, m, self._trees)
        if self.stamp_index:
            stamp_frame_index(img, i)
        return img

    @property
    def info(self) -> tuple[int, int, float, int]:
        return (self.width, self.height, self.fps, len(self))


def _poly(pts: np.ndarray) -> np.ndarray:
    """Continuous 0-based points -> cv2 fixed-point vertices.

    cv2 puts pixel centres at integer coordinates; in our convention pixel ``i`` spans
    ``[i, i+1]`` with its centre at ``i + 0.5``, hence the half-pixel shift.
    """
    return np.round((pts - 0.5) * _FIX).astype(np.int32).reshape(-1, 1, 2)


def _fix(v: float) -> int:
    return int(round((v - 0.5) * _FIX))


def _inset(corners: np.ndarray, d: float) -> np.ndarray:
    """A convex quadrilateral ``(4, 2)`` with every edge moved ``d`` pixels inwards."""
    out = corners.copy()
    for k in range(4):
        a = corners[(k + 1) % 4] - corners[k]
        b = corners[(k - 1) % 4] - corners[k]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na > 2 * d and nb > 2 * d:
            out[k] = corners[k] + d * (a / na + b / nb)  # a rectangle: the edges are perpendicular
    return out


def _draw_car(img: np.ndarray, corners: np.ndarray) -> None:
    """A car from its 4 image corners (front first): body, windscreen, rear window."""
    # cv2's anti-aliased fill paints about half a pixel beyond the polygon (measured: 53 % of
    # the pixel outside a left edge); the inset makes the paint end where the box does.
    cv2.fillPoly(img, [_poly(_inset(corners, 0.5))], _CAR, cv2.LINE_AA, _SHIFT)
    f0, f1, r1, r0 = corners  # front-left, front-right, rear-right, rear-left
    def lerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
        return a + (b - a) * t
    # Windscreen: a band at 25-40 % from the front, inset from the sides.
    l0, l1 = lerp(f0, r0, 0.25), lerp(f0, r0, 0.42)
    q0, q1 = lerp(f1, r1, 0.25), lerp(f1, r1, 0.42)
    ws = np.array([lerp(l0, q0, 0.12), lerp(q0, l0, 0.12), lerp(q1, l1, 0.12), lerp(l1, q1, 0.12)])
    cv2.fillPoly(img, [_poly(ws)], _GLASS, cv2.LINE_AA, _SHIFT)
    l0, l1 = lerp(f0, r0, 0.78), lerp(f0, r0, 0.88)
    q0, q1 = lerp(f1, r1, 0.78), lerp(f1, r1, 0.88)
    rw = np.array([lerp(l0, q0, 0.15), lerp(q0, l0, 0.15), lerp(q1, l1, 0.15), lerp(l1, q1, 0.15)])
    cv2.fillPoly(img, [_poly(rw)], _GLASS, cv2.LINE_AA, _SHIFT)


def _draw_trees(img: np.ndarray, m: np.ndarray, trees: list[_Tree]) -> None:
    scale = math.hypot(m[0, 0], m[1, 0])
    for x, y, r, colour in trees:
        (u, v), = _apply(m, np.array([[x, y]]))
        cv2.circle(img, (_fix(u), _fix(v)), int(round(r * scale * _FIX)), colour, -1, cv2.LINE_AA, _SHIFT)


def _tree_mask(shape: tuple[int, int], m: np.ndarray, trees: list[_Tree]) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    scale = math.hypot(m[0, 0], m[1, 0])
    for x, y, r, _c in trees:
        (u, v), = _apply(m, np.array([[x, y]]))
        cv2.circle(mask, (_fix(u), _fix(v)), int(round(r * scale * _FIX)), 255, -1, cv2.LINE_8, _SHIFT)
    return mask


def _bounds(pts: np.ndarray, width: int, height: int) -> Box | None:
    x1, y1 = pts.min(axis=0)
    x2, y2 = pts.max(axis=0)
    b = Box.from_xyxy(float(x1), float(y1), float(x2), float(y2)).clipped(width, height)
    return None if b.is_empty() else b


def _make_world(rng: np.random.Generator, wh: int, ww: int, roads: list[np.ndarray], road_width: float) -> np.ndarray:
    """The ground texture: BGR uint8 ``(wh, ww, 3)``."""
    # Fields: coarse noise quantised into a palette, so there are patches with edges.
    coarse = _value_noise(rng, wh, ww, 160)
    idx = np.minimum((coarse * len(_FIELDS)).astype(np.int32), len(_FIELDS) - 1)
    img = _FIELDS[idx]
    # Brightness variation and grain: texture that optical flow / KLT can lock on to.
    mid = _value_noise(rng, wh, ww, 24)[..., None]
    grain = rng.normal(0.0, 1.0, (wh, ww, 1)).astype(np.float32)
    grain = cv2.GaussianBlur(grain, (0, 0), 0.8)[..., None]
    img = img * (0.75 + 0.5 * mid) + 9.0 * grain
    img = np.clip(img, 0, 255).astype(np.uint8)
    # Houses: small roofs with a ridge line.
    for _ in range(int(wh * ww / 40000)):
        x, y = rng.uniform(0, ww), rng.uniform(0, wh)
        w, h = rng.uniform(18, 40), rng.uniform(14, 30)
        ang = rng.uniform(0, 180)
        roof = tuple(int(c) for c in rng.choice([(60, 70, 150), (120, 120, 125), (50, 80, 110), (150, 150, 160)]))
        rect = cv2.boxPoints(((x, y), (w, h), ang))
        cv2.fillPoly(img, [_poly(rect)], roof, cv2.LINE_AA, _SHIFT)
        cv2.line(img, tuple(int(v) for v in (rect[0] + rect[1]) / 2), tuple(int(v) for v in (rect[2] + rect[3]) / 2),
                 tuple(max(0, c - 35) for c in roof), 1, cv2.LINE_AA)
    # Roads with a centre line.
    for pts in roads:
        cv2.polylines(img, [_poly(pts)], False, _ROAD, int(road_width), cv2.LINE_AA, _SHIFT)
        cv2.polylines(img, [_poly(pts)], False, (200, 200, 200), 1, cv2.LINE_AA, _SHIFT)
    return img


def make_sequence(
    n_frames: int = 150,
    width: int = 640,
    height: int = 360,
    seed: int = 0,
    *,
    fps: float = 30.0,
    target_length: float | None = None,
    occlusion: bool = True,
    distractor: bool = True,
    stamp_index: bool = False,
) -> SyntheticSequence:
    """A drone-like sequence with exact ground truth (see the module docstring).

    ``target_length`` is the car's length in world pixels (default ``width / 11``; the camera
    descends so it grows by about 1.5x on screen). ``stamp_index`` draws the frame index as a
    binary strip in the top-left corner (:func:`read_frame_index` reads it back).
    """
    if n_frames < 1:
        raise InputError(f"n_frames must be >= 1, got {n_frames}")
    if width < 64 or height < 48:
        raise InputError(f"frame size must be at least 64x48, got {width}x{height}")
    rng = np.random.default_rng(seed)
    L = float(target_length) if target_length else width / 11.0
    Wc = L * 0.48
    # The road: a gentle S-curve across the world. The target drives it in the +x direction.
    # Travel is capped (long sequences just drive slower) so the world texture stays small:
    # 1280x720 -> at most about 7400x1500 pixels whatever the length.
    travel = min(max(2.5 * L, 0.011 * width * n_frames), 4.0 * width)  # world px over the sequence
    margin = 0.9 * max(width, height)  # covers the half-diagonal at the widest zoom + the offsets
    ww = int(travel + 2 * margin)
    wh = int(2.4 * max(height, width / 2))
    slope = rng.uniform(-1.0, 1.0) * 0.1 * wh / (travel + margin)
    amp = 0.04 * height
    phase = rng.uniform(0, 2 * math.pi)

    def road(u: float, lane: float) -> tuple[float, float, float]:
        """World ``(x, y, heading)`` at arc parameter ``u`` (world px along x), lane offset."""
        x0 = margin + u
        y0 = wh / 2 + (u - travel / 2) * slope + amp * math.sin(2 * math.pi * u / (travel + 1) + phase)
        dy = slope + amp * 2 * math.pi / (travel + 1) * math.cos(2 * math.pi * u / (travel + 1) + phase)
        h = math.atan2(dy, 1.0)
        return x0 - lane * math.sin(h), y0 + lane * math.cos(h), h

    road_width = 2.4 * Wc * 1.3
    lane = road_width / 4
    us = np.linspace(-margin, travel + margin, 200)
    road_pts = np.array([road(u, 0.0)[:2] for u in us])
    cross = np.array([[margin + travel * 0.3, 0.0], [margin + travel * 0.3 + 0.1 * wh, float(wh)]])
    world = _make_world(rng, wh, ww, [road_pts, cross], road_width)

    # Target speed varies smoothly (accelerates, slows for the tree, speeds up).
    t = np.arange(n_frames, dtype=np.float64)
    speed = 1.0 + 0.35 * np.sin(2 * math.pi * t / max(n_frames, 2) * 1.3 + rng.uniform(0, 6))
    u_target = np.concatenate([[0.0], np.cumsum(speed[:-1])]) * (travel / max(speed[:-1].sum(), 1e-9) if n_frames > 1 else 0.0)
    # The distractor drives the other way and passes the target around 40 % of the sequence.
    meet = 0.4 * (n_frames - 1)
    u_meet = float(np.interp(meet, t, u_target))
    u_distr = u_meet - (t - meet) * (travel / max(n_frames - 1, 1)) * 1.2

    # Tree over the near lane, where the target will be at ~70 % of the sequence; its radius
    # hides roughly half the car as it passes under the edge of the canopy.
    u_tree = float(np.interp(0.7 * (n_frames - 1), t, u_target))
    tx, ty, th = road(u_tree, lane + 0.44 * L)
    trees = [(tx, ty, 0.5 * L, (30, 75, 35))]
    trees.append((tx + 0.18 * L * math.cos(th), ty + 0.18 * L * math.sin(th) + 0.12 * L, 0.3 * L, (40, 95, 45)))
    if not occlusion:
        trees = []

    poses: list[_Pose] = []
    cars: list[tuple[np.ndarray, np.ndarray]] = []
    boxes: list[Box] = []
    occluded: list[bool] = []
    visible: list[float] = []
    dboxes: list[Box | None] = []
    ph = rng.uniform(0, 2 * math.pi, 4)
    for i in range(n_frames):
        f = i / max(n_frames - 1, 1)
        x, y, h = road(float(u_target[i]), lane)
        target = _car_corners(x, y, h, L, Wc)
        dx, dy, dh = road(float(u_distr[i]), -lane)
        dcar = _car_corners(dx, dy, dh + math.pi, L, Wc)
        if not distractor:
            dcar = dcar + 10 * ww  # far outside the world: never drawn in the frame
        # Camera: loose follow (offset wanders up to ~18 % of the frame), slight rotation, descent.
        scale = 1.0 + 0.5 * (0.5 - 0.5 * math.cos(math.pi * f))
        off_x = 0.18 * width / scale * math.sin(2 * math.pi * f * 0.9 + ph[0])
        off_y = 0.14 * height / scale * math.sin(2 * math.pi * f * 1.3 + ph[1])
        angle = math.radians(6.0) * math.sin(2 * math.pi * f * 0.7 + ph[2])
        pose = _Pose(x + off_x, y + off_y, angle, scale)
        m = pose.matrix(width, height)
        img_corners = _apply(m, target)
        box = _bounds(img_corners, width, height)
        if box is None:  # cannot happen with the follow camera; keep the guarantee explicit
            raise AssertionError(f"synthetic target left the frame at {i}")
        frac = _visible_fraction(img_corners, m, trees, width, height)
        poses.append(pose)
        cars.append((target, dcar))
        boxes.append(box)
        visible.append(frac)
        occluded.append(1.0 - frac >= OCCLUDED_FRACTION)
        dboxes.append(_bounds(_apply(m, dcar), width, height))
    return SyntheticSequence(width, height, float(fps), seed, boxes, occluded, visible, dboxes, stamp_index,
                             world, poses, cars, trees)


def _visible_fraction(corners: np.ndarray, m: np.ndarray, trees: list[_Tree], width: int, height: int) -> float:
    """Fraction of the target's rasterised pixels not under a tree (computed in its bbox)."""
    if not trees:
        return 1.0
    x1, y1 = np.floor(corners.min(axis=0)).astype(int) - 2
    x2, y2 = np.ceil(corners.max(axis=0)).astype(int) + 2
    x1, y1 = max(x1, 0), max(y1, 0)
    x2, y2 = min(x2, width), min(y2, height)
    shape = (y2 - y1, x2 - x1)
    shift = np.array([[1.0, 0.0, -x1], [0.0, 1.0, -y1]])
    car = np.zeros(shape, np.uint8)
    cv2.fillPoly(car, [_poly(corners - (x1, y1))], 255, cv2.LINE_8, _SHIFT)
    m_local = m.copy()
    m_local[:, 2] += shift[:, 2]
    tree = _tree_mask(shape, m_local, trees)
    n = int(np.count_nonzero(car))
    if n == 0:
        return 1.0
    return float(np.count_nonzero(car & ~tree)) / n


def make_turning(n_frames: int = 60, width: int = 320, height: int = 240, seed: int = 0, *, target_length: float = 40.0) -> SyntheticSequence:
    """A car that turns a quarter circle, from driving up the image (its box portrait) to
    driving right (landscape), as UAV123's car14 does: the box's aspect changes 1:2 -> 2:1
    while its area stays. The camera follows the car loosely, at a fixed height and angle;
    no look-alike, no tree. Exact ground truth as :func:`make_sequence`'s."""
    if n_frames < 2:
        raise InputError(f"n_frames must be >= 2, got {n_frames}")
    rng = np.random.default_rng(seed)
    L, Wc = float(target_length), 0.48 * float(target_length)
    radius = 3.0 * L
    margin = 0.9 * max(width, height)
    ww = wh = int(2 * margin + 2 * radius)
    ox, oy = margin + 2 * radius, margin + 2 * radius  # the arc's centre: the car starts below-left of it
    angles = np.linspace(math.pi, 1.5 * math.pi, 64)
    arc = np.stack([ox + radius * np.cos(angles), oy + radius * np.sin(angles)], axis=1)
    world = _make_world(rng, wh, ww, [arc], 2.4 * Wc * 1.3)
    ph = rng.uniform(0, 2 * math.pi, 2)
    poses, cars, boxes = [], [], []
    for i in range(n_frames):
        f = i / (n_frames - 1)
        a = math.pi + 0.5 * math.pi * (0.5 - 0.5 * math.cos(math.pi * f))  # eases in and out of the turn
        x, y = ox + radius * math.cos(a), oy + radius * math.sin(a)
        target = _car_corners(x, y, a + 0.5 * math.pi, L, Wc)  # heading: the arc's tangent
        pose = _Pose(x + 0.05 * width * math.sin(2 * math.pi * f + ph[0]), y + 0.05 * height * math.sin(2 * math.pi * f + ph[1]), 0.0, 1.0)
        box = _bounds(_apply(pose.matrix(width, height), target), width, height)
        if box is None:  # cannot happen with the follow camera; keep the guarantee explicit
            raise AssertionError(f"synthetic target left the frame at {i}")
        poses.append(pose)
        cars.append((target, target + 10 * ww))  # the look-alike far outside the world: never drawn
        boxes.append(box)
    return SyntheticSequence(width, height, 30.0, seed, boxes, [False] * n_frames, [1.0] * n_frames, [None] * n_frames, False, world, poses, cars, [])


def make_small(n_frames: int = 64, seed: int = 0, stamp_index: bool = False) -> SyntheticSequence:
    """The fast variant for tests: 320x240."""
    return make_sequence(n_frames, 320, 240, seed, stamp_index=stamp_index)


# --------------------------------------------------------------------------------------------
# A virtual camera over bigger frames: a target that leaves the view and comes back elsewhere
# --------------------------------------------------------------------------------------------
#: A target with less than this share of its box inside the view is absent (no box).
VISIBLE_FRACTION = 0.5


def pan_path(waypoints: Sequence[tuple[float, float]], frames_per_leg: Sequence[int]) -> list[tuple[int, int]]:
    """Integer view offsets moving linearly from waypoint to waypoint (``frames_per_leg[k]``
    frames from ``waypoints[k]`` to ``waypoints[k + 1]``, the last waypoint included once)."""
    if len(frames_per_leg) != len(waypoints) - 1 or any(n < 1 for n in frames_per_leg):
        raise InputError(f"pan_path: {len(waypoints)} waypoints need {len(waypoints) - 1} legs of >= 1 frame")
    out: list[tuple[int, int]] = []
    for (ax, ay), (bx, by), n in zip(waypoints, waypoints[1:], frames_per_leg):
        out += [(round(ax + (bx - ax) * k / n), round(ay + (by - ay) * k / n)) for k in range(n)]
    out.append((round(waypoints[-1][0]), round(waypoints[-1][1])))
    return out


def view_box(box: Box | None, offset: tuple[int, int], size: tuple[int, int]) -> Box | None:
    """``box`` (frame px) seen through a ``size`` (w, h) view whose top-left is at ``offset``:
    shifted and clipped to the view, or None when under ``VISIBLE_FRACTION`` of it is inside."""
    if box is None:
        return None
    b = Box(box.x - offset[0], box.y - offset[1], box.w, box.h)
    c = b.clipped(*size)
    if c.is_empty() or c.w * c.h < VISIBLE_FRACTION * b.w * b.h:
        return None
    return c


def crop_view(frame: np.ndarray, offset: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """The ``size`` (w, h) view of ``frame`` at ``offset`` (a copy; outside the frame: border replicated)."""
    w, h = size
    x, y = offset
    fh, fw = frame.shape[:2]
    a, b, c, d = max(0, x), max(0, y), min(fw, x + w), min(fh, y + h)
    roi = frame[b:d, a:c]
    if (a, b, c, d) != (x, y, x + w, y + h):
        roi = cv2.copyMakeBorder(roi, b - y, y + h - d, a - x, x + w - c, cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(roi)


def make_reentry(seed: int = 0) -> tuple[list[np.ndarray], list[Box | None]]:
    """A 320x240 view panning over a textured ground where a 30x30 target stands: the view
    moves off so the target leaves through the left edge (frame ~16), wanders for a while with
    the target out of sight, and comes down from above so the target re-enters through the top
    edge ~250 px right of where it left (frame ~44), then holds. Frames and exact boxes (None
    while under half of the target is in view). The target is at the same place on the ground
    throughout: only a tracker that moves its lost box with the camera looks there."""
    rng = np.random.default_rng(seed)
    ww, wh = 1400, 1000
    ground = (_value_noise(rng, wh, ww, 24)[..., None] * np.array([90.0, 140.0, 110.0]) + 40).astype(np.float32)
    ground += cv2.GaussianBlur(rng.normal(0, 1, (wh, ww)).astype(np.float32), (0, 0), 1.0)[..., None] * 12
    ground = np.clip(ground, 0, 255).astype(np.uint8)
    obj = cv2.GaussianBlur((rng.random((30, 30, 3)) * 255).astype(np.uint8), (0, 0), 2.0)
    obj = cv2.normalize(obj, None, 0, 255, cv2.NORM_MINMAX)
    obj[..., 2] = np.clip(obj[..., 2].astype(int) + 90, 0, 255).astype(np.uint8)  # reddish: its colour tells it apart
    tx, ty = 600, 500
    ground[ty : ty + 30, tx : tx + 30] = obj
    box = Box(float(tx), float(ty), 30.0, 30.0)
    view = (320, 240)
    # Target in the view at (160, 120) first; view offsets = target - its place in the view.
    path = pan_path([(tx - 145, ty - 105), (tx - 145, ty - 105), (tx + 40, ty - 105), (tx + 40, ty + 100),
                     (tx - 250, ty + 100), (tx - 250, ty - 60), (tx - 250, ty - 60)], [6, 12, 10, 12, 16, 14])
    frames = [crop_view(ground, o, view) for o in path]
    return frames, [view_box(box, o, view) for o in path]


# --------------------------------------------------------------------------------------------
# Frame-index code strip (random-access tests)
# --------------------------------------------------------------------------------------------
INDEX_BITS = 16
INDEX_CELL = 8


def stamp_frame_index(img: np.ndarray, i: int, bits: int = INDEX_BITS, cell: int = INDEX_CELL) -> np.ndarray:
    """Draw ``i`` into the top-left corner of ``img`` (in place) as a row of black/white cells.

    One start cell (white) then ``bits`` cells, most significant first. Cells are ``cell``
    pixels square so JPEG at any sane quality and half-size decoding keep them readable.
    """
    if not 0 <= i < 2**bits:
        raise InputError(f"frame index {i} does not fit in {bits} bits")
    need = (bits + 1) * cell
    if img.shape[1] < need or img.shape[0] < cell:
        raise InputError(f"image {img.shape[1]}x{img.shape[0]} too small for a {bits}-bit index strip")
    img[0:cell, 0:cell] = 255
    for b in range(bits):
        v = 255 if (i >> (bits - 1 - b)) & 1 else 0
        img[0:cell, (b + 1) * cell:(b + 2) * cell] = v
    return img


def read_frame_index(img: np.ndarray, bits: int = INDEX_BITS, cell: int = INDEX_CELL) -> int:
    """The index :func:`stamp_frame_index` drew; works on half-size frames too (auto-scaled).

    Raises ValueError when there is no strip (the start cell is not white).
    """
    grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    c = cell
    if float(grey[0:c, 0:c].mean()) < 200 and float(grey[0:c // 2, 0:c // 2].mean()) >= 200:
        c = cell // 2  # a half-size decode
    def centre(k: int) -> float:
        q = max(1, c // 4)
        return float(grey[q:c - q, k * c + q:(k + 1) * c - q].mean())
    if centre(0) < 200:
        raise ValueError("no frame-index strip in the top-left corner")
    value = 0
    for b in range(bits):
        value = (value << 1) | (1 if centre(b + 1) > 127 else 0)
    return value


def index_frames(n_frames: int, width: int = 320, height: int = 240, seed: int = 0) -> Iterator[np.ndarray]:
    """Cheap frames that carry their own index (a noise background + the strip): BGR uint8."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    for i in range(n_frames):
        img = np.roll(base, i * 3, axis=1).copy()
        yield stamp_frame_index(img, i)


# --------------------------------------------------------------------------------------------
# Writing sequences to disk
# --------------------------------------------------------------------------------------------
def write_video(frames: Iterator[np.ndarray] | Sequence[np.ndarray], path: Path | str, fps: float = 30.0,
                fourcc: str = "mp4v") -> int:
    """Write frames (BGR uint8, all the same size) to a video file; returns the frame count.

    The caller checks that it decodes back (codecs available differ between OpenCV builds).
    """
    path = Path(path)
    writer: cv2.VideoWriter | None = None
    n = 0
    try:
        for img in frames:
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
                if not writer.isOpened():
                    raise SourceError(f"{path}: cannot open a {fourcc} video writer")
            writer.write(img)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


def write_folder(frames: Iterator[np.ndarray] | Sequence[np.ndarray], folder: Path | str, ext: str = ".png",
                 digits: int = 6, start: int = 1, quality: int = 95) -> int:
    """Write frames as ``000001.png``... (UAV123 style: 1-based names); returns the count."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext.lower() in (".jpg", ".jpeg") else []
    n = 0
    for n, img in enumerate(frames, start=1):
        p = folder / f"{n - 1 + start:0{digits}d}{ext}"
        if not cv2.imwrite(str(p), img, params):
            raise SourceError(f"{p}: cannot write image")
    return n
