"""Run a job's independent tasks serially in-process, or with Ray (embedded or a cluster).

A task is a picklable module-level function called as ``fn(*args, progress=..., **kwargs)``;
``progress(k)`` says that ``k`` more units (frames) are done. The same function runs in every
mode, so results do not depend on where it ran; only the order in which ``on_result`` sees
them does (completion order).

``--workers N`` on this machine: this process is one of the N workers and starts on the job
at once; an embedded Ray of ``N - 1`` CPUs starts beside it (in a thread) and its workers
claim tasks from the same queue when they are up, so Ray's start-up (seconds) overlaps the
work instead of preceding it. With ``--ray-address`` every task runs on the cluster.

Ray is imported only here, and only when a job asks for more than one worker or a cluster:
the single-session commands never load it. Embedded Ray is started quietly on loopback
(no dashboard, no usage stats) and shut down at the end of the job.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue as _q
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from drotrack_annotate.errors import InputError

#: How often a worker sends its progress to the driver, and the driver polls it (seconds).
PROGRESS_EVERY_S = 0.25
#: Embedded Ray's object store: tasks return small values; do not take 30 % of a shared machine's RAM.
OBJECT_STORE_BYTES = 256 * 1024 * 1024
#: How much nicer than the driver an embedded Ray's processes (its workers included) run.
RAY_NICE = 10
#: The address every port of an embedded Ray listens on.
LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class Task:
    """One unit of a job. ``weight`` (frames) orders parallel submission: big tasks first."""

    key: str
    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    weight: int = 0


OnResult = Callable[[Task, Any, str | None], None]  # (task, result, error) -- error: a worker died


@dataclass(frozen=True)
class JobStats:
    """Where a job's time went. ``start_s``: until Ray was up (embedded: overlapped with the
    work, 0 if it never came up); ``run_s``: the job (embedded: all of it; cluster: after
    connecting). ``on_driver`` / ``on_ray``: the tasks each lane ran."""

    workers: int
    start_s: float
    run_s: float
    on_driver: int = 0
    on_ray: int = 0


def run_tasks(tasks: Sequence[Task], on_result: OnResult, *, workers: int | None = 1, ray_address: str | None = None,
              progress: Callable[[int], None] | None = None,
              warn: Callable[[str], None] | None = None) -> JobStats:
    """Run every task once; ``on_result`` is called in the caller's thread as each finishes.

    ``workers == 1`` without ``ray_address`` runs in this process, in order. ``workers = N > 1``
    without an address: this process works through the tasks at once while an embedded Ray of
    ``N - 1`` CPUs starts beside it, whose workers take tasks from the same queue as soon as
    they are up (:func:`_run_embedded`). With ``ray_address``: at most ``workers`` tasks at once
    as Ray tasks of one CPU each on that cluster (``workers`` None: as many as it has CPUs).
    ``warn`` gets one line when an embedded Ray cannot start (the job then finishes here).
    """
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    if (workers or 1) == 1 and ray_address is None:
        t0 = time.perf_counter()
        for t in tasks:
            on_result(t, t.fn(*t.args, progress=progress, **t.kwargs), None)
        return JobStats(1, 0.0, time.perf_counter() - t0, on_driver=len(tasks))
    if ray_address is None:
        return _run_embedded(tasks, on_result, workers, progress, warn or _stderr)  # type: ignore[arg-type]
    return _run_cluster(tasks, on_result, workers, ray_address, progress)


def _stderr(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr, flush=True)


class _Queue:
    """The job's tasks, longest first (the last worker to finish idles least), claimed one at
    a time by whichever lane is free: this process or a Ray worker."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        self._todo = sorted(tasks, key=lambda t: -t.weight)
        self._lock = threading.Lock()

    def claim(self) -> Task | None:
        with self._lock:
            return self._todo.pop(0) if self._todo else None


