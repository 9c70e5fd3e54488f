"""The trackers DroTrack is measured against, and DroTrack itself, behind one small interface.

Every tracker here is a :class:`Tracker`: ``init(frame, box)`` then ``update(frame) -> Box |
None`` (``None`` = the tracker reports a failure), with ``last_time`` (seconds of the last call,
the tracker alone: no decoding, no pipe) and ``last_confidence`` (``None`` for trackers that
have no score). Frames are BGR uint8 ``(H, W, 3)``; boxes are 0-based :class:`Box`.

Names (:func:`make_tracker`):

- ``drotrack-<preset>`` for every :func:`drotrack_annotate.params.preset_names` entry, and
  ``hybrid`` (:mod:`drotrack_annotate.tracker.hybrid`): the tool's engines, built by
  :func:`drotrack_annotate.tracker.engines.make_engine`;
- ``nano``: OpenCV's ``cv2.TrackerNano`` (in opencv-python-headless) with the NanoTrack v2
  ONNX files ``nanotrack_backbone_sim.onnx`` + ``nanotrack_head_sim.onnx`` from ``nano_dir``,
  ``$DROTRACK_NANOTRACK_DIR`` or ``../shared/models/nanotrackv2`` beside the repository
  (never downloaded). Its confidence is ``getTrackingScore()``;
- ``csrt, kcf, mosse, medianflow, mil, boosting, tld``: OpenCV's classic trackers. Those this
  interpreter's cv2 has (MIL, in opencv-python-headless 5) run in-process; the rest come from
  opencv-contrib-python-headless, which cannot share an environment with opencv-python-headless
  (both install ``cv2``), so they run in a worker subprocess of ``contrib_python`` /
  ``$DROTRACK_CONTRIB_PYTHON`` / ``.venv-contrib/bin/python`` (built by
  ``benchmarks/setup_contrib_env.sh``), fed frames over a pipe (:mod:`.cv_worker`).

A tracker that cannot be built raises :class:`TrackerUnavailable` with the reason; the bench
reports it as unavailable, never as a score of zero.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from drotrack_annotate import cv_worker
from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.tracker.nano import NANO_ENV, NANO_FILES  # noqa: F401 - re-exported
from drotrack_annotate.types import Box

REPO = Path(__file__).resolve().parent.parent
CLASSIC_NAMES = tuple(cv_worker.CLASSIC)
CONTRIB_ENV = "DROTRACK_CONTRIB_PYTHON"


class TrackerUnavailable(DroTrackError):
    """A tracker that is not installed / has no model files on this machine."""


class TrackerCrashed(RuntimeError):
    """A tracker died mid-sequence (a worker segfault): a result of the bench, not a user error."""


class Tracker(Protocol):
    """What the benchmark harness and the effort simulation drive."""

    name: str
    last_time: float  # seconds taken by the last init/update call (the tracker alone)
    last_confidence: float | None  # the last update's score in [0, 1]-ish, None if the tracker has none

    def init(self, frame: np.ndarray, box: Box) -> None: ...

    def update(self, frame: np.ndarray) -> Box | None: ...

    def close(self) -> None: ...


def tracker_names() -> list[str]:
    """Every name :func:`make_tracker` knows (available or not)."""
    from drotrack_annotate.params import preset_names

    return [f"drotrack-{p}" for p in preset_names()] + ["hybrid", "nano", *CLASSIC_NAMES]


def _box_from_rect(rect: object, frame: np.ndarray) -> Box | None:
    x, y, w, h = (float(v) for v in rect)  # type: ignore[union-attr]
    if not all(np.isfinite((x, y, w, h))) or w <= 0 or h <= 0:
        return None
    return Box(x, y, w, h)


def _int_rect(box: Box) -> tuple[int, int, int, int]:
    return (int(round(box.x)), int(round(box.y)), max(1, int(round(box.w))), max(1, int(round(box.h))))


class OpenCVTracker:
    """An in-process ``cv2.Tracker`` (MIL, Nano, or any classic one this cv2 has)."""

    def __init__(self, name: str, factory: Callable[[], object], legacy: bool = False,
                 has_score: bool = False) -> None:
        self.name = name
        self._factory = factory
        self._legacy = legacy
        self._has_score = has_score
        self._t: object | None = None
        self.last_time = 0.0
        self.last_confidence: float | None = None
        self.errors: list[str] = []  # OpenCV exceptions turned into lost frames

    def init(self, frame: np.ndarray, box: Box) -> None:
        # A fresh instance on every (re-)init: cv2 trackers keep state across init calls.
        self._t = self._factory()
        rect = box.as_tuple() if self._legacy else _int_rect(box)
        t0 = time.perf_counter()
        self._t.init(frame, rect)  # type: ignore[attr-defined]
        self.last_time = time.perf_counter() - t0
        self.last_confidence = None

    def update(self, frame: np.ndarray) -> Box | None:
        if self._t is None:
            raise InputError(f"{self.name}: update() before init()")
        t0 = time.perf_counter()
        try:
            ok, rect = self._t.update(frame)  # type: ignore[attr-defined]
        except cv2.error as e:
            # An OpenCV tracker that throws (box left the frame, internal assertion) has
            # failed on this frame: report it lost, as the tracker would, and go on.
            self.last_time = time.perf_counter() - t0
            self.errors.append(str(e).strip().splitlines()[-1])
            self.last_confidence = 0.0 if self._has_score else None
            return None
        self.last_time = time.perf_counter() - t0
        if self._has_score:
            self.last_confidence = float(self._t.getTrackingScore())  # type: ignore[attr-defined]
        return _box_from_rect(rect, frame) if ok else None

    def close(self) -> None:
        self._t = None


def find_nano_dir(nano_dir: Path | str | None = None) -> Path:
    """The NanoTrack v2 model folder as the engine looks it up (:func:`.tracker.nano.find_models`),
    with one more place for the benchmarks: ``../shared/models/nanotrackv2`` beside the
    repository, when neither an argument nor ``$DROTRACK_NANOTRACK_DIR`` is given."""
    from drotrack_annotate.tracker.nano import NanoModelsMissing, find_models

    shared = REPO.parent / "shared" / "models" / "nanotrackv2"
    if not nano_dir and not os.environ.get(NANO_ENV) and shared.is_dir():
        nano_dir = shared
    try:
        return find_models(nano_dir)
    except NanoModelsMissing as e:
        raise TrackerUnavailable(f"nano: {e}") from None


def make_nano(nano_dir: Path | str | None = None) -> OpenCVTracker:
    from drotrack_annotate.tracker.nano import NanoModelsMissing, nano_factory

    try:
        factory = nano_factory(find_nano_dir(nano_dir))
    except NanoModelsMissing as e:
        raise TrackerUnavailable(f"nano: {e}") from None
    return OpenCVTracker("nano", factory, has_score=hasattr(cv2.TrackerNano, "getTrackingScore"))


def find_contrib_python(contrib_python: Path | str | None = None) -> Path | None:
    """The contrib interpreter: argument, ``$DROTRACK_CONTRIB_PYTHON`` or ``.venv-contrib``."""
    if contrib_python:
        return Path(contrib_python)
    if os.environ.get(CONTRIB_ENV):
        return Path(os.environ[CONTRIB_ENV])
    default = REPO / ".venv-contrib" / "bin" / "python"
    return default if default.exists() else None


class SubprocessTracker:
    """A classic OpenCV tracker running in the contrib interpreter (see :mod:`.cv_worker`)."""

    def __init__(self, name: str, python: Path) -> None:
        self.name = name
        self.last_time = 0.0
        self.last_confidence: float | None = None
        self.errors: list[str] = []
        try:
            self._proc = subprocess.Popen(
                # -I: isolated, so the worker's folder (this package, with its types.py) does
                # not shadow the standard library on sys.path.
                [str(python), "-I", str(Path(cv_worker.__file__))],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            )
        except OSError as e:
            raise TrackerUnavailable(f"{name}: cannot run contrib interpreter {python}: {e.strerror}") from None
        reply = self._call({"op": "create", "name": name})
        if not reply.get("ok"):
            self.close()
            raise TrackerUnavailable(f"{name}: {reply.get('error')} (interpreter {python})")

    def _call(self, req: dict, frame: np.ndarray | None = None) -> dict:
        assert self._proc.stdin is not None and self._proc.stdout is not None
        try:
            self._proc.stdin.write((json.dumps(req) + "\n").encode())
            if frame is not None:
                self._proc.stdin.write(np.ascontiguousarray(frame, dtype=np.uint8).tobytes())
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        except (BrokenPipeError, OSError):
            line = b""
        if not line:
            err = self._proc.stderr.read().decode(errors="replace").strip().splitlines() if self._proc.stderr else []
            rc = self._proc.wait()
            why = err[-1] if err else (f"killed by signal {-rc}" if rc < 0 else f"exit status {rc}")
            if req.get("op") == "create":
                raise TrackerUnavailable(f"{self.name}: worker exited ({why})")
            # OpenCV's Boosting segfaults on some frames: the reason this runs out of process.
            raise TrackerCrashed(f"{self.name}: worker crashed ({why})")
        return json.loads(line)

    def init(self, frame: np.ndarray, box: Box) -> None:
        r = self._call({"op": "init", "shape": list(frame.shape), "box": list(box.as_tuple())}, frame)
        if not r.get("ok"):
            raise InputError(f"{self.name}: init failed: {r.get('error')}")
        self.last_time = float(r["time"])

    def update(self, frame: np.ndarray) -> Box | None:
        r = self._call({"op": "update", "shape": list(frame.shape)}, frame)
        if not r.get("ok"):
            # the tracker threw on this frame: lost (see OpenCVTracker.update)
            self.errors.append(str(r.get("error")))
            return None
        self.last_time = float(r["time"])
        return _box_from_rect(r["box"], frame) if r["box"] is not None else None

    def close(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is None or proc.poll() is not None:
            return
        try:
            assert proc.stdin is not None
            proc.stdin.write(b'{"op": "quit"}\n')
            proc.stdin.close()
            proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()

    def __del__(self) -> None:
        self.close()


def make_classic(name: str, contrib_python: Path | str | None = None) -> Tracker:
    """An OpenCV classic tracker: in-process if this cv2 has it, else in the contrib worker."""
    try:
        _t, legacy = cv_worker.create_classic(cv2, name)
        return OpenCVTracker(name, lambda: cv_worker.create_classic(cv2, name)[0], legacy=legacy)
    except LookupError:
        pass
    py = find_contrib_python(contrib_python)
    if py is None:
        raise TrackerUnavailable(
            f"{name}: needs opencv-contrib (run benchmarks/setup_contrib_env.sh, or give --contrib-python / ${CONTRIB_ENV})"
        )
    if not py.exists():
        raise TrackerUnavailable(f"{name}: contrib interpreter {py} not found")
    return SubprocessTracker(name, py)


class DroTrackAdapter:
    """One of the tool's engines (DroTrack, the hybrid) behind the peer interface; confidence
    is the engine's own, ``last_result`` its FrameResult (diagnostics, status)."""

    def __init__(self, preset_name: str, nano_dir: Path | str | None = None, fps: float | None = None) -> None:
        from drotrack_annotate.tracker.engines import ENGINE_PRESETS, make_engine
        from drotrack_annotate.tracker.nano import NanoModelsMissing

        self.name = preset_name if preset_name in ENGINE_PRESETS else f"drotrack-{preset_name}"
        self._preset, self._nano_dir, self._fps = preset_name, nano_dir, fps
        self.last_time = 0.0
        self.last_confidence: float | None = None
        self.last_result: object | None = None
        # One instance for the whole bench: init re-initialises it (a reviewer's
        # correction), and the CNN weights are loaded once.
        try:
            self._t = make_engine(preset_name, nano_dir=nano_dir, fps=fps)
        except NanoModelsMissing as e:
            raise TrackerUnavailable(f"{self.name}: {e}") from None

    def set_fps(self, fps: float | None) -> None:
        """Tell the engine the next sequence's frame rate (a new engine when it changes: DroTrack
        fixes its frame-counted constants on construction, :mod:`drotrack_annotate.tracker.framerate`)."""
        if fps != self._fps:
            from drotrack_annotate.tracker.engines import make_engine

            self._t = make_engine(self._preset, nano_dir=self._nano_dir, fps=fps)
            self._fps = fps

    def init(self, frame: np.ndarray, box: Box) -> None:
        t0 = time.perf_counter()
        self.last_result = self._t.init(frame, box)
        self.last_time = time.perf_counter() - t0
        self.last_confidence = None

    def update(self, frame: np.ndarray) -> Box | None:
        t0 = time.perf_counter()
        res = self._t.update(frame)  # type: ignore[attr-defined]
        self.last_time = time.perf_counter() - t0
        self.last_result = res
        self.last_confidence = float(res.confidence)
        return res.box

    def close(self) -> None:
        pass


