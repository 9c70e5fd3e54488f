"""The DroTrack tracker: the paper's pipeline, stage by stage.

``init(frame, box)`` selects the corner(s) closest to the box centre (stage 1) and fixes their
offsets to the centre; every ``update(frame)`` then runs

2. pyramidal LK with a forward-backward check on those points (a ROI around the box only),
   re-detecting corners around the last good box when they are lost;
3. the relative correction of the tracked point(s) to the box centre;
4-5. (fcm/full) FCM segmentation of a search area + CNN (or histogram) similarity of the
   segments to the template, run when the flow is uncertain or every ``fcm.run_every`` frames;
6. relative angular scaling of the box size;
7. fusion (centre from correction/FCM, size from scaling and the chosen segment) and a
   confidence from the stages' signals.

Half-size presets (``half_size``) crop the needed regions from the full frame and halve only
them (INTER_AREA of an even-aligned crop equals the same region of a halved frame); boxes come
back in full-resolution coordinates.

Beyond the paper (each a switch in ``params``; ``paper-*`` presets turn them all off): LK
starts from the box's recent motion (``flow.velocity_rate``) or the camera's
(``flow.camera_motion``, off); when LK loses every point the track coasts to the templates'
NCC peak when its colour matches (``refine``, ``uncertain``); a frame whose flow holds is never
``lost`` for low confidence alone (``confidence.keep_uncertain``); Median Flow on a grid
(``flow.grid``, off) and the corners' x/y spread as the aspect (``scaling.aspect``, off); the
box's width and height pulled toward the target's extent on a foreground map (``extent``,
:mod:`~drotrack_annotate.tracker.extent`).
A correlation filter (``dcf``, :mod:`~drotrack_annotate.tracker.dcf`) runs beside LK as a
tracker of its own, from its own last peak: its peak takes the box when LK loses every point
(``dcf.take_psr``) or when LK is down to fewer than ``dcf.override_points`` points, the two
disagree by more than ``dcf.disagree`` box sides and the filter is sure (``dcf.override_psr``);
then the filter's PSR replaces the flow's term in the
confidence, and new corners are selected around the box. While the box has moved like the
background around it for ``recentre.window`` frames (its corners are the background's), it is
moved toward its target-coloured pixels (``recentre``, :mod:`~drotrack_annotate.tracker.recentre`).

Lost target: ``status = LOST`` and ``box = None`` (no guess). While lost, each new frame is
searched (``recovery``: NCC template matching of the first-frame and a recent confident
appearance in a window around the last box that widens with the frames since the loss,
bounded) and the track resumes at a candidate only when its colour histogram (and the CNN
similarity, when on) passes the recovery thresholds and corners are found; the same search
runs every ``recovery.every_uncertain`` frames while ``uncertain``. Every ``recovery.cnn_every``
lost frames a wide window is also searched by CNN appearance (``recovery.cnn``, ``redetect``:
EfficientNet-Lite0 feature cells of the first-frame and a recent target, cosine-correlated), and
the track resumes at an unambiguous peak whose colour matches.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_for
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DCFParams, DroTrackParams, ScalingParams, preset
from drotrack_annotate.tracker import corners as corners_mod
from drotrack_annotate.tracker.correction import anchor_offsets, corrected_centre
from drotrack_annotate.tracker.diagnostics import (
    ConfidenceDiagnostics,
    CornerDiagnostics,
    FCMDiagnostics,
    FlowDiagnostics,
    FrameDiagnostics,
    FrameResult,
    RecoveryDiagnostics,
    TimingDiagnostics,
)
from drotrack_annotate.tracker import dcf as dcf_mod
from drotrack_annotate.tracker import extent as extent_mod
from drotrack_annotate.tracker import recentre as recentre_mod
from drotrack_annotate.tracker import scalefilter as scalefilter_mod
from drotrack_annotate.tracker import reentry as reentry_mod
from drotrack_annotate.tracker.fcm import segments, sifcm
from drotrack_annotate.tracker.framerate import at_frame_rate
from drotrack_annotate.tracker.flow import camera_transform, displacement, median, median_flow, roi_around, row_norm, track_points, track_points_with, window_for
from drotrack_annotate.tracker.recovery import match_candidates, search_window
from drotrack_annotate.tracker.refine import RefineResult, ncc_refine, search_region
from drotrack_annotate.tracker.scaling import about_camera, angular_scale, camera_zoom, point_scale, point_scale_xy
from drotrack_annotate.types import Box, TrackStatus

if TYPE_CHECKING:
    from drotrack_annotate.tracker.features import FeatureExtractor

_ms = 1000.0


def _check_frame(frame: object, what: str = "frame") -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        desc = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
        raise InputError(f"{what}: expected a BGR uint8 (H, W, 3) image, got {desc}")
    if frame.shape[0] < 8 or frame.shape[1] < 8:
        raise InputError(f"{what}: image {frame.shape[1]}x{frame.shape[0]} is too small")
    return frame


class DroTrack:
    """DroTrack-Angular / -FCM / full, as chosen by ``params`` (or a preset name)."""

    def __init__(self, params: DroTrackParams | str | None = None, weights: str | Path | None = None,
                 fps: float | None = None) -> None:
        """``fps``: the clip's frame rate where known (a video's, a session's, ``--fps``); below
        ``rate.reference`` the frame-counted constants are rescaled to it (``rate``,
        :func:`~drotrack_annotate.tracker.framerate.at_frame_rate`); None: as calibrated."""
        if params is None:
            params = preset("full")
        elif isinstance(params, str):
            params = preset(params)
        #: The frame rate the engine was told (None: unknown) and the parameters it runs with
        #: at that rate (``params`` itself at or above ``rate.reference``).
        self.fps = fps
        self.given_params: DroTrackParams = params
        params = at_frame_rate(params, fps)
        self.params: DroTrackParams = params
        self.s = params.scale
        #: The review queue's box-too-small signals (``confidence.spill`` / ``edges``: ~11 % of
        #: the tracker's CPU time on the six, after ``timing.total``). A caller that keeps no
        #: diagnostics (``track`` on a folder or video, writing only boxes) sets this False:
        #: they stay NaN, every box, status and confidence is the same.
        self.queue_signals = True
        #: Run the correlation filter's detection on a thread of its own while this thread
        #: converts the ROI and runs LK (numpy's FFTs and OpenCV release the GIL): a tracked
        #: frame's two costliest stages on two cores. Its inputs are fixed when the frame
        #: arrives (the filter's model, its own last peak, the box's motion and size), so every
        #: box, status, confidence and diagnostic is the one the serial order gives
        #: (benchmarks/check_identical.py). A caller with a core to spare sets it
        #: (``run.track_sequence``) and calls :meth:`end_overlap` when its loop ends.
        self.overlap = False
        self._pool: ThreadPoolExecutor | None = None
        #: CPU seconds the overlap's thread spent on this tracker's work (``time.thread_time``):
        #: the loop thread's own CPU time leaves it out.
        self.worker_cpu_s = 0.0
        self._weights = weights
        self._extractor: FeatureExtractor | None = None
        self._cnn_reason = "FCM off"
        if params.fcm.enabled:
            # Loaded once here (not per init) so a re-initialisation costs no model load;
            # an explicit --weights that is bad raises now, before any frame is read.
            # torch is imported only when a preset uses the CNN stage: every other command
            # (ingest, info, export, angular tracking) starts in a fraction of a second.
            from drotrack_annotate.tracker.features import load_extractor

            self._extractor, self._cnn_reason = load_extractor(params.cnn, weights)
        self._redetector: FeatureExtractor | None = None
        self._redetector_future: Future[FeatureExtractor | None] | None = None
        if params.recovery.enabled and params.recovery.cnn:
            # Loaded in the background (torch's import and the weights take seconds; cached per
            # process): constructing the tracker stays instant and the first loss rarely waits.
            # Without the package the NCC recovery runs alone.
            from drotrack_annotate.tracker.redetect import load_async

            self._redetector_future = load_async(replace(params.cnn, backbone="efficientnet_lite0", layer=params.recovery.cnn_layer, crop_size=0))
        self._initialised = False

    # ------------------------------------------------------------------ public
    @property
    def cnn_available(self) -> bool:
        return self._extractor is not None

    @property
    def cnn_status(self) -> str:
        """Where the CNN weights came from, or why the CNN stage is off."""
        return self._cnn_reason

    def init(self, frame_bgr: np.ndarray, box: Box) -> FrameResult:
        """(Re-)initialise on a full-resolution BGR uint8 frame and the object's box.

        May be called again on any later frame (a reviewer's corrected box). Raises
        :class:`InputError` for a box of zero size or outside the frame.
        """
        t0 = time.perf_counter()
        frame = _check_frame(frame_bgr)
        fh, fw = frame.shape[:2]
        if not isinstance(box, Box):
            raise InputError(f"init box: expected a Box, got {type(box).__name__}")
        box = box.validate_in_frame(fw, fh)
        if box.w < 2 or box.h < 2:
            raise InputError(f"init box {box.w:g}x{box.h:g} is too small to track (2 px at least)")
        self._full_size = (fw, fh)
        self._wsize = (fw // 2, fh // 2) if self.params.half_size else (fw, fh)
        s = self.s
        bx, by, bw, bh = box.x * s, box.y * s, max(box.w * s, 1.0), max(box.h * s, 1.0)
        self._template = self._work_crop(frame, bx, by, bx + bw, by + bh)
        self._template_hist = corners_mod.color_hist(self._template, self.params.corners.hist_bins)
        self._recent_hist = self._template_hist.copy()
        self._recent_patch = self._template.copy()
        self._template_gray = cv2.cvtColor(self._template, cv2.COLOR_BGR2GRAY) if self._template.size else np.zeros((0, 0), np.uint8)
        self._recent_gray = self._template_gray.copy()
        # How much the template's own surroundings look like it: recovery from LOST must
        # beat that, or on a uniform background it would "recover" anywhere.
        self._bg_sim = self._surround_similarity(frame, bx, by, bw, bh)
        self._template_emb: np.ndarray | None = None
        if self._extractor is not None:
            full = corners_mod.crop(frame, box.x, box.y, box.x2, box.y2)
            self._template_emb = self._extractor.embed([full])[0]
        # The first-frame and a recent confident appearance for the CNN re-detection, kept as
        # context crops (full res) and turned into feature templates when a search needs them.
        self._cnn_ctx: list = []
        self._cnn_tpls: list = []
        if self._redetector_future is not None:
            from drotrack_annotate.tracker.redetect import context

            self._cnn_ctx = [context(frame, box.as_tuple()), None]
        self._cx, self._cy, self._w, self._h = bx + bw / 2, by + bh / 2, bw, bh
        # The correlation filter learns the reviewer's box from scratch (full-res coordinates).
        self._dcf = dcf_mod.init_model(frame, (box.x + box.w / 2, box.y + box.h / 2), (box.w, box.h), self.params.dcf) if self.params.dcf.enabled else None
        self._dcf_c = (self._cx, self._cy)  # where the filter itself tracks the target (work res)
        # The 1-D scale filter learns the reviewer's box too (``scalefilter``, off by default).
        self._sf = scalefilter_mod.init_model(frame, (box.x + box.w / 2, box.y + box.h / 2), (box.w, box.h), self.params.scalefilter) if self.params.scalefilter.enabled else None
        self._shape = (1.0, 1.0)  # the extent's accumulated (x, y) change of the box (``extent``)
        self._dcf_peak = float("nan")  # the response peak's recent level (EMA over learnt frames)
        self._frame_psr = float("nan")
        # The target's colours against its surroundings, for the box-too-small signal (the queue's).
        self._likelihood = extent_mod.target_likelihood(frame, box)
        # Both tolerances are full-resolution pixels: a half-size preset halves every residual.
        self._bg_lock = recentre_mod.BackgroundLock(self.params.recentre.window, self.params.recentre.tol * s)
        self._cam_tracker = recentre_mod.CameraTracker(n=self.params.recentre.corners, rigid=self.params.recentre.rigid * s, cooldown_max=self.params.recentre.cooldown_max)
        # The reviewer's box's own target-colour level, which recentre.below_first compares with
        # (only computed when that gate is used: it is off by default, and this runs on every re-init).
        rc = self.params.recentre
        first = recentre_mod.colour_shift(frame, self._likelihood, (box.x + box.w / 2, box.y + box.h / 2), (rc.reach * box.w, rc.reach * box.h), rc.base) if rc.enabled and rc.below_first < 1.0 and self._likelihood is not None else None
        self._lik0 = first.mean_likelihood if first is not None else 0.0
        ep = self.params.extent
        self._extent_prev: tuple[float, float] | None = None  # the last fit's size, for ``extent.steady``
        self._extent_recent: tuple[tuple[float, float], ...] = ()  # the last fits' sizes, for ``extent.median_of``
        self._extent_cal = extent_mod.calibrate(frame, box, self._likelihood, ("edges", "colour") if ep.cue == "auto" else (ep.cue,), ep.padding, ep.max_side, ep.tolerance, ep.min_contrast) if ep.enabled else None
        self._scaling = self._scaling_for(frame, box)
        self._held = self._scaling != self.params.scaling  # a hold track (its corners are the background's)
        self._frame: np.ndarray | None = None
        self._min_size = self.params.scaling.min_size * s
        cdiag = self._detect(frame, "init")
        # The reviewer's box is the truth: corners on it are the target's, passed or not.
        self._unverified = False
        self._lost = False
        self._lost_frames = 0
        self._carry: reentry_mod.Small | None = None
        self._since_search = 0
        self._count = 0
        self._since_fcm = 0
        self._last_conf = 1.0
        self._vel = np.zeros(2, np.float64)  # the box centre's recent motion, px/frame (work res)
        self._rel_vel = np.zeros(2, np.float64)  # ... and relative to the camera's
        self._cam: tuple[float, float] | None = None
        self._last_good: tuple[float, float, int] | None = (self._cx, self._cy, 0)
        self._store_prev(frame)
        self._initialised = True
        tot = (time.perf_counter() - t0) * _ms
        diag = FrameDiagnostics(frame=0, corners=cdiag, timing=TimingDiagnostics(corners=tot, total=tot))
        return FrameResult(box=self._box_out(), status=TrackStatus.TRACKING, confidence=1.0, diagnostics=diag)

    def update(self, frame_bgr: np.ndarray) -> FrameResult:
        """Track into the next full-resolution BGR uint8 frame."""
        if not self._initialised:
            raise InputError("tracker.update called before tracker.init")
        t_start = time.perf_counter()
        frame = _check_frame(frame_bgr)
        if (frame.shape[1], frame.shape[0]) != self._full_size:
            raise InputError(
                f"frame size {frame.shape[1]}x{frame.shape[0]} differs from the initial "
                f"{self._full_size[0]}x{self._full_size[1]}"
            )
        self._count += 1
        self._frame_psr = float("nan")  # the filter's PSR on this frame, for every result path
        self._frame = frame  # for the final box's colour spill (_result)
        if self._lost:
            return self._try_recover(frame, t_start)
        ahead = self._dcf_ahead(frame)
        try:
            return self._update_tracked(frame, t_start, ahead)
        finally:
            if ahead is not None:
                wait_for([ahead])  # a path that returned before reading it (the target left)
                if ahead.exception() is None:  # its CPU counts whether or not a stage read it
                    self.worker_cpu_s += ahead.result()[2]

    def _update_tracked(self, frame: np.ndarray, t_start: float, ahead: Future | None) -> FrameResult:
        """:meth:`update` on a frame where the target was tracked; ``ahead``: the filter's
        detection running on the overlap's thread (None: run here, in order)."""
        p = self.params
        tm: dict[str, float] = {}

        # -- prepare: the same ROI of the current frame as stored for the previous one
        t = time.perf_counter()
        x0, y0, x1, y1 = self._roi
        cur_gray = cv2.cvtColor(self._work_crop(frame, x0, y0, x1, y1), cv2.COLOR_BGR2GRAY)
        tm["prepare"] = (time.perf_counter() - t) * _ms

        # -- stage 2: LK + FB on the selected corner(s)
        t = time.perf_counter()
        org = np.array([x0, y0], np.float32)
        win = window_for(self._w, self._h, p.flow)
        vel = (float(self._vel[0]), float(self._vel[1])) if p.flow.velocity_rate > 0 else None
        self._cam = None
        # One estimate of the camera's motion a frame (a 2x3 similarity, ROI coordinates), for
        # every stage that needs it: the flow's prediction, the re-centring's gate, the
        # background-point filter (the lost target's carry runs only while lost, without LK).
        self._frame_cam: np.ndarray | None = None
        self._frame_cam_done = False
        prev_box = (self._cx - self._w / 2, self._cy - self._h / 2, self._w, self._h)
        cam_pts = None
        if p.flow.camera_motion:
            # The camera's motion at the box now, plus the target's own recent motion on top of
            # the camera's: a jerk of the drone moves the prediction with it.
            tcm = time.perf_counter()
            roi_box = (prev_box[0] - x0, prev_box[1] - y0, self._w, self._h)
            self._frame_cam, self._frame_cam_done = camera_transform(self._prev_gray, cur_gray, roi_box, p.flow), True
            if self._frame_cam is not None:
                self._cam = displacement(self._frame_cam, roi_box, (0, 0))  # flow.camera_motion's figure
                rel = self._rel_vel if p.flow.velocity_rate > 0 else np.zeros(2)
                vel = (self._cam[0] + float(rel[0]), self._cam[1] + float(rel[1]))
            tm["camera"] = (time.perf_counter() - tcm) * _ms
        elif p.recentre.enabled and p.recentre.gate and self._likelihood is not None:
            # The re-centring's followed background corners ride along the target's LK call
            # (its pyramids), instead of a call of their own every frame.
            tcm = time.perf_counter()
            if self._bg_lock.frame != self._count - 1:
                self._cam_tracker.reset()  # a jump, a coast or a loss since: the motion runs afresh
            cam_pts = self._cam_tracker.prepare(self._prev_gray, cur_gray, (x0, y0), prev_box)
            self._frame_cam_done = cam_pts is None
            tm["camera"] = (time.perf_counter() - tcm) * _ms
        new, good, fdiag, cam_new, cam_st = track_points_with(self._prev_gray, cur_gray, self._points - org, cam_pts, p.flow, win, vel)
        if cam_pts is not None:
            tcm = time.perf_counter()
            if cam_new is not None and cam_st is not None:
                self._frame_cam = self._cam_tracker.finish(cam_pts, cam_new, cam_st, (x0, y0))
            else:
                self._cam_tracker.reset()
            self._frame_cam_done = True
            tm["camera"] += (time.perf_counter() - tcm) * _ms
        cdiag = CornerDiagnostics()
        tm["corners"] = 0.0
        if not good.any():
            # Lost points: re-detect corners in the previous frame around the last good box
            # and track those; only if they fail too is the target lost.
            tc = time.perf_counter()
            cdiag = self._detect_prev("redetect: all points lost")
            tm["corners"] = (time.perf_counter() - tc) * _ms
            new, good, fdiag2 = track_points(self._prev_gray, cur_gray, self._points - org, p.flow, win, vel)
            fdiag = replace(fdiag2, redetected=True)
        mf = None
        if p.flow.grid > 0:
            mf = median_flow(self._prev_gray, cur_gray, (self._cx - self._w / 2 - x0, self._cy - self._h / 2 - y0, self._w, self._h), p.flow.grid, p.flow, win)
        tm["flow"] = (time.perf_counter() - t) * _ms - tm["corners"]
        if not good.any() and self._leaving():
            # Lost where its motion took it (outside), so that neither the check at the last box
            # nor the search takes the sliver of it, or the background, left at the edge.
            self._cx, self._cy = self._cx + float(self._vel[0]), self._cy + float(self._vel[1])
            return self._declare_lost(frame, fdiag, cdiag, "target left the frame (its motion took it out)", tm, t_start)
        ddet = self._dcf_detect(frame, tm) if ahead is None else self._dcf_join(ahead, tm)
        if p.dcf.ring > 0 and ddet is not None and not good.any() and not self._dcf_sure(ddet, p.dcf.take_psr):
            # LK lost every point and the filter does not see the target in its window: it may
            # have moved beyond both (a low frame rate, a jerk of the camera). A ring window's
            # peak lies a box side or more from the prediction, where the filter never looked:
            # it needs the PSR that overrules LK (override_psr), not take_psr (with take_psr it
            # beat the coast's right match on car14 at 3.3 fps, 180). Off by default: it saves
            # corrections at 3.3 fps and costs more at the clips' own 10 (FAILURES.md, robust10).
            ring = self._dcf_ring(frame, ddet, tm, p.dcf.override_psr)
            ddet = ring if ring is not None else ddet
        if not good.any() and self._dcf_sure(ddet, p.dcf.take_psr):
            # LK lost every point (a target faster than its window, blur): the filter is sure.
            return self._dcf_step(frame, ddet, fdiag, cdiag, tm, t_start)
        if not good.any() and mf is not None:
            return self._median_flow_step(frame, mf, fdiag, cdiag, tm, t_start)
        if not good.any():
            if p.refine.enabled:
                coasted = self._coast(frame, fdiag, cdiag, tm, t_start)
                if coasted is not None:
                    return coasted
            return self._declare_lost(frame, fdiag, cdiag, "points lost (LK/forward-backward failed)", tm, t_start)
        good = _consistent(new, self._points - org, good, p.flow.fb_threshold * 3)
        if p.background.enabled:
            tb = time.perf_counter()
            good = self._drop_background(new, good, cur_gray, (x0, y0))
            tm["flow"] += (time.perf_counter() - tb) * _ms
        pts = new[good] + org
        fdiag = replace(fdiag, survived=int(good.sum()), points=[[float(x) / self.s, float(y) / self.s] for x, y in pts[:32]])
        offsets = self._offsets[good]

        # -- stage 3: relative correction
        t = time.perf_counter()
        (cx, cy), rdiag = corrected_centre(pts, offsets, self._h, self._h_ref, p.correction.enabled)
        tm["correction"] = (time.perf_counter() - t) * _ms
        overridden = False
        weak = p.dcf.override_points == 0 or fdiag.survived < p.dcf.override_points
        # Corners selected on the reviewer's box have no track record yet (on an overlapping
        # look-alike they follow it: Gull2 50-52); the filter just learnt the reviewer's box.
        weak = weak or (p.fresh.enabled and self._count <= p.fresh.frames)
        if ddet is not None and p.dcf.override_psr > 0 and weak and self._dcf_sure(ddet, p.dcf.override_psr):
            # LK barely holds, on something the filter does not see as the target (a look-alike
            # took the points, the corners slid onto the background): a sure filter wins. With
            # most of its points LK is trusted: on truck4_1 and Gull2 the filter overruling a
            # full set of points was wrong more often than right (benchmarks/FAILURES.md).
            dx, dy = ddet.centre[0] * self.s - cx, ddet.centre[1] * self.s - cy
            if math.hypot(dx, dy) > p.dcf.disagree * math.sqrt(self._w * self._h):
                cx, cy = ddet.centre[0] * self.s, ddet.centre[1] * self.s
                overridden = True
            elif (as_point := 0 < fdiag.survived <= p.dcf.blend_points and ddet.psr >= p.dcf.psr_high) or p.dcf.blend > 0:
                # They agree: the filter's sub-cell peak and the corners' centre, averaged (as
                # one more point beside LK's few survivors with ``blend_points``, while the
                # filter's PSR maps to full confidence: at 6-10 it is its own drifting track,
                # wakeboard4 183, 10 px off where LK's one point was 4).
                b = 1.0 / (fdiag.survived + 1) if as_point else p.dcf.blend
                cx, cy = cx + b * dx, cy + b * dy

        # -- stage 6: relative angular scaling (size from the motion of the centre)
        t = time.perf_counter()
        # Corner spread against the anchor frame (where the points were selected), not the
        # previous frame: frame-to-frame ratios of small distances are biased upwards by LK
        # noise (|d + n| > |d| on average) and that bias compounds; one ratio does not.
        anchors = self._anchor_pts[good]
        pf = float("nan")
        if p.scaling.point_weight > 0 and not overridden:
            s_abs = point_scale(anchors, pts)
            pf = s_abs * self._anchor_h / self._h if math.isfinite(s_abs) else float("nan")
        if mf is not None:
            # Median Flow's centre (and, with scaling on, its spread ratio as the points' factor):
            # the grid does not drift with a few corners that slid off the target.
            cx, cy = self._cx + mf[0], self._cy + mf[1]
            pf = mf[2]
        (w, h), sdiag = angular_scale((self._cx, self._cy), (cx, cy), (self._w, self._h), self._wsize, self._scaling, self._min_size, pf)
        if p.scaling.enabled and p.scaling.camera and not overridden and mf is None and self._frame_cam_done:
            # The ground's zoom at the box (the re-centring's similarity of the background, when
            # measured this frame); a hold track's corners are the background's: the zoom alone.
            zoom = camera_zoom(self._frame_cam)
            k = about_camera(sdiag.factor, zoom, 0.0 if self._held else p.scaling.camera_band, p.scaling.max_step)
            if k != sdiag.factor:
                w, h = max(self._w * k, self._min_size), max(self._h * k, self._min_size)
                sdiag = replace(sdiag, factor=k, camera=zoom)
        if p.scaling.enabled and self._sf is not None and not overridden and mf is None:
            # The scale filter's peak, when it beats the current size by the margin: the whole
            # patch's appearance, not the corners' spread (a smear, a blob, two motion layers).
            sp, s = p.scalefilter, self.s
            est = scalefilter_mod.estimate(self._sf, frame, (cx / s, cy / s), (self._w / s, self._h / s), sp)
            if est.margin >= sp.margin:
                k = est.factor if sp.mode == "replace" else math.sqrt(est.factor * sdiag.factor)
                m = self._scaling.max_step
                k = min(1.0 + m, max(1.0 - m, k))
                w, h = max(self._w * k, self._min_size), max(self._h * k, self._min_size)
                sdiag = replace(sdiag, factor=k)
        ext_k = (1.0, 1.0)
        if p.scaling.enabled and p.scaling.aspect and mf is None:
            w, h = self._aspect_step(anchors, pts, w, h)
        if p.scaling.enabled and ddet is not None and ddet.scale != 1.0:
            w, h = max(w * ddet.scale, self._min_size), max(h * ddet.scale, self._min_size)
        if p.scaling.enabled and self._extent_cal is not None and not overridden and mf is None and self._count % p.extent.every == 0:
            # Width and height toward the target's measured extent; the corners' anchor size
            # moves with the height so their spread ratio does not undo it next frame.
            ep, s, cal = p.extent, self.s, self._extent_cal
            fit = extent_mod.fit_extent(frame, (cx / s, cy / s), (w / s, h / s), cal.likelihood, cal.cue, ep.padding, ep.max_side)
            fit, self._extent_recent = extent_mod.smoothed(self._extent_recent, fit, ep.median_of)
            kx, ky = extent_mod.pull((w / s, h / s), fit, ep.rate, ep.min_contrast, ep.max_ratio, ep.max_step, self._extent_prev, ep.steady)
            self._extent_prev = None if fit is None or fit.touches else fit.size
            w, h, ext_k = max(w * kx, self._min_size), max(h * ky, self._min_size), (kx, ky)
        tm["scaling"] = (time.perf_counter() - t) * _ms
        recentred = False
        if p.recentre.enabled and not overridden and mf is None and self._likelihood is not None:
            t = time.perf_counter()
            cx, cy, recentred = self._recentre(frame, cur_gray, (x0, y0), cx, cy, w, h)
            tm["correction"] += (time.perf_counter() - t) * _ms

        # -- flow confidence (before FCM: it decides whether FCM runs)
        t = time.perf_counter()
        survival = fdiag.survived / max(fdiag.tracked, 1)
        fb_c = math.exp(-fdiag.fb_error / p.confidence.fb_scale) if math.isfinite(fdiag.fb_error) else 0.0
        if mf is not None:
            survival = max(survival, min(1.0, 2.0 * mf[3] / p.flow.grid**2))
        lk_c = math.exp(-fdiag.lk_error / p.confidence.err_scale) if math.isfinite(fdiag.lk_error) else 0.0
        flow_conf = (survival * fb_c * lk_c) ** (1.0 / 3.0)
        tm["confidence"] = (time.perf_counter() - t) * _ms

        # -- appearance refinement (not in the paper): NCC of the templates around the box
        moved = False
        ncc = float("nan")
        rf = p.refine
        if rf.enabled and (rf.move or rf.jump_when_uncertain or rf.confidence_weight > 0 or rf.diagnose):
            # Only when something uses it: in the default the search runs when LK fails (coast).
            t = time.perf_counter()
            rr = self._ncc_search(frame, (cx, cy), (w, h), p.refine.extent)
            if rr is not None:
                ncc = rr.at_ncc
                if p.refine.move and rr.peak_ncc >= p.refine.min_ncc and rr.peak_ncc >= rr.at_ncc + p.refine.gain:
                    # Grey NCC of a small template matches water and spray too (wakeboard4):
                    # the peak must also look at least as much like the target in colour.
                    h_peak = self._hist_at(frame, rr.peak, (w, h))
                    h_flow = self._hist_at(frame, (cx, cy), (w, h))
                    if h_peak >= max(h_flow + p.refine.hist_gain, p.refine.min_hist):
                        cx, cy = rr.peak
                        ncc, moved = rr.peak_ncc, True
            tm["refine"] = (time.perf_counter() - t) * _ms

        # -- stages 4-5: FCM + CNN, uncertainty-driven
        self._since_fcm += 1
        mdiag, seg = self._maybe_fcm(frame, (cx, cy), (w, h), flow_conf, fdiag.redetected, tm)
        if seg is not None:
            # -- stage 7: fusion. The segment pulls the centre and the size; the points keep
            # following the object, re-anchored to the fused centre so the fix persists.
            b = p.fcm.blend
            sx, sy, sw, sh = seg
            cx = (1 - b) * cx + b * (sx + sw / 2)
            cy = (1 - b) * cy + b * (sy + sh / 2)
            w = (1 - b) * w + b * sw
            h = (1 - b) * h + b * sh

        # -- out of the frame?
        ww, wh = self._wsize
        if not (0 <= cx < ww and 0 <= cy < wh):
            if p.reentry.enabled:
                self._cx, self._cy = cx, cy  # lost outside, where it went (see _leaving)
            return self._declare_lost(frame, fdiag, cdiag, "target left the frame", tm, t_start)

        # -- confidence from the box's appearance
        t = time.perf_counter()
        box_crop = self._work_crop(frame, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        box_hist = corners_mod.color_hist(box_crop, p.corners.hist_bins)
        # Confidence compares with the first-frame RT only: the reviewer's box is the truth,
        # and a recent appearance learnt while drifting would vouch for the drift.
        hist = corners_mod.hist_similarity(self._template_hist, box_hist)
        hist_c = min(1.0, max(0.0, hist))
        hw = p.confidence.hist_weight
        # The flow's part: its forward-backward error alone by default. On the six real
        # sequences LK's patch error and the point survival ranked failures among shown boxes
        # barely above chance (AUROC 0.58, 0.51) and diluted the FB error (0.82).
        box_flow = fb_c if p.confidence.flow_signals == "fb" else flow_conf
        if overridden:
            # The flow's evidence was overruled: the filter's PSR stands in for it.
            box_flow = self._psr_conf(ddet.psr)  # type: ignore[union-attr]
        conf = (box_flow ** (1 - hw)) * (hist_c**hw)
        if math.isfinite(ncc):
            cw = p.refine.confidence_weight
            conf = (conf ** (1 - cw)) * (min(1.0, max(0.0, ncc)) ** cw)
        psr = float("nan") if ddet is None else ddet.psr
        if ddet is not None and p.dcf.confidence_weight > 0:
            cw = p.dcf.confidence_weight
            conf = (conf ** (1 - cw)) * (self._psr_conf(ddet.psr) ** cw)
        cnn_c = float("nan")
        if mdiag.used and mdiag.similarity_kind == "cnn" and mdiag.chosen >= 0:
            cnn_c = max(0.0, min(1.0, mdiag.similarities[mdiag.chosen]))
            conf = 0.5 * (conf + cnn_c)
        if (cdiag.ran and not cdiag.accepted) or self._unverified:
            # Re-detected corners that failed the alpha/beta test may sit on the background,
            # and stay suspect for as long as the track runs on them: on Gull2 a lone such
            # point slid 170 px onto the background at full confidence before this.
            conf *= 0.5
        conf = float(min(1.0, max(0.0, conf)))
        reason = ""
        if conf < p.confidence.lost_below:
            reason = "confidence below lost threshold" + (" (kept: the flow holds)" if p.confidence.keep_uncertain else "")
        elif conf < p.confidence.uncertain_below:
            reason = "low confidence"
        tm["confidence"] += (time.perf_counter() - t) * _ms
        kdiag = ConfidenceDiagnostics(survival=survival, fb=fb_c, lk=lk_c, hist=hist_c, cnn=cnn_c, reason=reason, ncc=ncc, moved=moved, psr=psr, dcf_moved=overridden)
        if p.refine.enabled and p.refine.jump_when_uncertain and conf < p.confidence.uncertain_below and math.isfinite(ncc):
            # The flow barely holds (a point or two left on what may be the background): a
            # clearly better template match in the wider window takes the track instead.
            jumped = self._coast(frame, fdiag, cdiag, tm, t_start, beat=ncc + p.refine.gain)
            if jumped is not None:
                return jumped
        if conf < p.confidence.lost_below and not p.confidence.keep_uncertain:
            return self._declare_lost(frame, fdiag, cdiag, reason, tm, t_start, kdiag=kdiag, confidence=conf)

        # -- commit the state
        self._track_velocity(cx, cy)
        self._cx, self._cy, self._w, self._h = cx, cy, w, h
        self._points = pts.astype(np.float32)
        self._anchor_pts, self._anchor_h = anchors, self._anchor_h * ext_k[1]
        self._shape = (self._shape[0] * ext_k[0], self._shape[1] * ext_k[1])
        if seg is not None:
            # The segment changed the size: measure later spreads against this frame.
            self._anchor_pts, self._anchor_h, self._anchor_aspect = self._points.copy(), h, w / h
        if seg is not None or not p.correction.enabled or recentred:
            self._offsets = anchor_offsets(self._points, (cx, cy), h)
            self._h_ref = h
        else:
            self._offsets = offsets / ext_k[1]  # the extent's change is the target's shape, not its distance: corners keep their px offsets
        if moved or overridden:
            # The flow's corners were not on the target (or the target outran them): new ones
            # around the refined box.
            tc = time.perf_counter()
            cdiag = self._detect(frame, "refine: moved to the template's NCC peak" if moved else "dcf: moved to the correlation filter's peak")
            tm["corners"] += (time.perf_counter() - tc) * _ms
        # Too few points left: replenish around the new box now, while it is good.
        self._since_detect += 1
        if fdiag.survived < max(1, (p.corners.n_points + 1) // 2) and self._since_detect >= p.corners.replenish_interval:
            tc = time.perf_counter()
            kept = (self._points, self._offsets, self._h_ref, self._anchor_pts, self._anchor_h, self._anchor_aspect, self._unverified)
            cdiag = self._detect(frame, "replenish: points dropped")
            if not cdiag.accepted:
                # Nothing passed alpha/beta: the survivors (which did pass, once) are worth more
                # than the best-of-the-rest corner, which may well be background.
                self._points, self._offsets, self._h_ref, self._anchor_pts, self._anchor_h, self._anchor_aspect, self._unverified = kept
                cdiag = replace(cdiag, reason="replenish: nothing passed, survivors kept")
            tm["corners"] += (time.perf_counter() - tc) * _ms
        if conf >= p.confidence.uncertain_below:
            self._last_good = (cx, cy, self._count)
            # Only confident frames teach the appearance model, so drift cannot.
            r = p.confidence.appearance_rate
            self._recent_hist = ((1 - r) * self._recent_hist + r * box_hist).astype(np.float32)
            if self._cnn_ctx and self._count % (3 * p.recovery.cnn_every) == 0:
                # A recent confident appearance for the CNN search (a crop; features only when lost).
                from drotrack_annotate.tracker.redetect import context

                x, y, bw, bh = self._box_tuple()
                s = self.s
                self._cnn_ctx[1] = context(frame, (x / s, y / s, bw / s, bh / s))
                self._cnn_tpls = []
            if self._count % 5 == 0:
                # The recent appearance recovery also matches; a copy every few frames is enough.
                self._recent_patch = box_crop.copy()
                if box_crop.size:
                    self._recent_gray = cv2.cvtColor(box_crop, cv2.COLOR_BGR2GRAY)
        self._last_conf = conf
        # A re-centred box left the filter's own track on the background it was locked to: the
        # filter is put back on the box (else it overrules the box back onto it, truck4_1 108).
        self._dcf_learn(frame, None if recentred else ddet, conf, tm)
        if self._sf is not None and conf >= p.dcf.learn_confidence:
            t = time.perf_counter()
            self._sf = scalefilter_mod.learn(self._sf, frame, (self._cx / self.s, self._cy / self.s), (self._w / self.s, self._h / self.s), p.scalefilter)
            tm["scaling"] += (time.perf_counter() - t) * _ms
        t = time.perf_counter()
        self._store_prev(frame)
        tm["prepare"] += (time.perf_counter() - t) * _ms
        status = TrackStatus.TRACKING if conf >= p.confidence.uncertain_below else TrackStatus.UNCERTAIN
        vdiag = None
        self._since_search = self._since_search + 1 if status is TrackStatus.UNCERTAIN else 0
        rp = p.recovery
        if rp.enabled and rp.every_uncertain and self._since_search >= rp.every_uncertain:
            # Drifting onto the background keeps the flow going but not the appearance: look
            # around for a place that matches the template clearly better than the box does.
            self._since_search = 0
            tr = time.perf_counter()
            vdiag, found = self._search(frame, 0, "periodic while uncertain", hist + rp.uncertain_gain)
            tm["recovery"] = (time.perf_counter() - tr) * _ms
            if found is not None:
                cand_hist, (bx, by, bw, bh) = found
                jumped = self._reinit_at(frame, bx, by, bw, bh, "recover: better match while uncertain")
                if jumped is not None:
                    cdiag = jumped
                    conf = float(min(p.confidence.uncertain_below, max(0.0, cand_hist)))
                    kdiag = replace(kdiag, reason="re-detected while uncertain")
                else:
                    vdiag = replace(vdiag, accepted=False)
            vdiag = replace(vdiag, ms=tm["recovery"])
        return self._result(self._box_out(), status, conf, cdiag, fdiag, rdiag, mdiag, sdiag, kdiag, tm, t_start, vdiag)

    # ------------------------------------------------------------------ helpers
    def _scaling_for(self, frame: np.ndarray, box: Box) -> ScalingParams:
        """The scaling's parameters for this track (``hold``): a slower size change when the
        reviewer's box is tiny (its smaller side within ``hold.tiny`` minimal LK windows) and no
        foreground map reproduces it; then the corners' windows are mostly the background's."""
        p = self.params
        hp = p.hold
        if not hp.enabled or min(box.w, box.h) * self.s > hp.tiny * p.flow.win_min:
            return p.scaling
        cal = self._extent_cal
        if not p.extent.enabled:
            ep = p.extent
            cal = extent_mod.calibrate(frame, box, self._likelihood, ("edges", "colour"), ep.padding, ep.max_side, ep.tolerance, ep.min_contrast)
        return p.scaling if cal is not None else replace(p.scaling, max_step=min(p.scaling.max_step, hp.max_step))

    def _dcf_detect(self, frame: np.ndarray, tm: dict[str, float], centre: tuple[float, float] | None = None) -> dcf_mod.DCFDetection | None:
        """The correlation filter's peak around ``centre`` (work res; default: the box moved by
        its recent motion), or None when the stage is off."""
        if self._dcf is None:
            return None
        t = time.perf_counter()
        det = dcf_mod.detect(self._dcf, frame, self._dcf_where(centre), self._dcf_size(), self.params.dcf)
        self._frame_psr = det.psr
        tm["dcf"] = tm.get("dcf", 0.0) + (time.perf_counter() - t) * _ms
        return det

    def _dcf_where(self, centre: tuple[float, float] | None) -> tuple[float, float]:
        """The filter's search centre at its own scale: ``centre`` (work res), by default its
        own last peak moved by the box's recent motion."""
        s = self.s
        if centre is None:
            # The filter runs as a tracker of its own (from its own last peak), so the flow's
            # drift does not carry it along; the box's recent motion predicts both.
            vx, vy = (float(self._vel[0]), float(self._vel[1])) if self.params.flow.velocity_rate > 0 else (0.0, 0.0)
            centre = (self._dcf_c[0] + vx, self._dcf_c[1] + vy)
        return (centre[0] / s, centre[1] / s)

    def _dcf_ahead(self, frame: np.ndarray) -> Future | None:
        """The frame's default detection (:meth:`_dcf_detect`) started on the overlap's thread,
        its inputs taken now; None when the overlap or the filter is off."""
        if not self.overlap or self._dcf is None:
            return None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="drotrack-dcf")
        return self._pool.submit(_timed_detect, self._dcf, frame, self._dcf_where(None), self._dcf_size(), self.params.dcf)

    def _dcf_join(self, ahead: Future, tm: dict[str, float]) -> dcf_mod.DCFDetection:
        """The overlap's detection, as :meth:`_dcf_detect` would have returned it."""
        det, ms, _cpu = ahead.result()  # (its CPU is counted in update, on every path)
        self._frame_psr = det.psr
        tm["dcf"] = tm.get("dcf", 0.0) + ms
        return det

    def end_overlap(self) -> None:
        """Stop the overlap (the loop that set it ended) and join its thread."""
        self.overlap = False
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _dcf_ring(self, frame: np.ndarray, det: dcf_mod.DCFDetection, tm: dict[str, float], min_psr: float) -> dcf_mod.DCFDetection | None:
        """The filter in 8 windows around the predicted centre, ``dcf.ring`` of a window away
        (its own window reaches about a box side from the centre): the surest clear peak among
        them (``_dcf_sure`` at ``min_psr``, and above ``det``'s PSR), or None."""
        assert self._dcf is not None
        t = time.perf_counter()
        p, s = self.params.dcf, self.s
        vx, vy = (float(self._vel[0]), float(self._vel[1])) if self.params.flow.velocity_rate > 0 else (0.0, 0.0)
        cx, cy = (self._dcf_c[0] + vx) / s, (self._dcf_c[1] + vy) / s
        size = self._dcf_size()
        ox, oy = p.ring * size[0] * self._dcf.pad[0], p.ring * size[1] * self._dcf.pad[1]
        best: dcf_mod.DCFDetection | None = None
        for kx, ky in ((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
            d = dcf_mod.detect(self._dcf, frame, (cx + kx * ox, cy + ky * oy), size, p)
            if self._dcf_sure(d, min_psr) and d.psr > (det.psr if best is None else best.psr):
                best = d
        if best is not None:
            self._frame_psr = best.psr
        tm["dcf"] = tm.get("dcf", 0.0) + (time.perf_counter() - t) * _ms
        return best

    def _dcf_learn(self, frame: np.ndarray, det: dcf_mod.DCFDetection | None, conf: float, tm: dict[str, float]) -> None:
        """Move the filter's own track and teach it: at its own peak while that is clear
        (``dcf.learn_psr``), else back at the final box (the filter lost the target), which
        it learns only on a frame the tracker trusts (``dcf.learn_confidence``)."""
        if self._dcf is None:
            return
        dp = self.params.dcf
        s = self.s
        if det is not None and det.psr >= dp.learn_psr:
            self._dcf_c = (det.centre[0] * s, det.centre[1] * s)
            self._dcf_peak = det.peak if not math.isfinite(self._dcf_peak) else 0.9 * self._dcf_peak + 0.1 * det.peak
            if det.xf is not None:
                t = time.perf_counter()
                self._dcf = dcf_mod.learn_at_peak(self._dcf, det, dp)
                tm["dcf"] = tm.get("dcf", 0.0) + (time.perf_counter() - t) * _ms
                return
        else:
            self._dcf_c = (self._cx, self._cy)
            if conf < dp.learn_confidence:
                return
        t = time.perf_counter()
        self._dcf = dcf_mod.learn(self._dcf, frame, (self._dcf_c[0] / s, self._dcf_c[1] / s), self._dcf_size(), dp)
        tm["dcf"] = tm.get("dcf", 0.0) + (time.perf_counter() - t) * _ms

    def _dcf_size(self) -> tuple[float, float]:
        """The filter's window scale (full res): the box without the extent's changes, which are
        the target's shape (wings opening), not its distance (``extent``)."""
        return (self._w / self._shape[0] / self.s, self._h / self._shape[1] / self.s)

    def _dcf_sure(self, det: dcf_mod.DCFDetection | None, min_psr: float) -> bool:
        """The filter's peak is clear (PSR) and as strong as it has recently been: when the
        target vanishes, a window that is mostly background still gives a clear peak on the
        background it learnt (PSR 13 on a static field), but at a quarter of the usual height."""
        if det is None or det.psr < min_psr:
            return False
        return not math.isfinite(self._dcf_peak) or det.peak >= self.params.dcf.peak_ratio * self._dcf_peak

    def _psr_conf(self, psr: float) -> float:
        """The PSR mapped linearly onto [0, 1] between ``dcf.psr_low`` and ``dcf.psr_high``."""
        dp = self.params.dcf
        return float(min(1.0, max(0.0, (psr - dp.psr_low) / (dp.psr_high - dp.psr_low))))

    def _dcf_step(self, frame: np.ndarray, det: dcf_mod.DCFDetection, fdiag: FlowDiagnostics, cdiag: CornerDiagnostics, tm: dict[str, float], t_start: float) -> FrameResult:
        """LK lost every point but the filter's peak is clear: the box goes there, corners are
        re-selected around it, and the confidence is the filter's and the colour's."""
        p = self.params
        cx, cy = det.centre[0] * self.s, det.centre[1] * self.s
        self._track_velocity(cx, cy)
        self._cx, self._cy = cx, cy
        if p.scaling.enabled and det.scale != 1.0:
            self._w, self._h = max(self._w * det.scale, self._min_size), max(self._h * det.scale, self._min_size)
        ww, wh = self._wsize
        if not (0 <= cx < ww and 0 <= cy < wh):
            return self._declare_lost(frame, fdiag, cdiag, "target left the frame", tm, t_start)
        tc = time.perf_counter()
        cdiag = self._detect(frame, "dcf: flow lost, moved to the correlation filter's peak")
        tm["corners"] += (time.perf_counter() - tc) * _ms
        hist = self._hist_at(frame, (cx, cy), (self._w, self._h))
        conf = float(math.sqrt(self._psr_conf(det.psr) * min(1.0, max(0.0, hist))))
        self._last_conf = conf
        self._dcf_learn(frame, det, conf, tm)
        self._store_prev(frame)
        status = TrackStatus.TRACKING if conf >= p.confidence.uncertain_below else TrackStatus.UNCERTAIN
        if status is TrackStatus.TRACKING:
            self._last_good = (cx, cy, self._count)
        kdiag = ConfidenceDiagnostics(hist=max(0.0, hist), psr=det.psr, dcf_moved=True, reason="" if status is TrackStatus.TRACKING else "flow lost: on the correlation filter")
        return self._result(self._box_out(), status, conf, cdiag, fdiag, None, None, None, kdiag, tm, t_start)

    def _ncc_search(self, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float], extent: float) -> RefineResult | None:
        """The refinement search (work coordinates in and out)."""
        rp = self.params.refine
        if min(size) < rp.min_side:
            # A template of a few pixels correlates with any blob: no evidence either way.
            return None
        x0, y0, x1, y1 = search_region(centre, size, self._wsize, extent, rp.min_window)
        region = self._work_crop(frame, x0, y0, x1, y1)
        if region.shape[0] < 3 or region.shape[1] < 3:
            return None
        gray = cv2.cvtColor(region, cv2.COLOR_BGR2GRAY)
        rr = ncc_refine(gray, [self._template_gray, self._recent_gray], size, (centre[0] - x0, centre[1] - y0), rp)
        if rr is None:
            return None
        return dataclasses.replace(rr, peak=(rr.peak[0] + x0, rr.peak[1] + y0))

    def _median_flow_step(self, frame: np.ndarray, mf: tuple[float, float, float, int, float], fdiag: FlowDiagnostics, cdiag: CornerDiagnostics, tm: dict[str, float], t_start: float) -> FrameResult:
        """Every corner was lost but the grid's Median Flow holds: move by it, re-select corners
        at the moved box, and report the frame ``uncertain`` when its appearance is weak."""
        p = self.params
        self._track_velocity(self._cx + mf[0], self._cy + mf[1])
        self._cx, self._cy = self._cx + mf[0], self._cy + mf[1]
        if p.scaling.enabled:
            k = min(1.0 + p.scaling.max_step, max(1.0 - p.scaling.max_step, mf[2]))
            self._w, self._h = max(self._w * k, self._min_size), max(self._h * k, self._min_size)
        ww, wh = self._wsize
        if not (0 <= self._cx < ww and 0 <= self._cy < wh):
            return self._declare_lost(frame, fdiag, cdiag, "target left the frame", tm, t_start)
        tc = time.perf_counter()
        cdiag = self._detect(frame, "redetect: corners lost, moved by the grid's median flow")
        tm["corners"] += (time.perf_counter() - tc) * _ms
        hist = self._hist_at(frame, (self._cx, self._cy), (self._w, self._h))
        fb_c = math.exp(-mf[4] / p.confidence.fb_scale)
        conf = float(min(1.0, max(0.0, (fb_c * max(0.0, hist)) ** 0.5)) * 0.5)
        self._store_prev(frame)
        self._last_conf = conf
        status = TrackStatus.TRACKING if conf >= p.confidence.uncertain_below else TrackStatus.UNCERTAIN
        kdiag = ConfidenceDiagnostics(fb=fb_c, hist=max(0.0, hist), reason="" if status is TrackStatus.TRACKING else "corners lost, median flow only")
        return self._result(self._box_out(), status, conf, cdiag, replace(fdiag, dx=mf[0], dy=mf[1]), None, None, None, kdiag, tm, t_start)

    def _aspect_step(self, anchors: np.ndarray, pts: np.ndarray, w: float, h: float) -> tuple[float, float]:
        """Move the box's aspect toward the corners' (x-spread / y-spread ratio since the
        anchor frame, times the anchor's aspect), at most ``max_step`` per frame, keeping its
        area: a car turning from portrait to landscape (car14 ~200) no longer keeps its old
        shape at IoU 0.45."""
        sx, sy = point_scale_xy(anchors, pts)
        if not (math.isfinite(sx) and math.isfinite(sy)) or sx <= 0 or sy <= 0:
            return w, h
        target = self._anchor_aspect * sx / sy
        k = target / (w / h)
        m = 1.0 + self.params.scaling.max_step
        k = min(m, max(1.0 / m, k))
        r = math.sqrt(k)
        return w * r, h / r

    def _recentre(self, frame: np.ndarray, cur_gray: np.ndarray, org: tuple[int, int], cx: float, cy: float, w: float, h: float) -> tuple[float, float, bool]:
        """The box centre moved ``recentre.blend`` of the way to its target-coloured pixels'
        centroid (work res in and out; :mod:`~drotrack_annotate.tracker.recentre`), with
        ``recentre.gate`` only while the box has moved like the background for a while."""
        rp = self.params.recentre
        s = self.s
        nx, ny = cx, cy
        if self._bg_lock.frame != self._count - 1:
            self._bg_lock.reset()  # a jump, a coast or a loss since: the motion runs afresh (the camera's points were reset in update)
        self._bg_lock.frame = self._count
        if not rp.gate or self._bg_lock.locked:
            # Measured over the box grown by ``reach``: by the time the lock has filled, the
            # target has partly left the box it slid off (truck4_1: 6 px of a 12-px box).
            sh = recentre_mod.colour_shift(frame, self._likelihood, (cx / s, cy / s), (rp.reach * w / s, rp.reach * h / s), rp.base)  # type: ignore[arg-type]
            if sh is not None and sh.mean_likelihood >= rp.min_likelihood and (rp.below_first >= 1.0 or sh.mean_likelihood < rp.below_first * self._lik0):
                nx, ny = cx + rp.blend * (sh.cx * s - cx), cy + rp.blend * (sh.cy * s - cy)
        if rp.gate:
            # This frame's camera estimate (update: the corners followed along the target's LK).
            cam = None if self._frame_cam is None else displacement(self._frame_cam, (self._cx - self._w / 2, self._cy - self._h / 2, self._w, self._h), org)
            ex, ey = (nx, ny) if rp.count_shift else (cx, cy)
            self._bg_lock.push(None if cam is None else (ex - self._cx - cam[0], ey - self._cy - cam[1]))
        return nx, ny, (nx, ny) != (cx, cy)

    def _drop_background(self, new: np.ndarray, good: np.ndarray, cur_gray: np.ndarray, org: tuple[int, int]) -> np.ndarray:
        """``good`` less the points that have moved like the background since their selection
        (``background``; ROI coordinates in; the sums are kept for the next frame's points)."""
        bp = self.params.background
        n = len(self._points)
        if getattr(self, "_bg_next", None) is None or self._bg_frame != self._count - 1 or not np.array_equal(self._bg_next, self._points):
            # New points (a selection, a replenish) or a gap: their sums start now.
            self._bg_acc, self._bg_age = np.zeros((n, 2), np.float64), np.zeros(n, np.int32)
        self._bg_frame = self._count
        x0, y0 = org
        old = self._points - np.array([x0, y0], np.float32)
        if self._frame_cam_done:
            m = self._frame_cam  # this frame's estimate, made for the flow's prediction or the re-centring
        else:
            m = camera_transform(self._prev_gray, cur_gray, (self._cx - self._w / 2 - x0, self._cy - self._h / 2 - y0, self._w, self._h), self.params.flow, max_side=128)
            self._frame_cam, self._frame_cam_done = m, True
        if m is None:
            # No background to compare with (sky, open water): nothing is judged, sums restart.
            self._bg_acc, self._bg_age = np.zeros((n, 2), np.float64), np.zeros(n, np.int32)
        else:
            pred = old.astype(np.float64) @ m[:, :2].T + m[:, 2]
            self._bg_acc = self._bg_acc + (new - pred)
            self._bg_age = self._bg_age + 1
        bg = recentre_mod.background_points(self._bg_acc, self._bg_age, bp.min_age, bp.tol, bp.target_motion) & good
        keep = good & ~bg
        if not keep.any():
            keep = good
        # The survivors' sums follow them (the caller keeps new[keep] as the next points).
        self._bg_acc, self._bg_age = self._bg_acc[keep], self._bg_age[keep]
        self._bg_next = (new[keep] + np.array([x0, y0], np.float32)).astype(np.float32)
        return keep

    def _track_velocity(self, cx: float, cy: float) -> None:
        r = self.params.flow.velocity_rate
        if r > 0:
            d = np.array([cx - self._cx, cy - self._cy])
            self._vel = (1 - r) * self._vel + r * d
            if self._cam is not None:
                self._rel_vel = (1 - r) * self._rel_vel + r * (d - np.array(self._cam))

    def _hist_at(self, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float]) -> float:
        """Histogram similarity (first-frame RT or recent appearance) of the box at ``centre``."""
        x, y = centre[0] - size[0] / 2, centre[1] - size[1] / 2
        return self._appearance(corners_mod.color_hist(self._work_crop(frame, x, y, x + size[0], y + size[1]), self.params.corners.hist_bins))

    def _coast(self, frame: np.ndarray, fdiag: FlowDiagnostics, cdiag: CornerDiagnostics, tm: dict[str, float], t_start: float, beat: float = -1.0) -> FrameResult | None:
        """The flow lost every point (or barely holds): carry the track to the templates' NCC
        peak in a wider window when it is plausible and its NCC beats ``beat``
        (``uncertain``), else None (the caller declares lost or keeps the flow's box)."""
        p = self.params
        t = time.perf_counter()
        pred = (self._cx + float(self._vel[0]), self._cy + float(self._vel[1]))
        rr = self._ncc_search(frame, pred, (self._w, self._h), p.refine.coast_extent)
        tm["refine"] = tm.get("refine", 0.0) + (time.perf_counter() - t) * _ms
        if rr is None or rr.peak_ncc < max(p.refine.coast_ncc, beat):
            return None
        if self._hist_at(frame, rr.peak, (self._w, self._h)) < p.refine.coast_hist:
            return None
        self._track_velocity(*rr.peak)
        self._cx, self._cy = rr.peak
        tc = time.perf_counter()
        cdiag = self._detect(frame, "coast: flow lost, moved to the template's NCC peak")
        tm["corners"] += (time.perf_counter() - tc) * _ms
        self._store_prev(frame)
        conf = float(min(p.confidence.uncertain_below, max(0.0, rr.peak_ncc) * 0.5))
        self._last_conf = conf
        why = "flow lost: coasting on the template match" if beat < 0 else "low confidence: jumped to a better template match"
        kdiag = ConfidenceDiagnostics(ncc=rr.peak_ncc, moved=True, reason=why)
        return self._result(self._box_out(), TrackStatus.UNCERTAIN, conf, cdiag, fdiag, None, None, None, kdiag, tm, t_start)

    def _work_crop(self, frame: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        """Crop [x0, x1) x [y0, y1) in *work* coordinates (half size: crop full-res, then halve)."""
        if not self.params.half_size:
            return corners_mod.crop(frame, x0, y0, x1, y1)
        ww, wh = self._wsize
        a, b = max(0, min(ww, int(round(x0)))), max(0, min(wh, int(round(y0))))
        c, d = max(0, min(ww, int(round(x1)))), max(0, min(wh, int(round(y1))))
        if c <= a or d <= b:
            return frame[0:0, 0:0]
        full = frame[2 * b : 2 * d, 2 * a : 2 * c]
        return cv2.resize(full, (c - a, d - b), interpolation=cv2.INTER_AREA)

    def _appearance(self, hist: np.ndarray) -> float:
        """Histogram correlation of a box to the template: the best of the first-frame RT and
        the recent appearance (a gull's wings, a turning car change colour proportions)."""
        return max(
            corners_mod.hist_similarity(self._template_hist, hist),
            corners_mod.hist_similarity(self._recent_hist, hist),
        )

    def _surround_similarity(self, frame: np.ndarray, x: float, y: float, w: float, h: float) -> float:
        """Best histogram correlation of the template with the four box-sized windows beside it."""
        best = -1.0
        for dx, dy in ((-w, 0.0), (w, 0.0), (0.0, -h), (0.0, h)):
            c = self._work_crop(frame, x + dx, y + dy, x + dx + w, y + dy + h)
            if c.shape[0] * c.shape[1] >= 0.5 * w * h:  # mostly inside the frame
                best = max(best, corners_mod.hist_similarity(self._template_hist, corners_mod.color_hist(c, self.params.corners.hist_bins)))
        return best

    def _box_tuple(self) -> tuple[float, float, float, float]:
        return (self._cx - self._w / 2, self._cy - self._h / 2, self._w, self._h)

    def _box_out(self) -> Box:
        """The current box in full-resolution coordinates, clipped to the frame."""
        x, y, w, h = self._box_tuple()
        b = Box(x / self.s, y / self.s, w / self.s, h / self.s)
        c = b.clipped(*self._full_size)
        return c if not c.is_empty() else b

    def _store_prev(self, frame: np.ndarray) -> None:
        """Keep the ROI around the current box (grey and colour) for the next update."""
        self._roi = roi_around(self._box_tuple(), self._wsize[0], self._wsize[1], self.params.flow)
        x0, y0, x1, y1 = self._roi
        self._prev_bgr = self._work_crop(frame, x0, y0, x1, y1).copy()
        self._prev_gray = cv2.cvtColor(self._prev_bgr, cv2.COLOR_BGR2GRAY) if self._prev_bgr.size else np.zeros((0, 0), np.uint8)

    def _select(self, region: np.ndarray, ox: float, oy: float) -> CornerDiagnostics:
        """Run stage 1 on ``region`` (work-res BGR whose origin is (ox, oy)) for the current box."""
        self._since_detect = 0
        x, y, w, h = self._box_tuple()
        sel, diag = corners_mod.select_corners(region, (x - ox, y - oy, w, h), self.params.corners, [self._template_hist, self._recent_hist])
        self._points = (sel.points + np.array([ox, oy], np.float32)).astype(np.float32)
        self._offsets = anchor_offsets(self._points, (self._cx, self._cy), self._h)
        self._h_ref = self._h
        self._anchor_pts, self._anchor_h, self._anchor_aspect = self._points.copy(), self._h, self._w / self._h
        self._unverified = not diag.accepted
        return diag

    def _detect(self, frame: np.ndarray, reason: str) -> CornerDiagnostics:
        """Stage 1 on the current frame around the current box (init, replenish)."""
        x, y, w, h = self._box_tuple()
        ox, oy = max(0, int(math.floor(x - w))), max(0, int(math.floor(y - h)))
        region = self._work_crop(frame, ox, oy, x + 2 * w, y + 2 * h)
        return replace(self._select(region, ox, oy), reason=reason)

    def _detect_prev(self, reason: str) -> CornerDiagnostics:
        """Stage 1 on the stored previous ROI around the last good box."""
        x0, y0, _, _ = self._roi
        return replace(self._select(self._prev_bgr, x0, y0), reason=reason)

    def _maybe_fcm(
        self,
        frame: np.ndarray,
        centre: tuple[float, float],
        size: tuple[float, float],
        flow_conf: float,
        redetected: bool,
        tm: dict[str, float],
    ) -> tuple[FCMDiagnostics, tuple[float, float, float, float] | None]:
        fp = self.params.fcm
        tm["fcm"], tm["cnn"] = 0.0, 0.0
        avail = self._extractor is not None
        if not fp.enabled:
            return FCMDiagnostics(ran=False, reason="variant without FCM", cnn_available=avail), None
        if self._since_fcm < fp.min_interval:
            return FCMDiagnostics(ran=False, reason=f"ran {self._since_fcm} frames ago", cnn_available=avail), None
        if flow_conf < fp.run_below_confidence:
            why = f"flow confidence {flow_conf:.2f} < {fp.run_below_confidence:g}"
        elif redetected:
            why = "corners re-detected"
        elif fp.run_every and self._since_fcm >= fp.run_every:
            why = f"periodic (every {fp.run_every} frames)"
        else:
            return FCMDiagnostics(ran=False, reason="flow confident", cnn_available=avail), None
        self._since_fcm = 0
        t = time.perf_counter()
        cx, cy = centre
        w, h = size
        # Tiny targets still get a search area FCM can find segments in.
        sw, sh = max(w * fp.search_scale, fp.min_search), max(h * fp.search_scale, fp.min_search)
        ax0, ay0 = max(0, int(round(cx - sw / 2))), max(0, int(round(cy - sh / 2)))
        area = self._work_crop(frame, ax0, ay0, cx + sw / 2, cy + sh / 2)
        if area.shape[0] < 4 or area.shape[1] < 4:
            tm["fcm"] = (time.perf_counter() - t) * _ms
            return FCMDiagnostics(ran=False, reason="search area outside the frame", cnn_available=avail), None
        r = min(1.0, fp.max_side / max(area.shape[:2]))
        small = cv2.resize(area, (max(4, int(area.shape[1] * r)), max(4, int(area.shape[0] * r))), interpolation=cv2.INTER_AREA) if r < 1 else area
        rx, ry = area.shape[1] / small.shape[1], area.shape[0] / small.shape[0]
        lab = cv2.cvtColor(small, cv2.COLOR_BGR2Lab)
        res = sifcm(lab, fp)
        box_area = w * h
        # Each segment proposes a position: its centre, with a window of the current box size
        # around it, so that it is compared with the template like for like (the template
        # holds the object *and* its background). Its own box proposes a size when it is
        # object-sized.
        segs: list[tuple[float, float, float, float]] = []
        for sg in sorted(segments(res.labels, fp.clusters, fp.morph_kernel), key=lambda g: -g.pixels):
            bx, by, bw, bh = sg.box
            b = (ax0 + bx * rx, ay0 + by * ry, bw * rx, bh * ry)
            if fp.min_area_ratio * box_area <= b[2] * b[3] <= fp.max_area_ratio * box_area:
                segs.append(b)
            if len(segs) >= fp.max_candidates:
                break
        tm["fcm"] = (time.perf_counter() - t) * _ms
        base = dict(ran=True, reason=why, iterations=res.iterations, converged=res.converged, segments=len(segs), cnn_available=avail, ms_fcm=tm["fcm"],
                    search_area=[ax0 / self.s, ay0 / self.s, sw / self.s, sh / self.s])
        if not segs:
            return FCMDiagnostics(**base), None  # type: ignore[arg-type]
        t = time.perf_counter()
        windows = [(b[0] + b[2] / 2 - w / 2, b[1] + b[3] / 2 - h / 2, w, h) for b in segs]
        # The flow box goes through the same test: a segment is used only when it looks
        # more like the template than the box we already have.
        windows.append((cx - w / 2, cy - h / 2, w, h))
        if self._extractor is not None and self._template_emb is not None:
            s = self.s
            crops = [corners_mod.crop(frame, b[0] / s, b[1] / s, (b[0] + b[2]) / s, (b[1] + b[3]) / s) for b in windows]
            keep = [i for i, c in enumerate(crops) if c.shape[0] >= 2 and c.shape[1] >= 2]
            sims = np.full(len(windows), -1.0, np.float32)
            if keep:
                from drotrack_annotate.tracker.features import cosine_similarities

                feats = self._extractor.embed([crops[i] for i in keep])
                sims[keep] = cosine_similarities(self._template_emb, feats)
            kind, thr = "cnn", fp.min_similarity
        else:
            sims = np.array(
                [
                    self._appearance(corners_mod.color_hist(self._work_crop(frame, b[0], b[1], b[0] + b[2], b[1] + b[3]), self.params.corners.hist_bins))
                    for b in windows
                ],
                np.float32,
            )
            kind, thr = "hist", fp.min_hist_similarity
        tm["cnn"] = (time.perf_counter() - t) * _ms
        baseline = float(sims[-1])
        sims = sims[:-1]
        best = int(np.argmax(sims))
        gain = fp.min_gain if kind == "cnn" else fp.min_hist_gain
        used = bool(sims[best] >= thr and sims[best] > baseline + gain)
        diag = FCMDiagnostics(
            **base,  # type: ignore[arg-type]
            similarities=[float(v) for v in sims[:16]],
            similarity_kind=kind,
            baseline=baseline,
            chosen=best,
            used=used,
            ms_cnn=tm["cnn"],
        )
        sb = segs[best]
        # Histograms ignore shape, so only the CNN's choice may also set the size.
        size_ok = kind == "cnn" and 0.5 * box_area <= sb[2] * sb[3] <= 2.0 * box_area
        target = (sb[0], sb[1], sb[2], sb[3]) if size_ok else windows[best]
        diag = replace(diag, segment_box=[float(v) / self.s for v in target])
        # Keep the target's centre at the segment's centre either way.
        return diag, (target if used else None)

    def _declare_lost(
        self,
        frame: np.ndarray,
        fdiag: FlowDiagnostics,
        cdiag: CornerDiagnostics,
        reason: str,
        tm: dict[str, float],
        t_start: float,
        kdiag: ConfidenceDiagnostics | None = None,
        confidence: float = 0.0,
    ) -> FrameResult:
        # The last good box stays the place where recovery looks; the result carries no box.
        self._lost = True
        self._lost_frames = 0
        # The recovery matches the template and the filter, which know the target at its
        # distance, not the extent's shape changes (``extent``: 0.95 on car14 put the re-entered
        # car below the search's peaks): the lost box is the size without them, and the fits
        # before the loss do not carry over to the re-found target.
        self._w, self._h = self._w / self._shape[0], self._h / self._shape[1]
        self._shape, self._extent_prev, self._extent_recent = (1.0, 1.0), None, ()
        self._carry = reentry_mod.shrink(frame, self.params.reentry) if self.params.reentry.enabled else None
        k = replace(kdiag, reason=reason) if kdiag is not None else ConfidenceDiagnostics(reason=reason)
        return self._result(None, TrackStatus.LOST, confidence, cdiag, fdiag, None, None, None, k, tm, t_start)

    def _search(
        self, frame: np.ndarray, frames_lost: int, reason: str, need_extra: float = -1.0, strict: bool = False
    ) -> tuple[RecoveryDiagnostics, tuple[float, tuple[float, float, float, float]] | None]:
        """Template matching in the widening window, then the appearance tests on the peaks.

        A candidate passes when its NCC reaches ``min_ncc``, its histogram correlation with the
        first-frame RT reaches ``max(recover_similarity, surroundings + recover_margin,
        need_extra)`` (a look-alike of another colour fails here) and, with the CNN on, its
        cosine similarity reaches ``fcm.min_similarity``. When colour cannot pass (the
        surroundings term > 1, or ``strict``), only the best peak may, with NCC >= ``strict_ncc`` and
        ``peak_margin`` above the runner-up (the CNN test still applies; the histogram one
        only as ``need_extra``). Returns the diagnostics and (hist, work-res box) of the best
        passing candidate by NCC, or None.
        """
        p = self.params
        rp = p.recovery
        t = time.perf_counter()
        centre, since = (self._cx, self._cy), frames_lost
        if frames_lost > 0 and rp.from_last_confident and self._last_good is not None:
            # A track that slid off at low confidence before it was lost (Gull2: ~200 px onto
            # the sky) is looked for where it was last seen confidently, the window grown by
            # the frames since then.
            gx, gy, gcount = self._last_good
            centre, since = (gx, gy), self._count - gcount
        win = search_window(centre, (self._w, self._h), since, self._wsize, rp)
        x0, y0, x1, y1 = win
        s = self.s
        wdiag = [x0 / s, y0 / s, (x1 - x0) / s, (y1 - y0) / s]
        need = max(p.confidence.recover_similarity, self._bg_sim + p.confidence.recover_margin, need_extra)
        # Colour that cannot pass (its surroundings look like the template, as for most small
        # targets) hands the decision to the shape: a strict, unambiguous NCC peak.
        by_shape = need > 1.0
        if by_shape:
            # The histogram of a mostly-background box says little either way; an uncertain
            # track still only jumps to a place whose colour beats its own box's.
            need = need_extra
        region = self._work_crop(frame, x0, y0, x1, y1)
        peaks = match_candidates(region, [self._template, self._recent_patch], (self._w, self._h), rp)
        runner_up = peaks[1].ncc if len(peaks) > 1 else -1.0
        if by_shape:
            shape_ok = [i == 0 and c.ncc >= rp.strict_ncc and c.ncc >= runner_up + rp.peak_margin for i, c in enumerate(peaks)]
        else:
            shape_ok = [c.ncc >= rp.min_ncc for c in peaks]
        # Every peak is reported (the reviewer sees what was rejected); only NCC-passing ones
        # are verified further.
        cands = peaks
        boxes = [(c.box[0] + x0, c.box[1] + y0, c.box[2], c.box[3]) for c in cands]
        hists = [
            corners_mod.hist_similarity(self._template_hist, corners_mod.color_hist(self._work_crop(frame, b[0], b[1], b[0] + b[2], b[1] + b[3]), p.corners.hist_bins))
            for b in boxes
        ]
        ok = [so and hv >= need for so, hv in zip(shape_ok, hists)]
        if strict and not by_shape:
            # The target out of view (``strict``): colour by a margin more, or the shape test too.
            unique = [i == 0 and c.ncc >= rp.strict_ncc and c.ncc >= runner_up + rp.peak_margin for i, c in enumerate(peaks)]
            ok = [o and (hv >= need + p.confidence.recover_margin or u) for o, hv, u in zip(ok, hists, unique)]
        psrs: list[float] = []
        if frames_lost > 0 and not any(ok):
            floor = p.reentry.verify_hist + (p.confidence.recover_margin if strict else 0.0)
            psrs = self._dcf_confirm(frame, peaks, boxes, hists, ok, floor)
        cnns: list[float] = []
        if any(ok) and self._extractor is not None and self._template_emb is not None:
            from drotrack_annotate.tracker.features import cosine_similarities

            crops = [corners_mod.crop(frame, b[0] / s, b[1] / s, (b[0] + b[2]) / s, (b[1] + b[3]) / s) for b in boxes]
            keep = [i for i, c in enumerate(crops) if c.shape[0] >= 2 and c.shape[1] >= 2]
            sims = np.full(len(boxes), -1.0, np.float32)
            if keep:
                sims[keep] = cosine_similarities(self._template_emb, self._extractor.embed([crops[i] for i in keep]))
            cnns = [float(v) for v in sims]
            ok = [o and c >= p.fcm.min_similarity for o, c in zip(ok, cnns)]
        chosen = next((i for i, o in enumerate(ok) if o), -1)
        diag = RecoveryDiagnostics(
            ran=True,
            reason=reason + (" (by shape: colour cannot tell the target from its surroundings)" if by_shape else ""),
            frames_lost=frames_lost,
            window=wdiag,
            candidates=[[v / s for v in b] for b in boxes],
            ncc=[c.ncc for c in cands],
            hist=hists,
            psr=psrs,
            cnn=cnns,
            need_hist=need,
            runner_up=runner_up,
            chosen=chosen,
            accepted=chosen >= 0,
            ms=(time.perf_counter() - t) * _ms,
        )
        return diag, ((hists[chosen], boxes[chosen]) if chosen >= 0 else None)

    def _cnn_redetect(self, frame: np.ndarray) -> tuple[CornerDiagnostics, float] | None:
        """The CNN similarity search over the wide window; the track moves to its best peak when
        that is unambiguous and its colour matches. Returns (corners, similarity) or None."""
        from drotrack_annotate.tracker.redetect import STRIDE, search

        rp = self.params.recovery
        s = self.s
        if self._redetector_future is not None:
            self._redetector, self._redetector_future = self._redetector_future.result(), None
        if self._redetector is None:
            return None
        if not self._cnn_tpls:
            from drotrack_annotate.tracker.redetect import make_template

            made = [make_template(self._redetector, c[0], c[1], rp.cnn_cells, STRIDE[rp.cnn_layer]) for c in self._cnn_ctx if c is not None]
            self._cnn_tpls = [t for t in made if t is not None]
        if not self._cnn_tpls:
            return None
        peaks, _ = search(self._redetector, frame, (self._cx / s, self._cy / s), (self._w / s, self._h / s), self._cnn_tpls, STRIDE[rp.cnn_layer], rp.cnn_max_side)
        if not peaks:
            return None
        runner_up = peaks[1].sim if len(peaks) > 1 else -1.0
        best = peaks[0]
        if best.sim < rp.cnn_min_sim or best.sim < runner_up + rp.cnn_margin:
            return None
        cx, cy = best.centre[0] * s, best.centre[1] * s
        if self._hist_at(frame, (cx, cy), (self._w, self._h)) < rp.cnn_min_hist:
            return None
        cdiag = self._reinit_at(frame, cx - self._w / 2, cy - self._h / 2, self._w, self._h, "recover: re-detected by CNN appearance")
        return None if cdiag is None else (cdiag, best.sim)

    def _reinit_at(self, frame: np.ndarray, x: float, y: float, w: float, h: float, reason: str) -> CornerDiagnostics | None:
        """Move the track to the work-res box (x, y, w, h) when corners are accepted there."""
        old = (self._cx, self._cy, self._w, self._h)
        # _detect replaces the points and their anchors even when nothing passes; a rejected
        # jump must restore them too, or the next frame tracks the rejected place's corner.
        kept = (self._points, self._offsets, self._h_ref, self._anchor_pts, self._anchor_h, self._anchor_aspect, self._unverified, self._since_detect)
        self._cx, self._cy, self._w, self._h = x + w / 2, y + h / 2, w, h
        cdiag = self._detect(frame, reason)
        if not cdiag.accepted:
            self._cx, self._cy, self._w, self._h = old
            self._points, self._offsets, self._h_ref, self._anchor_pts, self._anchor_h, self._anchor_aspect, self._unverified, self._since_detect = kept
            return None
        self._anchor_h, self._anchor_aspect = self._h, self._w / self._h
        self._dcf_c = (self._cx, self._cy)
        self._vel = np.zeros(2, np.float64)  # a jump is no motion to extrapolate
        self._rel_vel = np.zeros(2, np.float64)
        self._store_prev(frame)
        return cdiag

    def _try_recover(self, frame: np.ndarray, t_start: float) -> FrameResult:
        """While lost: search the widening window; failing that, check the last good box."""
        p = self.params
        self._lost_frames += 1
        tm: dict[str, float] = {}
        if self._carry is not None:
            self._carry_lost(frame, tm)
        vdiag = None
        rp = p.recovery
        # A long loss is searched every sparse_every frames only: the search is most of a lost
        # frame's cost, and a target found one or two frames later costs the reviewer nothing.
        due = self._lost_frames <= rp.sparse_after or (self._lost_frames - rp.sparse_after) % rp.sparse_every == 0
        ww, wh = self._wsize
        # Carried out of the picture (reentry), the target can only come back in at the edge; the
        # window's part inside the frame is searched, but a candidate's colour needs a margin more
        # (or the shape test on top): by colour alone (0.71 for 0.65) it took the road beside
        # car14's last sliver at the top edge, 20 frames before the car came back.
        out_of_view = self._carry is not None and not (0 <= self._cx < ww and 0 <= self._cy < wh)
        if rp.enabled and due:
            t = time.perf_counter()
            vdiag, found = self._search(frame, self._lost_frames, "lost (out of view)" if out_of_view else "lost", strict=out_of_view)
            if found is not None:
                hist, (bx, by, bw, bh) = found
                cdiag = self._reinit_at(frame, bx, by, bw, bh, "recover: template matched in the search window")
                tm["recovery"] = (time.perf_counter() - t) * _ms
                vdiag = replace(vdiag, ms=tm["recovery"])
                if cdiag is not None:
                    self._lost = False
                    conf = float(min(p.confidence.uncertain_below, max(0.0, hist)))
                    kdiag = ConfidenceDiagnostics(hist=max(0.0, hist), reason="recovered")
                    return self._result(self._box_out(), TrackStatus.UNCERTAIN, conf, cdiag, FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
                vdiag = replace(vdiag, accepted=False)
            tm["recovery"] = (time.perf_counter() - t) * _ms
            vdiag = replace(vdiag, ms=tm["recovery"])
        if self._dcf is not None and p.dcf.recover_psr > 0:
            # The filter's window around the last box: a clear peak resumes the track there.
            det = self._dcf_detect(frame, tm, (self._cx, self._cy))
            if det is not None and det.psr >= p.dcf.recover_psr:
                bx, by = det.centre[0] * self.s - self._w / 2, det.centre[1] * self.s - self._h / 2
                cdiag = self._reinit_at(frame, bx, by, self._w, self._h, "recover: correlation filter peak near the last box")
                if cdiag is not None:
                    self._lost = False
                    conf = float(min(p.confidence.uncertain_below, self._psr_conf(det.psr)))
                    kdiag = ConfidenceDiagnostics(psr=det.psr, dcf_moved=True, reason="recovered (correlation filter)")
                    return self._result(self._box_out(), TrackStatus.UNCERTAIN, conf, cdiag, FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
        if rp.enabled and self._cnn_ctx and (self._lost_frames - 1) % rp.cnn_every == 0:
            # The wide CNN search, on its own sparse schedule (it costs a forward pass).
            t = time.perf_counter()
            got = self._cnn_redetect(frame)
            ms = (time.perf_counter() - t) * _ms
            tm["recovery"] = tm.get("recovery", 0.0) + ms
            if got is not None:
                cdiag, sim = got
                vdiag = RecoveryDiagnostics(ran=True, reason="lost: re-detected by CNN appearance", frames_lost=self._lost_frames, cnn=[sim], chosen=0, accepted=True, ms=tm["recovery"])
                self._lost = False
                conf = float(min(p.confidence.uncertain_below, max(0.0, sim)))
                kdiag = ConfidenceDiagnostics(cnn=sim, reason="recovered (CNN re-detection)")
                return self._result(self._box_out(), TrackStatus.UNCERTAIN, conf, cdiag, FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
        if not (0 <= self._cx < ww and 0 <= self._cy < wh):
            # Carried out of the picture by the camera (reentry): nothing to check at the box.
            kdiag = ConfidenceDiagnostics(reason="lost: out of view")
            return self._result(None, TrackStatus.LOST, 0.0, CornerDiagnostics(), FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
        t = time.perf_counter()
        x, y, w, h = self._box_tuple()
        # The first-frame RT only: a recent appearance may have learnt the background.
        hist = corners_mod.hist_similarity(
            self._template_hist, corners_mod.color_hist(self._work_crop(frame, x, y, x + w, y + h), p.corners.hist_bins)
        )
        tm["confidence"] = (time.perf_counter() - t) * _ms
        kdiag = ConfidenceDiagnostics(hist=max(0.0, hist), reason="lost")
        need = max(p.confidence.recover_similarity, self._bg_sim + p.confidence.recover_margin)
        if hist < need:
            return self._result(None, TrackStatus.LOST, 0.0, CornerDiagnostics(), FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
        tc = time.perf_counter()
        cdiag = self._detect(frame, "recover: template matched at the last box")
        tm["corners"] = (time.perf_counter() - tc) * _ms
        if not cdiag.accepted:
            return self._result(None, TrackStatus.LOST, 0.0, cdiag, FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)
        self._lost = False
        self._store_prev(frame)
        conf = float(min(p.confidence.uncertain_below, max(0.0, hist)))
        kdiag = ConfidenceDiagnostics(hist=max(0.0, hist), reason="recovered")
        return self._result(self._box_out(), TrackStatus.UNCERTAIN, conf, cdiag, FlowDiagnostics(), None, None, None, kdiag, tm, t_start, vdiag)

    def _dcf_confirm(self, frame: np.ndarray, peaks: list, boxes: list[tuple[float, float, float, float]], hists: list[float], ok: list[bool], floor: float) -> list[float]:
        """A second opinion on the NCC's candidates of a lost target (``reentry.verify_psr``): a
        candidate wholly inside the frame, whose colour reaches ``floor`` (``reentry.verify_hist``,
        without the surroundings' margin, which a small target's box, mostly background, cannot
        pass; ``confidence.recover_margin`` more while out of view) and around which the
        correlation filter peaks on it (within half a box side), clearly and high enough against
        its recent level. Only a single such candidate is marked in ``ok``: two that both pass
        are a look-alike and the target (or two look-alikes), and the track stays lost. Returns
        the filter's PSR per candidate (NaN where it was not checked).

        The grey NCC of a small template alone is not enough (its by-shape test wants an
        unambiguous 0.8, which a target that turned a little never reaches), and neither is the
        filter alone (a window of background it learnt can peak clearly); two appearance models
        that agree on the place, with the colour, are."""
        rp, ep = self.params.recovery, self.params.reentry
        out: list[float] = []
        if self._dcf is None or not ep.enabled or ep.verify_psr <= 0:
            return out
        s = self.s
        level = self._dcf_peak if math.isfinite(self._dcf_peak) else 0.0
        sure: list[int] = []
        ww, wh = self._wsize
        for i, (c, b, hv) in enumerate(zip(peaks, boxes, hists)):
            inside = b[0] >= 0 and b[1] >= 0 and b[0] + b[2] <= ww and b[1] + b[3] <= wh
            # At the frame's edge the filter's window is partly replicated border: no evidence.
            if c.ncc < rp.min_ncc or hv < floor or not inside:
                out.append(float("nan"))
                continue
            cx, cy = b[0] + b[2] / 2, b[1] + b[3] / 2
            det = dcf_mod.detect(self._dcf, frame, (cx / s, cy / s), (b[2] / s, b[3] / s), self.params.dcf)
            out.append(det.psr)
            near = math.hypot(det.centre[0] * s - cx, det.centre[1] * s - cy) <= 0.5 * math.sqrt(b[2] * b[3])
            if near and det.psr >= ep.verify_psr and det.peak >= ep.verify_peak * level:
                sure.append(i)
        if len(sure) == 1:
            ok[sure[0]] = True
        return out

    def _leaving(self) -> bool:
        """The box moved on by its recent motion is mostly outside the frame (``reentry.leave_below``)."""
        rp = self.params.reentry
        if not rp.enabled or rp.leave_below <= 0:
            return False
        x, y = self._cx + float(self._vel[0]) - self._w / 2, self._cy + float(self._vel[1]) - self._h / 2
        ww, wh = self._wsize
        inside = max(0.0, min(x + self._w, ww) - max(x, 0.0)) * max(0.0, min(y + self._h, wh) - max(y, 0.0))
        return inside < rp.leave_below * self._w * self._h

    def _carry_lost(self, frame: np.ndarray, tm: dict[str, float]) -> None:
        """Move the lost target's last box with the camera (``reentry``): the recovery looks
        where the target is on the ground now, not where it was in the picture."""
        t = time.perf_counter()
        rp = self.params.reentry
        cur = reentry_mod.shrink(frame, rp)
        hm = reentry_mod.camera_homography(self._carry, cur, rp)  # type: ignore[arg-type]
        self._carry = cur
        if hm is not None:
            s = self.s
            (cx, cy), k = reentry_mod.carry((self._cx / s, self._cy / s), (self._w / s, self._h / s), hm)
            # A still camera's fit is a few hundredths of a pixel off identity: left alone, so a
            # static scene's search stays exactly where the target was lost.
            if math.hypot(cx - self._cx / s, cy - self._cy / s) >= 0.25:
                self._cx, self._cy = cx * s, cy * s
            if rp.scale and 0.5 < k < 2.0:
                self._w, self._h = max(self._w * k, self._min_size), max(self._h * k, self._min_size)
        tm["recovery"] = tm.get("recovery", 0.0) + (time.perf_counter() - t) * _ms

    def _result(self, box, status, conf, cdiag, fdiag, rdiag, mdiag, sdiag, kdiag, tm, t_start, vdiag=None) -> FrameResult:  # type: ignore[no-untyped-def]
        tot = (time.perf_counter() - t_start) * _ms
        if kdiag is not None and math.isfinite(self._frame_psr) and not math.isfinite(kdiag.psr):
            kdiag = replace(kdiag, psr=self._frame_psr)
        if kdiag is not None and box is not None and self._likelihood is not None and self._frame is not None and self.queue_signals:
            t = time.perf_counter()
            kdiag = replace(kdiag, spill=extent_mod.spill(self._frame, box, self._likelihood), edges=extent_mod.edge_spill(self._frame, box))
            tm["confidence"] = tm.get("confidence", 0.0) + (time.perf_counter() - t) * _ms
        timing = TimingDiagnostics(**{k: v for k, v in tm.items() if k in _TIMING_FIELDS}, total=tot)
        extra = {}
        if rdiag is not None:
            extra["correction"] = rdiag
        if mdiag is not None:
            extra["fcm"] = mdiag
        if sdiag is not None:
            extra["scaling"] = sdiag
        if vdiag is not None:
            extra["recovery"] = vdiag
        # Built once with every part (a replace() afterwards built it twice, every frame).
        d = FrameDiagnostics(frame=self._count, corners=cdiag, flow=fdiag, timing=timing, confidence=kdiag, **extra)
        return FrameResult(box=box, status=status, confidence=float(conf), diagnostics=d)


def _timed_detect(model: dcf_mod.DCFModel, frame: np.ndarray, centre: tuple[float, float], size: tuple[float, float],
                  p: DCFParams) -> tuple[dcf_mod.DCFDetection, float, float]:
    """``dcf.detect`` on the overlap's thread: (detection, wall ms, this thread's CPU s)."""
    c, t = time.thread_time(), time.perf_counter()
    det = dcf_mod.detect(model, frame, centre, size, p)
    return det, (time.perf_counter() - t) * _ms, time.thread_time() - c


def _consistent(new: np.ndarray, old: np.ndarray, good: np.ndarray, tol: float) -> np.ndarray:
    """Drop good points whose displacement strays from the median displacement by > tol px.

    A target moves (nearly) rigidly between two frames; a corner that slid onto the
    background moves with it no longer. Needs 3+ points for the median to mean anything.
    """
    if good.sum() < 3:
        return good
    d = new - old
    med = median(d[good], axis=0)
    dev = row_norm(d - med)
    return good & (dev <= max(tol, 0.25 * float(median(dev[good])) * 4))


_TIMING_FIELDS = {f.name for f in dataclasses.fields(TimingDiagnostics)} - {"total"}