class _RayLane(threading.Thread):
    """Starts (or connects to) Ray and keeps ``slots`` tasks of the queue in flight on it.

    ``live``: the workers report progress while a task runs, through a small actor (one more
    worker process: worth it on a cluster, not in an embedded Ray where this process's own
    lane moves the bar); otherwise a task's frames are counted when it ends.

    Everything it learns goes to ``out`` for the caller's thread: ``("up", s)``, ``("progress",
    k)``, ``("result", task, value, error)``, ``("failed", line)`` (Ray did not start),
    ``("raise", exc)`` (a bug in a task) and last ``("done", None)``. ``stop`` ends it early
    (after Ray's start if that is under way: a half-started Ray would leave processes behind).
    """

    def __init__(self, queue: _Queue, out: "_q.SimpleQueue[tuple[Any, ...]]", slots: int | None,
                 ray_address: str | None, stop: threading.Event, with_progress: bool, live: bool) -> None:
        # Not a daemon: an exit in the middle of Ray's start would leave its agents running.
        super().__init__(name="drotrack-ray-lane")
        self.queue, self.out, self.slots, self.address, self.stop = queue, out, slots, ray_address, stop
        self.with_progress, self.live = with_progress, live and with_progress
        self.t0 = time.perf_counter()

    def run(self) -> None:
        if self.address is None:
            _lower_priority()  # every process of the embedded Ray is started from this thread
        try:
            ray = start_ray(self.slots, self.address)
        except InputError as e:
            ray = sys.modules.get("ray")
            if ray is not None:  # what a start that failed half-way did start
                with contextlib.suppress(Exception):
                    ray.shutdown()
            self.out.put(("failed", str(e)))
            self.out.put(("done", None))
            return
        except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
            self.out.put(("raise", e))
            self.out.put(("done", None))
            return
        try:
            self.out.put(("up", time.perf_counter() - self.t0))
            self._work(ray)
        except BaseException as e:  # noqa: BLE001
            self.out.put(("raise", e))
        finally:
            try:
                ray.shutdown()
            finally:
                self.out.put(("done", None))

    def _work(self, ray: Any) -> None:
        slots = self.slots or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.out.put(("slots", slots))
        reporter = ray.remote(num_cpus=0)(_Progress).remote() if self.live else None
        remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        pending: dict[Any, Task] = {}
        last_poll = 0.0
        while not self.stop.is_set():
            while len(pending) < slots and (t := self.queue.claim()) is not None:
                pending[remote.remote(t.fn, t.args, t.kwargs, reporter)] = t
            if not pending:
                break
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=PROGRESS_EVERY_S)
            if self.live and (ready or time.monotonic() - last_poll >= PROGRESS_EVERY_S):
                self._poll(ray, reporter)
                last_poll = time.monotonic()
            for ref in ready:
                t = pending.pop(ref)
                try:
                    result, unreported = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    self.out.put(("raise", e.as_instanceof_cause()))  # a bug in the task: its own traceback
                    return
                except ray.exceptions.RayError as e:  # the worker or its node died
                    self.out.put(("result", t, None, f"worker lost ({type(e).__name__})"))
                    continue
                if unreported and self.with_progress:
                    self.out.put(("progress", unreported))
                self.out.put(("result", t, result, None))
        if self.live:
            self._poll(ray, reporter)

    def _poll(self, ray: Any, reporter: Any) -> None:
        n = ray.get(reporter.take.remote())
        if n:
            self.out.put(("progress", n))


class _Driver:
    """The caller's side of a job with a Ray lane: hands the lane's messages to ``on_result``
    and ``progress`` in the caller's thread."""

    def __init__(self, lane: _RayLane, on_result: OnResult, progress: Callable[[int], None] | None,
                 warn: Callable[[str], None]) -> None:
        self.lane, self.on_result, self.progress, self.warn = lane, on_result, progress, warn
        self.done = False
        self.up_s = 0.0
        self.slots = 0
        self.on_ray = 0

    def handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "progress" and self.progress is not None:
            self.progress(item[1])
        elif kind == "result":
            self.on_ray += 1
            self.on_result(item[1], item[2], item[3])
        elif kind == "up":
            self.up_s = item[1]
        elif kind == "slots":
            self.slots = item[1]
        elif kind == "failed":
            self.warn(item[1])
        elif kind == "raise":
            raise item[1]
        elif kind == "done":
            self.done = True

    def drain(self) -> None:
        """What the lane has sent so far (non-blocking)."""
        while True:
            try:
                item = self.lane.out.get_nowait()
            except _q.Empty:
                return
            self.handle(item)

    def wait_lane(self) -> None:
        """Until the lane is done (in short waits, so that Ctrl-C gets through)."""
        while not self.done:
            try:
                self.handle(self.lane.out.get(timeout=PROGRESS_EVERY_S))
            except _q.Empty:
                continue


