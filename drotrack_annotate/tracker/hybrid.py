"""The ``hybrid`` engine: DroTrack on every frame, NanoTrack's search where DroTrack is unsure.

DroTrack (cheap, with a confidence that knows when it is in trouble) runs on every frame.
NanoTrack's two nets, run by hand (:mod:`.nanosearch`), hold the template of the reviewer's
box (encoded once per ``init``) and are asked one question on chosen frames: is the target
at DroTrack's box? A search is made

* on every frame where DroTrack is lost;
* every ``unsure_every`` frames while DroTrack is uncertain or below ``consult_below``;
* every ``check_every`` frames anyway (verification of a confident DroTrack), spaced out up
  to ``max_check_every`` while the drift measured between checks costs a large box little
  IoU (``drift_budget``);
* on the ``follow_up`` frames after they disagreed or NanoTrack took over.

The search is centred on DroTrack's box (or, DroTrack lost, on the last box the hybrid stood
by, over a crop that widens by ``reach_step`` per lost frame up to ``max_reach``: re-detection)
with the template fixed, so a gap of frames between two consultations costs nothing and
NanoTrack never drifts on its own. On the frames in between NanoTrack is not run at all. A
confident DroTrack's box (of ``check_cells_from`` px a side or more) is verified on a smaller
search (``check_cells``: a 191 px crop instead of 255 at the same scale, a 12x12 score map,
about 0.55x the nets' cost; :func:`.nanosearch.head_for`).

Where the two agree (IoU >= ``agree_iou``) the output is DroTrack's box and the confidence
rises with NanoTrack's score; it falls with a look-alike peak in NanoTrack's score map and with
the two boxes' non-overlap (the verdict is scaled by their IoU). Where they disagree the
confidence falls with the disagreement (a reviewer should look), and NanoTrack's box is taken, DroTrack re-initialised on it, when
NanoTrack's score is at least ``takeover_score`` (``override_score`` against a confident
DroTrack). A NanoTrack box that jumped more than ``max_jump`` target sides from where the
hybrid's box was heading, while DroTrack's moved on smoothly and the score map has shown a
look-alike, is the look-alike (Gull2's second gull): DroTrack's box is kept, and so is it while
NanoTrack keeps finding that look-alike. The verdict of the last consultation carries over
to the frames until the next (``trust``), so a clip's unverified frames after a doubtful
check rank above those after a clean one. Every frame's diagnostics carry a ``hybrid`` section (consulted, why, NanoTrack's
score, peak and distractor, the IoU, which box was output and why, the target's colour and
edges spilling past the output box, DroTrack's colour figure against this run's usual level,
and the box's expected error in px) that the review queue reads.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DroTrackParams
from drotrack_annotate.review_queue import box_iou, shifted_iou
from drotrack_annotate.tracker.corners import hist_similarity
from drotrack_annotate.tracker import extent
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult, _Diag
from drotrack_annotate.tracker.drotrack import DroTrack
from drotrack_annotate.tracker.nano import box_hist, in_frame, load_nets, nano_confidence
from drotrack_annotate.tracker.nanosearch import SCORE_SIZE, SearchResult, Template
from drotrack_annotate.types import Box, TrackStatus


@dataclass(frozen=True)
class HybridParams:
    """When NanoTrack is consulted and how the two are combined."""

    check_every: int = 3  # frames between verifications of a confident DroTrack (0 = never)
    consult_below: float = 0.6  # DroTrack confidence under which it counts as unsure ...
    unsure_every: int = 2  # ... and is verified every this many frames (a lost DroTrack: every frame)
    follow_up: int = 2  # frames NanoTrack stays consulted after a disagreement or a takeover
    agree_iou: float = 0.5  # the two boxes agree at this IoU or more
    takeover_score: float = 0.6  # NanoTrack score needed to replace an unsure DroTrack's box
    override_score: float = 0.85  # ... and to replace a *confident* DroTrack's box it disagrees with
    lost_score: float = 0.3  # below this NanoTrack's box is not offered when DroTrack is lost
    reach_step: float = 0.25  # DroTrack lost: the search crop widens by this per lost frame ...
    # ... up to this many times the tracking crop: a wider crop shrinks the target below the
    # scale NanoTrack was trained at, and it finds less (tests/test_nanosearch.py).
    max_reach: float = 1.5
    redetect_window: float = 0.2  # Hanning window weight of a widened search (appearance first)
    check_window: float = 0.455  # ... and of a verification at DroTrack's place (NanoTrack's own: 0.455)
    colour_margin: float = 0.1  # NanoTrack's box may look this much less like the target than DroTrack's and still take over
    # NanoTrack's box that jumped this many target sides from where the hybrid's box was
    # heading, while DroTrack's moved on smoothly (under ``smooth_jump``), is a look-alike it
    # jumped to: DroTrack's box is kept, the confidence falls (0 = off).
    max_jump: float = 1.0
    smooth_jump: float = 0.3
    # ... and only where the score map has shown a look-alike (a second peak this high) on one
    # of the last three consultations, this one included (0 = whatever the map showed).
    lookalike_peak: float = 0.7
    # The spill/edge signals (tracker/extent.py: the target past the box) measured on the box
    # the hybrid outputs, for the queue: DroTrack's own are about DroTrack's box, whose size
    # the hybrid replaces by NanoTrack's.
    output_extent: bool = True
    # A confident DroTrack is verified on a smaller search (a check_cells x check_cells score
    # map of NanoTrack's 16, the crop 127 + 16 px per cell beyond 8, at the same scale: 191 px
    # for 12): the target is expected near its centre, and the backbone's cost falls with the
    # crop's area (nanosearch.head_for). Re-detection always searches the full map.
    check_cells: int = 12
    # ... for a target of this side (px, sqrt of the area) or more: a smaller one's exemplar is
    # mostly context, and on the smaller map its checks came to agree with a DroTrack drifting
    # off it by a few px (truck4_1's 11x8 px truck: AUC 0.55 -> 0.04); the full map holds it.
    check_cells_from: float = 24.0
    # The verdict of a check (the confidence, carried to the frames until the next): NanoTrack's
    # score less ``verdict_lookalike`` per unit of the map's second peak above 0.5 (the `nano`
    # preset's 0.5: a second peak of 1.0 costs half the score; at 2.0 it costs all of it: on
    # the 6-20 px targets, where a failure is a box a few px off, a map with a second peak is
    # a map that does not pin the box) ...
    verdict_lookalike: float = 2.0
    # ... times the IoU of the two trackers' boxes (``verdict_overlap``; off: times
    # min(1, 0.5 + IoU), which no overlap of 0.5 or more lowers): two boxes that agree at 0.6
    # say less than two at 0.95.
    verdict_overlap: bool = True
    # The output box's colour spill (the target's colour past it: a box too small) goes to the
    # review queue (``spill_to_queue``), and so does the colour histogram against the
    # reviewer's box and DroTrack's template (``hist_to_queue``). Off, the hybrid's diagnostics
    # tell the queue to leave it out (``queue_spill`` / ``queue_hist``; the spill is then not
    # measured at all, nor its colour model built at init); the edges, the verdict
    # (whose colour term stays) and the disagreement still rank. Alone, on the five clips with
    # failures, the spill ranked them at AUROC 0.41 / 0.51 / 0.53 on Gull2 / truck4_1 /
    # wakeboard4 (the gull's wings spread past any box on its right frames), the histogram at
    # 0.26 / 0.31 / 0.32: in the hybrid NanoTrack's score is the appearance check. The spill
    # left out ranks better on four of the five (FAILURES.md, seventh round); the histogram
    # left out as well, on three only: it stays in.
    spill_to_queue: bool = False
    hist_to_queue: bool = True
    # The queue's colour figure (``hist_relative``): DroTrack's own histogram similarity to its
    # template, only where the output box is DroTrack's, over its running median in this run
    # (capped at 1; ``HybridDiagnostics.appearance``), instead of the lowest of DroTrack's and
    # the reviewer's-box histogram. The two alternated frame by frame (the reviewer's box on
    # the checks whose box is NanoTrack's, 0.3-0.5 on truck4_1, DroTrack's 0.8-0.9 between),
    # and a target whose colours never match well (Gull2's grey gull, 0.05-0.1 on its right
    # frames) queued every frame: measured against what this target's boxes usually score, a
    # drop says more than the level. Better on all five clips with failures (FAILURES.md,
    # eighth round).
    hist_relative: bool = True
    # The box's expected error in px for the queue (``px_error``; 0 = not reported): this floor
    # (annotation and either tracker's pixel: a pixel off is IoU 0.8 on an 8 px box, 0.99 on a
    # 150 px one) plus how far NanoTrack's offset from DroTrack moved between the last two
    # checks (DroTrack's drift over the gap, in px). The queue turns it into the IoU the box
    # would lose at that error (review_queue.shifted_iou): comparable across target sizes.
    px_floor: float = 1.5
    # The periodic check's spacing from the drift it is there to catch (``drift_budget``; 0 =
    # off: every ``check_every`` frames). After a check that agreed with a confident DroTrack,
    # the next is put off one frame at a time, up to ``max_check_every``, while the drift
    # measured between the last two checks (the change of NanoTrack's offset from DroTrack, px
    # per frame, NanoTrack's own jitter included) would cost the box at most this much IoU over
    # the longer gap (review_queue.shifted_iou): a 150 px boat drifting a pixel a frame loses
    # 0.02 over 3 frames, an 11 px truck 0.5. The error counted is ``drift_floor`` px (either
    # tracker's and the annotation's pixel and a half, as ``px_floor``) plus the drift over the
    # gap: one pair of checks that happened to agree to a tenth of a pixel is no measured rate
    # (without the floor truck4_1's checks spread out and its AUC fell 0.57 -> 0.32). Any other
    # check (disagreement, an unsure DroTrack) brings the spacing back to ``check_every``.
    drift_budget: float = 0.1
    drift_floor: float = 1.5
    max_check_every: int = 8

    # Whether that px term counts toward a run of suspicious frames (review_queue's "failure
    # starts": the first frame of a run is raised to lead it; off: it still ranks the frames).
    # Counted, it pulled car14's run start back to a right frame 9 before the car leaves the
    # view, and the reviewer drew 4 boxes more (off: 84 -> 29 frames looked at, 7 -> 3
    # corrections); but off, wakeboard10's queue AUROC fell 0.833 -> 0.813 and its review took
    # 81 -> 118 looks: kept on (FAILURES.md, ninth round).
    px_in_runs: bool = True
    # Whether a run of suspicious frames that starts on the frame after a drawn box is raised
    # to lead the queue ("failure starts"). Off: its frames rank by their own scores. The
    # hybrid restarted on that box a frame before, so the run's first frame is its likeliest
    # right one: on truck4_1 (its 11x8 px box suspicious on nearly every frame) such starts
    # were right on every look the simulated reviewer spent on them. Off: fewer looks on all
    # five clips with failures, the same boxes drawn (FAILURES.md, ninth round).
    lead_after_key: bool = False

    def __post_init__(self) -> None:
        for name in ("drift_budget", "lookalike_peak", "consult_below", "agree_iou", "takeover_score", "override_score", "lost_score", "redetect_window", "check_window", "colour_margin"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise InputError(f"parameter hybrid.{name}={v!r}: must be in [0, 1]")
        for name in ("check_every", "unsure_every", "follow_up", "max_check_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise InputError(f"parameter hybrid.{name}={v!r}: must be an integer >= 0")
        if not isinstance(self.check_cells, int) or isinstance(self.check_cells, bool) or not 9 <= self.check_cells <= 16:
            raise InputError(f"parameter hybrid.check_cells={self.check_cells!r}: must be an integer in [9, 16]")
        for name in ("output_extent", "verdict_overlap", "spill_to_queue", "hist_to_queue", "hist_relative", "px_in_runs", "lead_after_key"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"parameter hybrid.{name}={getattr(self, name)!r}: must be true or false")
        for name in ("max_jump", "smooth_jump", "check_cells_from", "verdict_lookalike", "px_floor", "drift_floor"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1000.0:
                raise InputError(f"parameter hybrid.{name}={v!r}: must be a number in [0, 1000]")
        if not 0.0 <= self.reach_step <= 10.0 or not 1.0 <= self.max_reach <= 10.0:
            raise InputError(f"parameter hybrid.reach_step/max_reach={self.reach_step!r}/{self.max_reach!r}: need 0..10 and 1..10")


@dataclass(frozen=True)
class HybridDiagnostics(_Diag):
    """How the hybrid decided on one frame."""

    consulted: bool = False
    why: str = ""  # why NanoTrack was consulted ("drotrack lost", "periodic check", ...)
    reach: float = 1.0  # the search crop's size against a tracking search (> 1: re-detection)
    nano_score: float = float("nan")  # NanoTrack's score at its chosen cell, [0, 1]
    nano_peak: float = float("nan")  # the score map's maximum
    nano_second: float = float("nan")  # the best score away from the chosen cell (a look-alike)
    nano_box: list[float] = field(default_factory=list)
    drotrack_box: list[float] = field(default_factory=list)  # DroTrack's own box (before the hybrid placed it)
    # How far NanoTrack's / DroTrack's box lies from where the hybrid's last box was heading
    # (its centre moved on by its velocity), in target sides (sqrt of the area): a jump.
    nano_jump: float = float("nan")
    drotrack_jump: float = float("nan")
    drotrack_confidence: float = float("nan")
    drotrack_status: str = ""
    iou: float = float("nan")  # DroTrack's box vs NanoTrack's (NaN when either has none)
    source: str = "drotrack"  # whose box was output: drotrack | nano | none
    decision: str = ""  # "agree", "disagree: kept drotrack", "nano took over", ...
    reinit: bool = False  # DroTrack was re-initialised on NanoTrack's box
    trust: float = 1.0  # the last consultation's verdict, carried to the frames after it
    # Colour histogram of the output box against the *initial* box's (the reviewer's): it
    # survives DroTrack's re-initialisations, which re-make DroTrack's own template.
    ref_hist: float = float("nan")
    # The target's colour / edges in the output box's ring over inside it (extent.py): ~1 and
    # more where the target spills past the box (NaN when not measured).
    spill: float = float("nan")
    edges: float = float("nan")
    # False: the queue leaves this frame's colour spill / histogram out (``HybridParams.spill_to_queue``,
    # ``hist_to_queue``).
    queue_spill: bool = True
    queue_hist: bool = True
    # ``HybridParams.hist_relative``: the colour figure the queue reads (DroTrack's histogram
    # over its running median, capped at 1; NaN where the output box is NanoTrack's).
    queue_hist_relative: bool = False
    appearance: float = float("nan")
    # The output box's expected error in px (``HybridParams.px_floor`` plus the last checks'
    # offset change; NaN when not reported).
    px_error: float = float("nan")
    # ``HybridParams.px_in_runs``: False, the queue leaves the px term out of the score that
    # decides whether the frame belongs to a run of suspicious frames.
    px_in_runs: bool = True
    # ``HybridParams.lead_after_key``: False, a run that starts right after a drawn box is not
    # raised to lead the queue.
    lead_after_key: bool = True
    ms_nano: float = 0.0


@dataclass(frozen=True)
class HybridFrameDiagnostics(FrameDiagnostics):
    hybrid: HybridDiagnostics = field(default_factory=HybridDiagnostics)


def _with_hybrid(d: FrameDiagnostics, h: HybridDiagnostics, extra_ms: float) -> HybridFrameDiagnostics:
    base = {f.name: getattr(d, f.name) for f in dataclasses.fields(FrameDiagnostics)}
    base["timing"] = dataclasses.replace(d.timing, total=d.timing.total + extra_ms)
    return HybridFrameDiagnostics(**base, hybrid=h)


def search_confidence(r: SearchResult) -> float:
    """How much a search's box is to be believed: its score, less a look-alike's pull
    (a second peak as high as the chosen one means either could be the target)."""
    return float(max(0.0, r.score - 0.5 * max(0.0, r.second - 0.5 * r.score)))


class HybridEngine:
    """DroTrack verified and re-detected by NanoTrack's search (module docstring)."""

    name = "hybrid"

    def __init__(self, params: DroTrackParams | None = None, weights: str | Path | None = None,
                 nano_dir: Path | str | None = None, hybrid: HybridParams | None = None, *,
                 fps: float | None = None) -> None:
        self._nets = load_nets(nano_dir)  # models first: a missing file fails before torch loads
        # The frame rate goes to the DroTrack inside (its frame-counted constants, ``rate``); the
        # hybrid's own schedule (check_every, ...) stays in frames: NanoTrack's cost is per call.
        self._dt = DroTrack(params, weights, fps=fps)
        self.params = self._dt.params
        self.hp = hybrid or HybridParams()
        self._queue_signals = True
        self.queue_signals = True  # (the setter: DroTrack's own spill/edges off, below)
        self._tmpl: Template | None = None
        self._last: Box | None = None  # the last box the hybrid output
        self._size: tuple[float, float] = (1.0, 1.0)  # NanoTrack's own estimate of the target's size
        self._offset = (0.0, 0.0)  # NanoTrack's centre minus DroTrack's at the last agreement
        self._size_at = 0  # the frame NanoTrack last measured the size on
        self._vel = (0.0, 0.0)  # the output box's recent motion, px per frame
        self._since_check = 0
        self._follow = 0
        self._lost_for = 0  # consecutive frames without a box
        self._trust = 1.0  # the last check's verdict (the confidence of the frames after it)
        self._level = 1.0  # NanoTrack's running score level
        self._ref: np.ndarray | None = None  # the initial box's colour histogram
        self._lik: np.ndarray | None = None  # the initial box's target likelihood per colour (extent.py)
        self._decoy: Box | None = None  # where NanoTrack last jumped to a look-alike ...
        self._decoy_at = 0  # ... and on which frame
        self._seconds: list[float] = []  # the score map's look-alike peak on the last consultations
        self._hists: list[float] = []  # DroTrack's histogram similarity on this run's DroTrack boxes, sorted
        self._nano_off: tuple[float, float] | None = None  # NanoTrack's centre minus DroTrack's at the last check
        self._off_moved = 0.0  # how far that offset moved between the last two checks (px)
        self._off_at = 0  # the frame of the last such check
        self._off_gap = 1  # frames between the last two such checks
        self._gap = self.hp.check_every  # frames to the next periodic check (``drift_budget``)
        self.consulted_frames: list[int] = []  # frames (since init) NanoTrack was run on
        self._f = 0

    @property
    def queue_signals(self) -> bool:
        """Whether the review queue's box-extent signals are measured (``DroTrack.queue_signals``:
        ``track`` writing only boxes sets it False; every box, status and confidence is the same)."""
        return self._queue_signals

    @queue_signals.setter
    def queue_signals(self, on: bool) -> None:
        self._queue_signals = bool(on)
        # With ``output_extent`` the queue reads the hybrid's spill/edges of its output box in
        # place of DroTrack's (review_queue.diagnostic_signals), so DroTrack's own, on a box the
        # hybrid does not output, are never read: 2-4 ms a frame of work for nothing (~7 % of
        # the hybrid's time on car14 / truck4_1 / wakeboard4). Without this property the CLI's
        # ``track`` could not switch the hybrid's off either, as it does DroTrack's.
        self._dt.queue_signals = self._queue_signals and not self.hp.output_extent

    @property
    def overlap(self) -> bool:
        """Whether the DroTrack inside runs its correlation filter beside LK on a second thread
        (``DroTrack.overlap``; ``run.track_sequence`` sets it where a second core is free). Its
        detection ends inside DroTrack's own ``update``, before NanoTrack runs, so the two never
        compete for the cores, and every box is the same either way."""
        return self._dt.overlap

    @overlap.setter
    def overlap(self, on: bool) -> None:
        self._dt.overlap = bool(on)

    def end_overlap(self) -> None:
        self._dt.end_overlap()

    @property
    def worker_cpu_s(self) -> float:
        """CPU seconds the overlap's thread spent (``DroTrack.worker_cpu_s``)."""
        return self._dt.worker_cpu_s

    @property
    def cnn_available(self) -> bool:
        return self._dt.cnn_available

    @property
    def cnn_status(self) -> str:
        return self._dt.cnn_status

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        res = self._dt.init(frame, box)
        t0 = time.perf_counter()
        self._tmpl = self._nets.template(frame, box)
        self._ref = box_hist(frame, box)
        # The colour model behind the spill: not built where the queue is not to read the spill.
        self._lik = (extent.target_likelihood(frame, box)
                     if self.hp.output_extent and self.hp.spill_to_queue and self._queue_signals else None)
        ms = (time.perf_counter() - t0) * 1000.0
        self._last, self._since_check, self._follow, self._lost_for, self._trust, self._f = res.box, 0, 0, 0, 1.0, 0
        self._level = 1.0
        self._decoy, self._decoy_at, self._seconds = None, 0, []
        self._hists, self._nano_off, self._off_moved = [], None, 0.0
        self._off_at, self._off_gap, self._gap = 0, 1, self.hp.check_every
        self._size, self._offset, self._size_at, self._vel = (box.w, box.h), (0.0, 0.0), 0, (0.0, 0.0)
        self.consulted_frames = []
        h = HybridDiagnostics(consulted=True, why="init", nano_score=1.0, nano_box=list(box.as_tuple()), source="drotrack", ms_nano=ms,
                              queue_spill=self.hp.spill_to_queue, queue_hist=self.hp.hist_to_queue)
        return FrameResult(res.box, res.status, res.confidence, _with_hybrid(res.diagnostics, h, ms))

    def _why(self, d: FrameResult) -> str:
        hp = self.hp
        if d.status is TrackStatus.LOST or d.box is None:
            return "drotrack lost"
        if self._follow > 0:
            return "follow-up"
        due = self._since_check + 1
        if d.status is TrackStatus.UNCERTAIN and due >= hp.unsure_every:
            return "drotrack uncertain"
        if d.confidence < hp.consult_below and due >= hp.unsure_every:
            return f"drotrack confidence {d.confidence:.2f}"
        if hp.check_every and due >= max(self._gap, hp.check_every):
            return "periodic check"
        return ""

    def _moved(self, box: Box | None) -> None:
        """Keep the last output box and its velocity (an EMA of the per-frame motion)."""
        if box is not None and self._last is not None and self._lost_for == 0:
            vx, vy = self._vel
            self._vel = (0.5 * vx + 0.5 * (box.cx - self._last.cx), 0.5 * vy + 0.5 * (box.cy - self._last.cy))
        if box is not None:
            self._last = box

    def _extent(self, frame: np.ndarray, h: HybridDiagnostics, b: Box | None) -> tuple[HybridDiagnostics, float]:
        """``h`` with the spill/edge signals of the output box ``b`` (when on), and the ms spent."""
        if b is None or not self.hp.output_extent or not self._queue_signals:
            return h, 0.0
        t0 = time.perf_counter()
        sp = extent.spill(frame, b, self._lik) if self._lik is not None else float("nan")
        h = dataclasses.replace(h, spill=sp, edges=extent.edge_spill(frame, b))
        return h, (time.perf_counter() - t0) * 1000.0

    def _queue_figures(self, h: HybridDiagnostics, d: FrameResult) -> HybridDiagnostics:
        """``h`` with what the queue reads beside the confidence: the colour figure relative to
        this run's usual (``hist_relative``) and the box's expected px error (``px_floor``)."""
        hp = self.hp
        app = float("nan")
        v = getattr(getattr(d.diagnostics, "confidence", None), "hist", float("nan"))
        if hp.hist_relative and h.source == "drotrack" and isinstance(v, float) and math.isfinite(v):
            n = len(self._hists)
            if n >= 3:  # the median of this run's earlier DroTrack boxes (a level, not one frame)
                mid = n // 2
                level = self._hists[mid] if n % 2 else 0.5 * (self._hists[mid - 1] + self._hists[mid])
                app = min(1.0, v / max(level, 0.05))
            else:
                app = v
            bisect.insort(self._hists, v)
        px = hp.px_floor + self._off_moved if hp.px_floor > 0 else float("nan")
        return dataclasses.replace(h, queue_hist_relative=hp.hist_relative, appearance=app, px_error=px, px_in_runs=hp.px_in_runs,
                                   lead_after_key=hp.lead_after_key)

    def _offset_check(self, d: Box, n: Box) -> None:
        """At a check with both boxes: how far NanoTrack's offset from DroTrack moved since the
        last such check (px): DroTrack's drift over the gap, which the boxes in between carry."""
        off = (n.cx - d.cx, n.cy - d.cy)
        if self._nano_off is not None:
            self._off_moved = math.hypot(off[0] - self._nano_off[0], off[1] - self._nano_off[1])
            self._off_gap = max(1, self._f - self._off_at)
        self._nano_off, self._off_at = off, self._f

    def _next_gap(self, decision: str, confident: bool) -> int:
        """Frames to the next periodic check (``drift_budget``): longer while the drift measured
        between the last two checks would cost the box at most the budget's IoU over the gap."""
        hp = self.hp
        if not hp.drift_budget or decision != "agree" or not confident or self._nano_off is None:
            return hp.check_every
        rate = self._off_moved / self._off_gap  # px a frame
        w, h = self._size
        g = hp.check_every
        while g < hp.max_check_every and 1.0 - shifted_iou(w, h, hp.drift_floor + rate * (g + 1)) <= hp.drift_budget:
            g += 1
        return g

    def _jump(self, b: Box | None) -> float:
        """How far ``b``'s centre is from the last output box moved on by its velocity, in
        target sides (NaN without both)."""
        if b is None or self._last is None:
            return float("nan")
        vx, vy = self._vel
        side = math.sqrt(max(self._size[0] * self._size[1], 1.0))
        return math.hypot(b.cx - (self._last.cx + vx), b.cy - (self._last.cy + vy)) / side

    def _ref_sim(self, frame: np.ndarray, b: Box) -> float:
        """Colour histogram of ``b`` against the reviewer's box (-1 when it cannot be told)."""
        cur = box_hist(frame, b) if self._ref is not None else None
        return hist_similarity(self._ref, cur) if cur is not None and self._ref is not None else -1.0

    def _place(self, d: Box, width: int, height: int) -> Box | None:
        """DroTrack's box as the hybrid outputs it: DroTrack's centre (moved by the offset
        NanoTrack measured at the last agreement), NanoTrack's size. DroTrack's motion is
        good from frame to frame; its size, from corner spreads, drifts."""
        w, h = self._size
        cx, cy = d.cx + self._offset[0], d.cy + self._offset[1]
        return in_frame(Box(cx - w / 2, cy - h / 2, w, h), width, height)

    def _search(self, frame: np.ndarray, d: FrameResult) -> tuple[SearchResult, float]:
        hp = self.hp
        w, h = self._size
        confident = d.box is not None and d.status is TrackStatus.TRACKING and d.confidence >= hp.consult_below
        if confident:
            cx, cy = d.box.cx + self._offset[0], d.box.cy + self._offset[1]  # type: ignore[union-attr]
            large = math.sqrt(max(w * h, 0.0)) >= hp.check_cells_from
            at, reach, wi = Box(cx - w / 2, cy - h / 2, w, h), 1.0, hp.check_window
            cells = hp.check_cells if large else SCORE_SIZE
        else:
            # DroTrack unsure or lost: its place lags a fast target (it restarts from rest);
            # the hybrid's own last box moved on by its recent velocity leads it.
            last = self._last if self._last is not None else self._tmpl.box  # type: ignore[union-attr]
            vx, vy = self._vel
            at = Box(last.cx + vx - w / 2, last.cy + vy - h / 2, w, h)
            reach = min(hp.max_reach, 1.0 + hp.reach_step * self._lost_for)
            wi = hp.redetect_window if reach > 1.0 else hp.check_window
            cells = SCORE_SIZE
        assert self._tmpl is not None
        return self._nets.search(frame, self._tmpl, at.cx, at.cy, max(at.w, 1.0), max(at.h, 1.0), reach, wi, cells), reach

    def update(self, frame: np.ndarray) -> FrameResult:
        if self._tmpl is None:
            raise InputError("hybrid: update() before init()")
        hp = self.hp
        self._f += 1
        d = self._dt.update(frame)
        why = self._why(d)
        fh, fw = frame.shape[:2]
        placed = self._place(d.box, fw, fh) if d.box is not None else None
        if not why:
            self._since_check += 1
            self._moved(placed)
            self._lost_for = 0 if placed is not None else self._lost_for + 1
            h = HybridDiagnostics(drotrack_confidence=d.confidence, drotrack_status=d.status.value,
                                  source="drotrack" if placed else "none", trust=self._trust,
                                  queue_spill=hp.spill_to_queue, queue_hist=hp.hist_to_queue)
            h = self._queue_figures(h, d)
            h, ms = self._extent(frame, h, placed)
            if placed is None:
                return FrameResult(None, TrackStatus.LOST, 0.0, _with_hybrid(d.diagnostics, h, ms))
            status = TrackStatus.UNCERTAIN if self._trust < 0.5 else TrackStatus.TRACKING
            return FrameResult(placed, status, self._trust, _with_hybrid(d.diagnostics, h, ms))

        t0 = time.perf_counter()
        self.consulted_frames.append(self._f)
        r, reach = self._search(frame, d)
        nb = in_frame(r.box, fw, fh)
        ns = search_confidence(r)
        self._since_check = 0
        self._follow = max(0, self._follow - 1)
        iou = box_iou(placed, nb) if placed is not None and nb is not None else float("nan")
        nano_jump, dt_jump = self._jump(nb), self._jump(placed)
        if d.box is not None:
            self._offset_check(d.box, r.box)
        self._seconds = [*self._seconds[-2:], r.second]

        box, source, decision, reinit = placed, "drotrack", "", False
        if placed is None:
            if nb is not None and ns >= hp.lost_score:
                box, source, reinit = nb, "nano", ns >= hp.takeover_score
                decision = "nano re-detected" if reinit else "nano's box (drotrack lost)"
                self._follow = hp.follow_up
            else:
                decision, source = "both lost", "none"
        elif nb is None or d.box is None:
            decision = "nano gave no box"
        elif iou >= hp.agree_iou:
            decision = "agree"
            if ns >= hp.lost_score:
                # NanoTrack's box, and its offset from DroTrack's carried to the next frames.
                box, source = nb, "nano"
                self._offset = (nb.cx - d.box.cx, nb.cy - d.box.cy)  # type: ignore[union-attr]
        else:
            unsure = d.status is not TrackStatus.TRACKING or d.confidence < hp.consult_below
            need = hp.takeover_score if unsure else hp.override_score
            self._follow = hp.follow_up
            # The colours decide between two confident trackers: NanoTrack's box must look at
            # least as much like the reviewer's box as DroTrack's does (a look-alike in the
            # spray scores high in NanoTrack's map, not in the histogram).
            looks = self._ref_sim(frame, nb) >= self._ref_sim(frame, placed) - hp.colour_margin
            jumped = (bool(hp.max_jump) and nano_jump > hp.max_jump and dt_jump < hp.smooth_jump
                      and max(self._seconds) >= hp.lookalike_peak)
            # ... and once it has, its box on that look-alike stays refused while seen there.
            on_decoy = (self._decoy is not None and self._f - self._decoy_at <= hp.follow_up + 1
                        and box_iou(nb, self._decoy) >= 0.3)
            if jumped or on_decoy:
                decision = "disagree: nano jumped to a look-alike, kept drotrack"
                self._decoy, self._decoy_at = nb, self._f
            elif ns >= need and looks:
                box, source, reinit = nb, "nano", True
                decision = "nano took over"
            else:
                decision = "disagree: kept drotrack" if looks else "disagree: nano's box looks unlike the target"
        if source == "nano" and box is not None:
            # NanoTrack moves the size lr of the way to its regression on every frame it
            # tracks; searched every k-th frame, it moves as far as k such steps would.
            k = max(1, self._f - self._size_at)
            t = 1.0 - (1.0 - min(max(r.lr, 0.0), 1.0)) ** k
            w0, h0 = self._size
            self._size = (w0 + (r.regressed.w - w0) * t, h0 + (r.regressed.h - h0) * t)
            self._size_at = self._f
            box = in_frame(Box(box.cx - self._size[0] / 2, box.cy - self._size[1] / 2, *self._size), fw, fh) or box
        if reinit and box is not None:
            self._dt.init(frame, box)
            self._offset = (0.0, 0.0)
        ref = float("nan")
        if box is not None and self._ref is not None:
            cur = box_hist(frame, box)
            ref = hist_similarity(self._ref, cur) if cur is not None else float("nan")
        if box is not None:
            # The verdict: NanoTrack's confidence in the box (its score against its running
            # level, a look-alike, the colours against the reviewer's box), less where the
            # two trackers disagree; carried to the unchecked frames until the next check.
            v = nano_confidence(r.score, self._level, r.second, ref, 0.0, hp.verdict_lookalike)
            if math.isfinite(iou):
                v *= iou if hp.verdict_overlap else min(1.0, 0.5 + iou)
            self._trust = v
            self._level += 0.1 * (r.score - self._level)
        conf = self._trust if box is not None else 0.0
        self._gap = self._next_gap(decision, d.box is not None and d.status is TrackStatus.TRACKING and d.confidence >= hp.consult_below)
        status = TrackStatus.LOST if box is None else (TrackStatus.UNCERTAIN if conf < 0.5 else TrackStatus.TRACKING)
        self._moved(box)
        self._lost_for = 0 if box is not None else self._lost_for + 1
        ms = (time.perf_counter() - t0) * 1000.0
        h = HybridDiagnostics(
            consulted=True, why=why, reach=reach, nano_score=r.score, nano_peak=r.peak, nano_second=r.second,
            nano_box=list(r.box.as_tuple()), drotrack_box=list(d.box.as_tuple()) if d.box is not None else [],
            nano_jump=nano_jump, drotrack_jump=dt_jump, drotrack_confidence=d.confidence, drotrack_status=d.status.value, iou=iou,
            source=source, decision=decision, reinit=reinit, trust=self._trust, ref_hist=ref, ms_nano=ms,
            queue_spill=hp.spill_to_queue, queue_hist=hp.hist_to_queue,
        )
        h = self._queue_figures(h, d)
        h, ms_ext = self._extent(frame, h, box)
        return FrameResult(box, status, float(min(max(conf, 0.0), 1.0)), _with_hybrid(d.diagnostics, h, ms + ms_ext))
