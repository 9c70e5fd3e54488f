"""The ``hybrid`` engine: DroTrack on every frame, NanoTrack where DroTrack is unsure.

DroTrack (cheap, with a confidence that knows when it is in trouble) runs on every frame.
NanoTrack (learned, robust, ~2x DroTrack's cost per frame) is consulted

* on every frame where DroTrack is uncertain or lost, or below ``consult_below``;
* every ``check_every`` frames anyway (verification of a confident DroTrack);
* for ``follow_up`` frames after it disagreed or took over.

NanoTrack is not stepped on the frames in between; before a consultation that follows a
gap it is re-initialised on the previous frame's output box (a cv2 init costs a third of
an update), so its template is the last box the hybrid stood by. Consultations on
consecutive frames keep stepping the same instance: while DroTrack is in trouble NanoTrack
tracks on its own from the last good template.

Where the two disagree (IoU < ``agree_iou``) the output's confidence drops with the
disagreement (a reviewer should look), and NanoTrack's box is taken when DroTrack is not
confident and NanoTrack's score is at least ``takeover_score``; then DroTrack is
re-initialised on it (re-detection). Every frame's diagnostics carry a ``hybrid`` section
(consulted, NanoTrack's score and box, the IoU, which box was output and why) that the
review queue reads.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DroTrackParams
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.tracker.corners import color_hist, hist_similarity
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult, _Diag
from drotrack_annotate.tracker.drotrack import DroTrack
from drotrack_annotate.tracker.nano import NanoStep, nano_box, nano_factory
from drotrack_annotate.types import Box, TrackStatus


@dataclass(frozen=True)
class HybridParams:
    """When NanoTrack is consulted and how the two are combined."""

    check_every: int = 3  # frames between verifications of a confident DroTrack (0 = never)
    consult_below: float = 0.6  # DroTrack confidence under which NanoTrack is consulted
    follow_up: int = 3  # frames NanoTrack stays consulted after a disagreement or a takeover
    agree_iou: float = 0.5  # the two boxes agree at this IoU or more
    takeover_score: float = 0.6  # NanoTrack score needed to replace an unsure DroTrack's box
    override_score: float = 0.85  # ... and to replace a *confident* DroTrack's box it disagrees with
    lost_score: float = 0.3  # below this NanoTrack's box is not offered when DroTrack is lost
    # True: before a consultation after a gap, NanoTrack is re-initialised on the previous
    # output (it checks one step of DroTrack's). False: it tracks on its own between
    # consultations, from its own template, so it can see DroTrack drift away slowly; it is
    # re-initialised only where it lost the target itself while DroTrack is confident.
    resync: bool = False
    # True: NanoTrack sees the frame translated by DroTrack's motion since its own last step,
    # so the target is where NanoTrack's search expects it even after a gap of frames.
    compensate: bool = True
    # ... but only by a motion a target can make: at most this many box diagonals per frame
    # since NanoTrack's last step (a DroTrack that jumped onto background must not drag
    # NanoTrack's search there too).
    max_motion: float = 1.0
    agree_blend: float = 0.0  # where they agree, the output moves this far from DroTrack's box to NanoTrack's

    def __post_init__(self) -> None:
        for name in ("consult_below", "agree_iou", "takeover_score", "override_score", "lost_score"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise InputError(f"parameter hybrid.{name}={v!r}: must be in [0, 1]")
        for name in ("check_every", "follow_up"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise InputError(f"parameter hybrid.{name}={v!r}: must be an integer >= 0")


@dataclass(frozen=True)
class HybridDiagnostics(_Diag):
    """How the hybrid decided on one frame."""

    consulted: bool = False
    why: str = ""  # why NanoTrack was consulted ("drotrack lost", "periodic check", ...)
    synced: bool = False  # NanoTrack was re-initialised on the previous output first
    nano_score: float = float("nan")
    nano_box: list[float] = field(default_factory=list)
    drotrack_confidence: float = float("nan")
    drotrack_status: str = ""
    iou: float = float("nan")  # DroTrack's box vs NanoTrack's (NaN when either has none)
    source: str = "drotrack"  # whose box was output: drotrack | nano | none
    decision: str = ""  # "agree", "disagree: kept drotrack", "nano took over", ...
    reinit: bool = False  # DroTrack was re-initialised on NanoTrack's box
    # Colour histogram of the output box against the *initial* box's (the reviewer's): it
    # survives DroTrack's re-initialisations, which re-make DroTrack's own template.
    ref_hist: float = float("nan")
    ms_nano: float = 0.0


@dataclass(frozen=True)
class HybridFrameDiagnostics(FrameDiagnostics):
    hybrid: HybridDiagnostics = field(default_factory=HybridDiagnostics)


def _box_hist(frame: np.ndarray, box: Box) -> np.ndarray | None:
    h, w = frame.shape[:2]
    x0, y0 = max(0, int(box.x)), max(0, int(box.y))
    x1, y1 = min(w, int(np.ceil(box.x2))), min(h, int(np.ceil(box.y2)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return color_hist(frame[y0:y1, x0:x1], 8)


def shifted(frame: np.ndarray, sx: int, sy: int) -> np.ndarray:
    """``frame`` moved by ``(-sx, -sy)``: pixel ``(x, y)`` of the result is ``(x + sx, y + sy)``
    of ``frame``; black where that falls outside."""
    h, w = frame.shape[:2]
    out = np.zeros_like(frame)
    x0, x1 = max(0, -sx), min(w, w - sx)
    y0, y1 = max(0, -sy), min(h, h - sy)
    if x0 < x1 and y0 < y1:
        out[y0:y1, x0:x1] = frame[y0 + sy:y1 + sy, x0 + sx:x1 + sx]
    return out


def _with_hybrid(d: FrameDiagnostics, h: HybridDiagnostics, extra_ms: float) -> HybridFrameDiagnostics:
    base = {f.name: getattr(d, f.name) for f in dataclasses.fields(FrameDiagnostics)}
    base["timing"] = dataclasses.replace(d.timing, total=d.timing.total + extra_ms)
    return HybridFrameDiagnostics(**base, hybrid=h)


class HybridEngine:
    """DroTrack verified and re-detected by NanoTrack (module docstring)."""

    name = "hybrid"

    def __init__(self, params: DroTrackParams | None = None, weights: str | Path | None = None,
                 nano_dir: Path | str | None = None, hybrid: HybridParams | None = None) -> None:
        self._nano = NanoStep(nano_factory(nano_dir))  # models first: a missing file fails before torch loads
        self._dt = DroTrack(params, weights)
        self.params = self._dt.params
        self.hp = hybrid or HybridParams()
        self._prev: tuple[np.ndarray, Box | None] | None = None
        self._synced = False
        self._since_check = 0
        self._follow = 0
        self._shift = (0, 0)  # NanoTrack's coordinates = image coordinates - shift (compensate)
        self._nano_at: Box | None = None  # NanoTrack's own last box, in its coordinates
        self._nano_gap = 0  # frames since NanoTrack's last step
        self._ref: np.ndarray | None = None  # the initial box's colour histogram

    @property
    def cnn_available(self) -> bool:
        return self._dt.cnn_available

    @property
    def cnn_status(self) -> str:
        return self._dt.cnn_status

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        res = self._dt.init(frame, box)
        t0 = time.perf_counter()
        self._nano.init(frame, box)
        self._shift, self._nano_at, self._nano_gap = (0, 0), box, 0
        self._ref = _box_hist(frame, box)
        ms = (time.perf_counter() - t0) * 1000.0
        self._synced = True
        self._since_check = 0
        self._follow = 0
        self._prev = (frame, res.box)
        h = HybridDiagnostics(consulted=True, why="init", nano_score=1.0, nano_box=list(box.as_tuple()), source="drotrack", ms_nano=ms)
        return FrameResult(res.box, res.status, res.confidence, _with_hybrid(res.diagnostics, h, ms))

    def _why(self, d: FrameResult) -> str:
        hp = self.hp
        if d.status is TrackStatus.LOST or d.box is None:
            return "drotrack lost"
        if d.status is TrackStatus.UNCERTAIN:
            return "drotrack uncertain"
        if d.confidence < hp.consult_below:
            return f"drotrack confidence {d.confidence:.2f}"
        if self._follow > 0:
            return "follow-up"
        if hp.check_every and self._since_check + 1 >= hp.check_every:
            return "periodic check"
        return ""

    def update(self, frame: np.ndarray) -> FrameResult:
        if self._prev is None:
            raise InputError("hybrid: update() before init()")
        hp = self.hp
        d = self._dt.update(frame)
        self._nano_gap += 1
        why = self._why(d)
        if not why:
            self._synced = False
            self._since_check += 1
            self._prev = (frame, d.box)
            h = HybridDiagnostics(drotrack_confidence=d.confidence, drotrack_status=d.status.value, source="drotrack" if d.box else "none")
            return FrameResult(d.box, d.status, d.confidence, _with_hybrid(d.diagnostics, h, 0.0))

        t0 = time.perf_counter()
        synced = False
        prev_frame, prev_box = self._prev
        if self.hp.resync and not self._synced and prev_box is not None:
            self._nano.init(prev_frame, prev_box)
            self._shift, self._nano_at = (0, 0), prev_box
            synced = True
        if hp.compensate and d.box is not None and self._nano_at is not None:
            at = self._nano_at
            moved = float(np.hypot(d.box.cx - (at.cx + self._shift[0]), d.box.cy - (at.cy + self._shift[1])))
            if moved <= hp.max_motion * self._nano_gap * float(np.hypot(at.w, at.h)):
                self._shift = (int(round(d.box.cx - at.cx)), int(round(d.box.cy - at.cy)))
        sx, sy = self._shift
        self._nano_gap = 0
        n = self._nano.update(shifted(frame, sx, sy) if (sx or sy) else frame)
        if n.box:
            self._nano_at = Box(*n.box)
            n = dataclasses.replace(n, box=[n.box[0] + sx, n.box[1] + sy, n.box[2], n.box[3]])
        nb = nano_box(n, frame.shape[1], frame.shape[0])
        self._synced = True
        self._since_check = 0
        self._follow = max(0, self._follow - 1)
        iou = box_iou(d.box, nb) if d.box is not None and nb is not None else float("nan")

        box, status, conf, source, decision, reinit = d.box, d.status, d.confidence, "drotrack", "", False
        if d.box is None:
            if nb is not None and n.score >= hp.lost_score:
                box, source, reinit = nb, "nano", n.score >= hp.takeover_score
                conf = n.score * 0.7  # DroTrack saw nothing there: a re-detection to confirm
                status = TrackStatus.UNCERTAIN if conf < 0.5 else TrackStatus.TRACKING
                decision = "nano re-detected" if reinit else "nano's box (drotrack lost)"
                self._follow = hp.follow_up
            else:
                decision = "both lost"
                source = "none"
        elif nb is None:
            decision = "nano gave no box"
            conf = d.confidence * 0.8
        elif iou >= hp.agree_iou:
            decision = "agree"
            if hp.agree_blend > 0:
                t = hp.agree_blend * n.score
                box = Box(d.box.x + (nb.x - d.box.x) * t, d.box.y + (nb.y - d.box.y) * t, d.box.w + (nb.w - d.box.w) * t, d.box.h + (nb.h - d.box.h) * t)
            # Two trackers on the same box: more trust, in proportion to NanoTrack's score.
            conf = d.confidence + (1.0 - d.confidence) * 0.5 * n.score * iou
            if status is TrackStatus.UNCERTAIN and conf >= 0.5:
                status = TrackStatus.TRACKING
        else:
            unsure = d.status is not TrackStatus.TRACKING or d.confidence < hp.consult_below
            need = hp.takeover_score if unsure else hp.override_score
            self._follow = hp.follow_up
            # The disagreement itself lowers the confidence: one of the two is wrong.
            penalty = 1.0 - (hp.agree_iou - iou) / hp.agree_iou * 0.6
            if n.score >= need:
                box, source, reinit = nb, "nano", True
                conf = n.score * penalty
                decision = "nano took over"
            else:
                conf = d.confidence * penalty
                decision = "disagree: kept drotrack"
            status = TrackStatus.UNCERTAIN if conf < 0.5 else TrackStatus.TRACKING
        if reinit and box is not None:
            self._dt.init(frame, box)
        elif (not hp.resync and d.box is not None and d.status is TrackStatus.TRACKING and d.confidence >= hp.consult_below
              and (nb is None or n.score < hp.lost_score)):
            self._nano.init(frame, d.box)  # NanoTrack lost it, DroTrack did not: start it again there
            self._shift, self._nano_at = (0, 0), d.box
            synced = True
        ref = float("nan")
        if box is not None and self._ref is not None:
            cur = _box_hist(frame, box)
            ref = hist_similarity(self._ref, cur) if cur is not None else float("nan")
        ms = (time.perf_counter() - t0) * 1000.0
        self._prev = (frame, box)
        h = HybridDiagnostics(
            consulted=True, why=why, synced=synced, nano_score=n.score, nano_box=list(n.box), drotrack_confidence=d.confidence,
            drotrack_status=d.status.value, iou=iou, source=source, decision=decision, reinit=reinit, ref_hist=ref, ms_nano=ms,
        )
        return FrameResult(box, status if box is not None else TrackStatus.LOST, float(min(max(conf, 0.0), 1.0)),
                           _with_hybrid(d.diagnostics, h, ms))