def _run_embedded(tasks: Sequence[Task], on_result: OnResult, workers: int,
                  progress: Callable[[int], None] | None, warn: Callable[[str], None]) -> JobStats:
    """This process and an embedded Ray of ``workers - 1`` CPUs work through one queue.

    Ray takes seconds to start (its processes, then each worker's imports of torch and the
    tracker); a small job used to wait for all of it before its first frame. Now this process
    starts on the longest task at once and Ray's workers claim the next tasks as they come up.
    A job that ends before Ray is up still waits for its start to finish and shuts it down
    (a Ray stopped half-started would leave processes behind or abort this one). Every task
    runs the same function with the same one-thread settings in either lane, so the results
    do not depend on which lane ran it.
    """
    _require_ray()
    t0 = time.perf_counter()
    queue = _Queue(tasks)
    stop = threading.Event()
    lane = _RayLane(queue, _q.SimpleQueue(), workers - 1, None, stop, progress is not None, live=False)
    driver = _Driver(lane, on_result, progress, lambda line: warn(f"{line}; the job goes on in this process alone"))

    def local_progress(k: int) -> None:
        if progress is not None:
            progress(k)
        driver.drain()  # the lane's results, between this process's frames

    from drotrack_annotate.video import one_core

    on_driver = 0
    lane.start()
    try:
        with one_core():  # this lane is one of the N cores: Ray's start gets the other
            while (t := queue.claim()) is not None:
                result = t.fn(*t.args, progress=local_progress, **t.kwargs)
                on_driver += 1
                on_result(t, result, None)
                driver.drain()
        driver.wait_lane()
    finally:
        stop.set()
        lane.join()
    return JobStats(workers, driver.up_s, time.perf_counter() - t0, on_driver=on_driver, on_ray=driver.on_ray)


def _run_cluster(tasks: Sequence[Task], on_result: OnResult, workers: int | None, ray_address: str,
                 progress: Callable[[int], None] | None) -> JobStats:
    """Every task on the cluster at ``ray_address`` (this process only submits and collects:
    it may be a login node that should not compute)."""
    t0 = time.perf_counter()
    stop = threading.Event()
    lane = _RayLane(_Queue(tasks), _q.SimpleQueue(), workers, ray_address, stop, progress is not None, live=True)
    driver = _Driver(lane, on_result, progress, _stderr)
    failed: list[str] = []
    driver.warn = failed.append
    lane.start()
    try:
        driver.wait_lane()
    finally:
        stop.set()
        lane.join()
    if failed:
        raise InputError(failed[0])
    return JobStats(driver.slots, driver.up_s, time.perf_counter() - t0 - driver.up_s, on_ray=driver.on_ray)


def _lower_priority() -> None:
    """This thread, and every process it starts, at ``RAY_NICE`` above the driver.

    The driver's own lane does the job's first seconds alone and must not lose its CPU to
    Ray's start (a dozen Python processes importing Ray): on a busy machine that start used
    to make a 2-worker job slower than the serial one. With free cores the workers get whole
    cores anyway. (Linux: nice is per thread and a child inherits its parent thread's.)"""
    with contextlib.suppress(OSError, AttributeError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + RAY_NICE))


def _require_ray() -> None:
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise InputError("--workers / --ray-address need Ray: pip install 'ray==2.61.0'")


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any], reporter: Any) -> tuple[Any, int]:
    """The body of every Ray task: the task with a throttled progress line to the driver.

    Returns the task's value and the units not yet reported: they travel with the result, so
    the driver's count is exact (a last fire-and-forget report could reach the actor after
    the driver's last look at it)."""
    pending = [0]
    last = [time.monotonic()]

    def progress(k: int) -> None:
        pending[0] += k
        now = time.monotonic()
        if reporter is not None and now - last[0] >= PROGRESS_EVERY_S:
            reporter.add.remote(pending[0])  # fire and forget: never wait on the driver
            pending[0], last[0] = 0, now

    from drotrack_annotate.video import one_core

    with one_core():  # a task has one CPU of Ray's: no decode thread beside it
        return fn(*args, progress=progress, **kwargs), pending[0]


