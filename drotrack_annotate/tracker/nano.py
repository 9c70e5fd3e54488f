"""NanoTrack v2 as a tracking engine (preset ``nano``), its model files and its confidence.

The two ONNX files (:data:`NANO_FILES`) are looked up, never downloaded, in this order:
``--nano-models DIR`` (an argument), ``$DROTRACK_NANOTRACK_DIR``, then the user data folder
(:func:`user_models_dir`: ``~/.local/share/drotrack-annotate/models/nanotrackv2`` on Linux,
``~/Library/Application Support/...`` on macOS, ``%LOCALAPPDATA%\\...`` on Windows). Missing
files raise :class:`NanoModelsMissing`, whose message says which files go where.

The ``nano`` preset runs NanoTrack's nets through :mod:`.nanosearch` (cv2.TrackerNano's
arithmetic, the same boxes; its score map open). Its confidence (:func:`nano_confidence`) is
NanoTrack's score less the signs of a failure: a drop below the score's running level, a
look-alike's peak in the map, a box whose colours are not the template's, a size jump.
NanoTrack's own score stays near 1 on a look-alike (a second gull). ``cv2.TrackerNano``
itself (:func:`nano_factory`) is the peer the benchmarks time against.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.tracker.corners import color_hist, hist_similarity
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult, TimingDiagnostics, _Diag
from drotrack_annotate.types import Box, TrackStatus

if TYPE_CHECKING:
    from drotrack_annotate.tracker.nanosearch import NanoNets, NanoSearchParams

NANO_FILES = ("nanotrack_backbone_sim.onnx", "nanotrack_head_sim.onnx")
NANO_ENV = "DROTRACK_NANOTRACK_DIR"
#: Below this confidence a NanoTrack box is reported UNCERTAIN (it never reports LOST: it
#: always has a best cell; a box leaving the frame is the only lost frame).
UNCERTAIN_BELOW = 0.5


class NanoModelsMissing(DroTrackError):
    """The NanoTrack v2 ONNX files are not where the tool looks (or cannot be loaded)."""


def user_data_dir() -> Path:
    """This tool's per-user data folder, by the platform's convention."""
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "drotrack-annotate"


def user_models_dir() -> Path:
    return user_data_dir() / "models" / "nanotrackv2"


def find_models(nano_dir: Path | str | None = None) -> Path:
    """The folder holding both NanoTrack v2 files: ``nano_dir``, ``$DROTRACK_NANOTRACK_DIR``,
    else the user data folder. The first of these that is *given* is the only one checked, so
    a typo in an option is reported, not silently replaced by another folder."""
    files = " and ".join(NANO_FILES)
    if nano_dir:
        d, where = Path(nano_dir), f"--nano-models {nano_dir}"
    elif os.environ.get(NANO_ENV):
        d, where = Path(os.environ[NANO_ENV]), f"${NANO_ENV}={os.environ[NANO_ENV]}"
    else:
        d = user_models_dir()
        missing = [f for f in NANO_FILES if not (d / f).is_file()]
        if missing:
            raise NanoModelsMissing(
                f"NanoTrack v2 model files not found: put {files} in {d} "
                f"(or pass --nano-models DIR, or set ${NANO_ENV}); missing: {', '.join(missing)}"
            )
        return d
    missing = [f for f in NANO_FILES if not (d / f).is_file()]
    if missing:
        raise NanoModelsMissing(f"{where}: {', '.join(missing)} not found there (NanoTrack v2 needs {files} in that folder)")
    return d


def _quiet_opencv() -> None:
    # cv2's DNN warns "Targets are not supported by the new graph engine" on every model load:
    # noise on a user's terminal, not a problem.
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is not None:
        logging.setLogLevel(logging.LOG_LEVEL_ERROR)


def nano_factory(nano_dir: Path | str | None = None) -> Any:
    """A function returning a fresh ``cv2.TrackerNano`` on the found models (checked once here)."""
    d = find_models(nano_dir)
    if not hasattr(cv2, "TrackerNano"):
        raise NanoModelsMissing(f"NanoTrack: this OpenCV ({cv2.__version__}) has no cv2.TrackerNano")
    _quiet_opencv()

    def factory() -> Any:
        p = cv2.TrackerNano_Params()
        p.backbone = str(d / NANO_FILES[0])
        p.neckhead = str(d / NANO_FILES[1])
        return cv2.TrackerNano_create(p)

    try:
        factory()
    except cv2.error as e:
        raise NanoModelsMissing(f"NanoTrack: cannot load the ONNX models in {d}: {str(e).strip().splitlines()[-1]}") from None
    return factory


def nano_runtime(runtime: str | None = None) -> str:
    """Which runtime runs the tool's NanoTrack nets: ``runtime`` if given, else
    ``$DROTRACK_NANO_RUNTIME``, else ONNX Runtime where it is installed (1.6-1.8x cheaper per
    step than cv2.dnn here, the same boxes: benchmarks/bench_nanort.py, FAILURES.md "Seventh
    round: nanort"), else cv2.dnn. Asked for by name and not installed: one-line error."""
    from drotrack_annotate.tracker.nanort import RUNTIME_ENV, RUNTIMES, onnxruntime_available, require_onnxruntime

    where = "nano.runtime"
    if runtime is None and os.environ.get(RUNTIME_ENV):
        runtime, where = os.environ[RUNTIME_ENV], f"${RUNTIME_ENV}"
    if runtime is None:
        return "onnxruntime" if onnxruntime_available() else "cv2"
    if runtime not in RUNTIMES:
        raise InputError(f"{where}={runtime!r}: must be one of {', '.join(RUNTIMES)}")
    if runtime == "onnxruntime":
        require_onnxruntime()
    return runtime


def load_nets(nano_dir: Path | str | None = None, params: "NanoSearchParams | None" = None,
              runtime: str | None = None) -> "NanoNets":
    """NanoTrack's two nets for :mod:`.nanosearch`, from the found models (checked here), on
    :func:`nano_runtime`'s runtime."""
    from drotrack_annotate.tracker.nanosearch import NanoNets, read_cv2

    d = find_models(nano_dir)
    rt = nano_runtime(runtime)
    _quiet_opencv()
    if rt == "onnxruntime":
        from drotrack_annotate.tracker.nanort import OrtNet

        read = OrtNet
    else:
        read = read_cv2
    try:
        return NanoNets(d, NANO_FILES, params, read)
    except (cv2.error, RuntimeError) as e:  # nanort.OrtNet raises RuntimeError for a model it cannot load
        raise NanoModelsMissing(f"NanoTrack: cannot load the ONNX models in {d} ({rt}): {str(e).strip().splitlines()[-1]}") from None


def int_rect(box: Box) -> tuple[int, int, int, int]:
    """cv2's integer rectangle for a box (at least 1 px wide and high)."""
    return (int(round(box.x)), int(round(box.y)), max(1, int(round(box.w))), max(1, int(round(box.h))))


@dataclass(frozen=True)
class NanoDiagnostics(_Diag):
    """What NanoTrack said on one frame."""

    ran: bool = False
    score: float = float("nan")  # tracking score in [0, 1]
    ok: bool = False  # cv2's update() result
    box: list[float] = field(default_factory=list)  # its box [x, y, w, h], full-res px
    error: str = ""  # an OpenCV exception turned into a lost frame
    ms: float = 0.0


@dataclass(frozen=True)
class NanoFrameDiagnostics(FrameDiagnostics):
    """FrameDiagnostics of a NanoTrack frame: only the sections that NanoTrack fills."""

    nano: NanoDiagnostics = field(default_factory=NanoDiagnostics)
    nano_confidence: "NanoConfidence | None" = None

    def to_dict(self) -> dict[str, Any]:
        out = {"frame": self.frame, "engine": "nano", "nano": self.nano.to_dict(), "timing": self.timing.to_dict()}
        if self.nano_confidence is not None:
            out["nano_confidence"] = self.nano_confidence.to_dict()
        return out


#: A box narrower than this (px) is no box: what is left of one leaving the frame, which no
#: tracker can be initialised on (DroTrack refuses it; the hybrid re-initialises on NanoTrack's).
MIN_SIDE = 2.0


def in_frame(b: Box, width: int, height: int) -> Box | None:
    """``b`` clipped to the frame; None once what is left is a sliver under ``MIN_SIDE``."""
    c = b.clipped(width, height)
    return None if c.is_empty() or min(c.w, c.h) < MIN_SIDE else c


def nano_box(d: NanoDiagnostics, width: int, height: int) -> Box | None:
    """NanoTrack's box, clipped to the frame; None when it gave none, it left the frame, or
    what is left inside is a sliver under ``MIN_SIDE``."""
    return in_frame(Box(*d.box), width, height) if d.box else None


@dataclass(frozen=True)
class NanoConfidence(_Diag):
    """What the ``nano`` preset's confidence is made of (one frame)."""

    score: float = float("nan")  # the chosen cell's score
    level: float = float("nan")  # the running level of the score before this frame
    second: float = float("nan")  # a look-alike's peak off the chosen box
    hist: float = float("nan")  # colour histogram of the box against the template's
    size_jump: float = 0.0  # |log| of the box's area change since the last frame


def nano_confidence(score: float, level: float, second: float, hist: float, size_jump: float,
                    lookalike: float = 0.5) -> float:
    """A confidence that ranks NanoTrack's failures: its score, less a drop below its running
    level (the target changed or was occluded), less a look-alike's pull (``lookalike`` per
    unit of a second peak above 0.5), less a box whose colours are not the template's (a
    second gull, the background), less a size jump. NanoTrack's score alone stays near 1 on a
    look-alike."""
    c = score - 1.5 * max(0.0, level - score)
    c -= lookalike * max(0.0, second - 0.5)
    if math.isfinite(hist):
        c -= 0.6 * max(0.0, 0.7 - hist)
    c -= 0.8 * min(size_jump, 1.0)
    return float(min(max(c, 0.0), 1.0))


class NanoEngine:
    """NanoTrack v2 behind the engine interface (:class:`~.engines.Engine`).

    It runs NanoTrack's nets through :mod:`.nanosearch` (``cv2.TrackerNano``'s arithmetic,
    checked against it by tests/test_nanosearch.py) rather than through ``cv2.TrackerNano``
    itself: the same boxes at the same cost, and its score map is open, so the confidence
    (:func:`nano_confidence`) can use the map's look-alikes, and the box's colours."""

    name = "nano"
    cnn_available = False
    cnn_status = "n/a (NanoTrack)"

    def __init__(self, nano_dir: Path | str | None = None, runtime: str | None = None) -> None:
        from drotrack_annotate.tracker.nanosearch import NanoTrackPy

        self._nano = NanoTrackPy(load_nets(nano_dir, runtime=runtime))
        self._since = 0
        self._level = 1.0
        self._prev_area = 0.0
        self._hist: np.ndarray | None = None

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        ms = self._nano.init(frame, box)
        self._since, self._level, self._prev_area = 0, 1.0, max(box.area, 1.0)
        self._hist = box_hist(frame, box)
        diag = NanoFrameDiagnostics(0, timing=TimingDiagnostics(total=ms), nano=NanoDiagnostics(True, 1.0, True, list(box.as_tuple()), "", ms))
        return FrameResult(box, TrackStatus.TRACKING, 1.0, diag)

    def update(self, frame: np.ndarray) -> FrameResult:
        self._since += 1
        t0 = time.perf_counter()
        r = self._nano.update(frame)
        ib = self._nano.int_box()
        d = NanoDiagnostics(True, r.pscore, True, list(ib.as_tuple()), "", 0.0)
        box = nano_box(d, frame.shape[1], frame.shape[0])
        hist = float("nan")
        if box is not None and self._hist is not None:
            cur = box_hist(frame, box)
            hist = hist_similarity(self._hist, cur) if cur is not None else float("nan")
        jump = abs(math.log(max(ib.area, 1.0) / self._prev_area))
        conf = nano_confidence(r.score, self._level, r.second, hist, jump) if box is not None else 0.0
        cd = NanoConfidence(r.score, self._level, r.second, hist, jump)
        self._level += 0.1 * (r.score - self._level)
        self._prev_area = max(ib.area, 1.0)
        status = (TrackStatus.UNCERTAIN if conf < UNCERTAIN_BELOW else TrackStatus.TRACKING) if box is not None else TrackStatus.LOST
        ms = (time.perf_counter() - t0) * 1000.0
        d = dataclasses.replace(d, ms=ms)
        diag = NanoFrameDiagnostics(self._since, timing=TimingDiagnostics(total=ms), nano=d, nano_confidence=cd)
        return FrameResult(None if status is TrackStatus.LOST else box, status, conf, diag)


def box_hist(frame: np.ndarray, box: Box) -> np.ndarray | None:
    """The colour histogram of ``box`` in ``frame`` (None for a box under 2 px inside it)."""
    h, w = frame.shape[:2]
    x0, y0 = max(0, int(box.x)), max(0, int(box.y))
    x1, y1 = min(w, int(math.ceil(box.x2))), min(h, int(math.ceil(box.y2)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    return color_hist(frame[y0:y1, x0:x1], 8)
