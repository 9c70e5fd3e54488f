"""The frame loop: DroTrack over a frame source, shared by the CLI, the session and the UI.

:func:`track_sequence` yields ``(frame_index, FrameResult)`` as each frame is tracked, so a
caller can store, draw or stop at any point; the tracker itself never sees files.
:class:`RunStats` accumulates fps and per-stage timings for ``--json-stats`` and benchmarks.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DEFAULT_PRESET, DroTrackParams
from drotrack_annotate.tracker.diagnostics import FrameResult, TimingDiagnostics
from drotrack_annotate.tracker.engines import Engine, make_engine
from drotrack_annotate.types import Box

Progress = Callable[[int, int], None]


class Frames(Protocol):
    """What the loop needs of a source (``video.FrameSource``, a session's frames, a list)."""

    def __len__(self) -> int: ...

    def frame(self, i: int) -> np.ndarray: ...


@dataclass
class LoopClock:
    """Where a frame loop's time went: blocked on the next decoded frame, and in the engine.

    The caller's own share (writing, progress) is the loop's wall time minus these two.
    """

    frames_s: float = 0.0
    engine_s: float = 0.0
    #: CPU time of the loop's thread in the engine's ``update`` calls (init frames excluded, as
    #: in ``tracker_fps``; ``time.thread_time``): the engine's whole CPU time when it runs on
    #: one OpenCV thread (DroTrack, :func:`_one_opencv_thread`), the decode-ahead threads left
    #: out, plus its overlap thread's (``DroTrack.worker_cpu_s``); an engine on OpenCV's pool
    #: (NanoTrack, hybrid) spends more than this.
    update_cpu_s: float = 0.0
    #: Wall time of the ``update`` calls, whole: DroTrack's per-frame ``timing.total`` (what
    #: ``tracker_fps`` is made of) stops before the queue's spill signals, this does not.
    update_s: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return {"frames_wait_s": round(self.frames_s, 4), "engine_s": round(self.engine_s, 4),
                "update_s": round(self.update_s, 4), "update_thread_cpu_s": round(self.update_cpu_s, 4)}


def _iter(source: Frames, indices: range) -> Iterator[tuple[int, np.ndarray]]:
    it = getattr(source, "iter_frames", None)
    if it is not None and indices.step == 1:
        # Sequential sources decode ahead on threads (video.FrameSource, FrameStore).
        return iter(it(indices.start, indices.stop))
    return ((i, source.frame(i)) for i in indices)


def track_sequence(
    source: Frames,
    init_box: Box,
    params: DroTrackParams | str = DEFAULT_PRESET,
    start: int = 0,
    progress: Progress | None = None,
    cancel: threading.Event | None = None,
    *,
    stop: int | None = None,
    direction: str = "forward",
    reinit: Mapping[int, Box] | None = None,
    weights: str | Path | None = None,
    tracker: Engine | None = None,
    clock: LoopClock | None = None,
) -> Iterator[tuple[int, FrameResult]]:
    """Initialise on frame ``start`` with ``init_box`` and track ``forward`` (to ``stop``,
    exclusive, default the end) or ``backward`` (down to ``stop``, inclusive, default 0).

    The first item is the init frame itself (its result carries ``init_box`` and the corner
    diagnostics). Frames in ``reinit`` (e.g. a reviewer's corrected keyframes) re-initialise
    the tracker on their box instead of tracking. ``cancel`` stops the loop between frames;
    ``progress(done, total)`` is called after every frame; ``clock`` accumulates the time
    spent waiting for frames and in the engine.
    """
    n = len(source)
    if not 0 <= start < n:
        raise InputError(f"start frame {start} is outside the sequence (0..{n - 1})")
    if direction == "forward":
        end = n if stop is None else min(max(stop, start + 1), n)
        indices = range(start, end)
    elif direction == "backward":
        end = 0 if stop is None else max(0, min(stop, start))
        indices = range(start, end - 1, -1)
    else:
        raise InputError(f"direction must be 'forward' or 'backward', got {direction!r}")
    if tracker is None:
        tracker = make_engine(params, weights=weights) if isinstance(params, str) else make_engine(params.name, params=params, weights=weights)
    total = len(indices)
    reinit = reinit or {}
    clock = clock if clock is not None else LoopClock()
    frames = _iter(source, indices)
    threads = _one_opencv_thread(tracker)
    overlap = _start_overlap(tracker)
    try:
        for done in range(1, total + 1):
            t0 = time.perf_counter()
            item = next(frames, None)
            t1 = time.perf_counter()
            c1 = time.thread_time()
            if item is None:
                return
            i, frame = item
            if cancel is not None and cancel.is_set():
                return
            if done == 1:
                res = tracker.init(frame, init_box)
            elif i in reinit:
                res = tracker.init(frame, reinit[i])
            else:
                w1 = getattr(tracker, "worker_cpu_s", 0.0)
                res = tracker.update(frame)
                clock.update_cpu_s += time.thread_time() - c1 + getattr(tracker, "worker_cpu_s", 0.0) - w1
                clock.update_s += time.perf_counter() - t1
            clock.frames_s += t1 - t0
            clock.engine_s += time.perf_counter() - t1
            del frame, item  # the decoded frame is not held while the caller works on the result
            yield i, res
            if progress is not None:
                progress(done, total)
    finally:
        # Stop and join the decode threads now (Ctrl-C, an error, an early break), not at
        # garbage collection.
        close = getattr(frames, "close", None)
        if close is not None:
            close()
        if threads:
            _restore_opencv_threads()
        if overlap:
            tracker.end_overlap()  # type: ignore[attr-defined]


def _start_overlap(tracker: object) -> bool:
    """Let a DroTrack engine run its correlation filter beside LK on a second thread
    (``DroTrack.overlap``) where this process has a second core to give it: not inside a
    parallel job's lane (``video.one_core``: one core each). Boxes are the same either way."""
    from drotrack_annotate import video

    if not hasattr(tracker, "overlap") or video.in_one_core() or video.usable_cores() < 2:
        return False
    tracker.overlap = True  # type: ignore[attr-defined]
    return True


def _one_opencv_thread(tracker: object) -> bool:
    """Run a DroTrack engine with one OpenCV thread while a loop runs (the count is the
    process's: the first loop in saves it, the last one out restores it); True when taken.
    Its images are small (ROIs, 96-px filter windows, 128-px shrunk frames), where OpenCV's
    thread pool costs CPU and saves nothing: 7 % of the tracker's CPU time on the six real
    sequences, boxes bit for bit the same (benchmarks/FAILURES.md, "Fifth round: speed"), and
    the decode-ahead threads keep the other cores busy. NanoTrack's network (``nano``,
    ``hybrid``) keeps OpenCV's threads; a project's tasks already run on one thread each."""
    from drotrack_annotate.tracker.drotrack import DroTrack

    if not isinstance(tracker, DroTrack):
        return False
    with _threads_lock:
        if _threads["loops"] == 0:
            _threads["saved"] = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _threads["loops"] += 1
    return True


def _restore_opencv_threads() -> None:
    with _threads_lock:
        _threads["loops"] -= 1
        if _threads["loops"] == 0:
            cv2.setNumThreads(_threads["saved"])


_threads_lock = threading.Lock()
_threads = {"loops": 0, "saved": 0}


_STAGES = [f for f in TimingDiagnostics.__dataclass_fields__ if f != "total"]


@dataclass
class RunStats:
    """Per-stage timings and status counts over a run (init frames excluded from timings)."""

    frames: int = 0
    tracked: int = 0
    wall_s: float = 0.0
    ms: dict[str, float] = field(default_factory=lambda: {k: 0.0 for k in _STAGES + ["total"]})
    status: dict[str, int] = field(default_factory=dict)
    fcm_runs: int = 0
    _t0: float = field(default_factory=time.perf_counter)

    def add(self, res: FrameResult) -> None:
        self.frames += 1
        self.status[res.status.value] = self.status.get(res.status.value, 0) + 1
        d = res.diagnostics
        if d.frame == 0:
            return
        self.tracked += 1
        for k in self.ms:
            self.ms[k] += float(getattr(d.timing, k))
        self.fcm_runs += int(d.fcm.ran)

    def to_dict(self) -> dict[str, Any]:
        self.wall_s = time.perf_counter() - self._t0
        n = max(self.tracked, 1)
        total = self.ms["total"] / n
        return {
            "frames": self.frames,
            "tracked_frames": self.tracked,
            "tracker_fps": round(1000.0 / total, 1) if total > 0 else None,
            "wall_fps": round(self.frames / self.wall_s, 1) if self.wall_s > 0 else None,
            "ms_per_frame": {k: round(v / n, 4) for k, v in self.ms.items()},
            "status": dict(sorted(self.status.items())),
            "fcm_runs": self.fcm_runs,
        }