def make_tracker(name: str, *, nano_dir: Path | str | None = None,
                 contrib_python: Path | str | None = None) -> Tracker:
    """A ready-to-init tracker by name; :class:`TrackerUnavailable` says why one cannot be built."""
    name = name.strip().lower()
    if name.startswith("drotrack-"):
        from drotrack_annotate.params import preset_names

        p = name[len("drotrack-"):]
        if p not in preset_names():
            raise InputError(f"unknown tracker {name!r}; DroTrack presets: {', '.join(preset_names())}")
        return DroTrackAdapter(p)
    if name == "hybrid":
        return DroTrackAdapter("hybrid", nano_dir=find_nano_dir(nano_dir))
    if name == "nano":
        return make_nano(nano_dir)
    if name in CLASSIC_NAMES:
        return make_classic(name, contrib_python)
    raise InputError(f"unknown tracker {name!r}; known: {', '.join(tracker_names())}")


if __name__ == "__main__":  # pragma: no cover - handy: python -m drotrack_annotate.peers
    for n in ["nano", *CLASSIC_NAMES]:
        try:
            t = make_tracker(n)
            print(f"{n}: available ({type(t).__name__})")
            t.close()
        except DroTrackError as e:
            print(f"{n}: unavailable: {e}", file=sys.stderr)
