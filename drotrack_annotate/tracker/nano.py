"""NanoTrack v2 (OpenCV's ``cv2.TrackerNano``) as a tracking engine (preset ``nano``).

The two ONNX files (:data:`NANO_FILES`) are looked up, never downloaded, in this order:
``--nano-models DIR`` (an argument), ``$DROTRACK_NANOTRACK_DIR``, then the user data folder
(:func:`user_models_dir`: ``~/.local/share/drotrack-annotate/models/nanotrackv2`` on Linux,
``~/Library/Application Support/...`` on macOS, ``%LOCALAPPDATA%\\...`` on Windows). Missing
files raise :class:`NanoModelsMissing`, whose message says which files go where.

Confidence is NanoTrack's own tracking score (the classification head's peak, in [0, 1]).
It stays high on a look-alike (a second gull), so it predicts failure less well than
DroTrack's: :mod:`.hybrid` pairs the two.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.tracker.diagnostics import FrameDiagnostics, FrameResult, TimingDiagnostics, _Diag
from drotrack_annotate.types import Box, TrackStatus

NANO_FILES = ("nanotrack_backbone_sim.onnx", "nanotrack_head_sim.onnx")
NANO_ENV = "DROTRACK_NANOTRACK_DIR"
#: Below this tracking score a NanoTrack box is reported UNCERTAIN; below LOST_BELOW, LOST.
UNCERTAIN_BELOW = 0.5
LOST_BELOW = 0.15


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

    def to_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "engine": "nano", "nano": self.nano.to_dict(), "timing": self.timing.to_dict()}


def status_of(score: float) -> TrackStatus:
    if score < LOST_BELOW:
        return TrackStatus.LOST
    return TrackStatus.UNCERTAIN if score < UNCERTAIN_BELOW else TrackStatus.TRACKING


class NanoStep:
    """One NanoTrack instance, stepped by hand: what :class:`NanoEngine` and the hybrid share."""

    def __init__(self, factory: Any) -> None:
        self._factory = factory
        self._t: Any = None

    @property
    def initialised(self) -> bool:
        return self._t is not None

    def init(self, frame: np.ndarray, box: Box) -> float:
        """(Re-)initialise on ``box``; returns milliseconds. A fresh instance every time:
        cv2 trackers keep state across init calls."""
        t0 = time.perf_counter()
        self._t = self._factory()
        self._t.init(frame, int_rect(box))
        return (time.perf_counter() - t0) * 1000.0

    def update(self, frame: np.ndarray) -> NanoDiagnostics:
        if self._t is None:
            raise InputError("nano: update() before init()")
        t0 = time.perf_counter()
        try:
            ok, rect = self._t.update(frame)
            score = float(self._t.getTrackingScore())
        except cv2.error as e:
            # A tracker that throws (box left the frame, internal assertion) failed on this
            # frame: lost, as the tracker would say, and the run goes on.
            return NanoDiagnostics(True, 0.0, False, [], str(e).strip().splitlines()[-1], (time.perf_counter() - t0) * 1000.0)
        ms = (time.perf_counter() - t0) * 1000.0
        x, y, w, h = (float(v) for v in rect)
        good = bool(ok) and all(np.isfinite((x, y, w, h))) and w > 0 and h > 0
        return NanoDiagnostics(True, score if np.isfinite(score) else 0.0, good, [x, y, w, h] if good else [], "", ms)


#: A box narrower than this (px) is no box: what is left of one leaving the frame, which no
#: tracker can be initialised on (DroTrack refuses it; the hybrid re-initialises on NanoTrack's).
MIN_SIDE = 2.0


def nano_box(d: NanoDiagnostics, width: int, height: int) -> Box | None:
    """NanoTrack's box, clipped to the frame; None when it gave none, it left the frame, or
    what is left inside is a sliver under ``MIN_SIDE``."""
    if not d.box:
        return None
    b = Box(*d.box).clipped(width, height)
    return None if b.is_empty() or min(b.w, b.h) < MIN_SIDE else b


class NanoEngine:
    """NanoTrack v2 behind the engine interface (:class:`~.engines.Engine`)."""

    name = "nano"
    cnn_available = False
    cnn_status = "n/a (NanoTrack)"

    def __init__(self, nano_dir: Path | str | None = None) -> None:
        self._nano = NanoStep(nano_factory(nano_dir))
        self._since = 0

    def init(self, frame: np.ndarray, box: Box) -> FrameResult:
        ms = self._nano.init(frame, box)
        self._since = 0
        diag = NanoFrameDiagnostics(0, timing=TimingDiagnostics(total=ms), nano=NanoDiagnostics(True, 1.0, True, list(box.as_tuple()), "", ms))
        return FrameResult(box, TrackStatus.TRACKING, 1.0, diag)

    def update(self, frame: np.ndarray) -> FrameResult:
        self._since += 1
        d = self._nano.update(frame)
        box = nano_box(d, frame.shape[1], frame.shape[0])
        status = status_of(d.score) if box is not None else TrackStatus.LOST
        diag = NanoFrameDiagnostics(self._since, timing=TimingDiagnostics(total=d.ms), nano=d)
        return FrameResult(None if status is TrackStatus.LOST else box, status, d.score if box is not None else 0.0, diag)