class _Progress:
    """A Ray actor adding up the units the workers report; the driver takes them."""

    def __init__(self) -> None:
        self.n = 0

    def add(self, k: int) -> None:
        self.n += k

    def take(self) -> int:
        n, self.n = self.n, 0
        return n


def _is_loopback_address(address: str) -> bool:
    """``127.0.0.1:6379``, ``localhost:6379``, ``ray://127.0.0.1:10001``: a cluster on loopback."""
    import ipaddress

    host = address.split("://", 1)[-1].rpartition(":")[0].strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Refuse an address nothing listens on, at once: Ray itself retries for minutes."""
    import socket

    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise InputError(f"--ray-address {address!r}: expected HOST:PORT (or ray://HOST:PORT)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise InputError(f"--ray-address {address}: nothing answers there ({e.strerror or e}); "
                         "start the cluster with `ray start --head` or fix the address") from None


def start_ray(workers: int | None, ray_address: str | None) -> Any:
    """Connect to ``ray_address`` or start an embedded local Ray of ``workers`` CPUs."""
    # Before Ray is imported: no usage-stats prompt or upload, no import-time warnings.
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DISABLE_IMPORT_WARNING", "1")
    if ray_address is None or _is_loopback_address(ray_address):
        # An embedded Ray is one node: Ray's single-machine mode keeps its node address on
        # loopback (otherwise it registers the machine's network address). A cluster on this
        # machine's loopback (docs/SCALING.md) needs the same: Ray would rewrite 127.0.0.1 in
        # the address to the machine's network address, where that cluster does not listen.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise InputError("--workers / --ray-address need Ray: pip install 'ray==2.61.0'") from None
    kw: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False, "configure_logging": True}
    if ray_address is not None:
        check_reachable(ray_address)
    try:
        if ray_address is not None:
            ray.init(address=ray_address, **kw)
        else:
            # Every port on loopback: Ray binds its gRPC servers to loopback only when the node's
            # address is exactly 127.0.0.1 (single-machine mode keeps it so), else to all interfaces.
            # address="local": a new Ray of its own, always. Without it ray.init joins whatever
            # $RAY_ADDRESS or the last `ray start` on this machine names (a user's cluster, or
            # one that is gone), and with num_cpus given that fails, so the job ran alone.
            with _lean_node():
                ray.init(address="local", num_cpus=workers, include_dashboard=False, object_store_memory=OBJECT_STORE_BYTES,
                         _node_ip_address=LOOPBACK, dashboard_host=LOOPBACK,
                         _system_config={"enable_metrics_collection": False}, **kw)
    except Exception as e:  # noqa: BLE001 - Ray raises bare Exception too ("node timed out during startup")
        # Not starting or reaching Ray is never a bug in the tasks: one line, and an embedded
        # job goes on in this process (on a machine at load 25 Ray's start timed out here).
        where = f"the Ray cluster at {ray_address}" if ray_address else "an embedded Ray"
        raise InputError(f"cannot start {where}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    return ray


@contextlib.contextmanager
def _lean_node() -> Iterator[None]:
    """An embedded Ray without the head processes a one-job local Ray does not use.

    ``ray.init`` always starts the autoscaler monitor (nothing to scale on one machine), the
    log monitor (it forwards workers' output to the driver: ``log_to_driver`` is off) and the
    API server (the dashboard's state and job endpoints; ``include_dashboard=False`` only
    trims it): three Python processes importing Ray, 1.2 of the 3.2 CPU-seconds an embedded
    start cost here, and a second of the shutdown (docs/SCALING.md). Ray's ``init`` has no
    option for them, so its head node class is swapped, for this one call, for a subclass that
    skips them. The GCS, raylet, its two agents and the workers are Ray's own."""
    from ray._private import node as ray_node

    base = ray_node.Node

    class LeanNode(base):  # type: ignore[misc, valid-type]
        def start_monitor(self) -> None:
            pass

        def start_log_monitor(self) -> None:
            pass

        def start_api_server(self, **_kw: Any) -> None:
            self._webui_url = None

    with _NODE_CLASS_LOCK:
        ray_node.Node = LeanNode
        try:
            yield
        finally:
            ray_node.Node = base


_NODE_CLASS_LOCK = threading.Lock()
