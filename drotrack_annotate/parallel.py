"""Run a job's independent tasks serially in-process, or as Ray tasks (embedded or a cluster).

A task is a picklable module-level function called as ``fn(*args, progress=..., **kwargs)``;
``progress(k)`` says that ``k`` more units (frames) are done. The same function runs in both
modes, so results do not depend on where it ran; only the order in which ``on_result`` sees
them does (completion order).

Ray is imported only here, and only when a job asks for more than one worker or a cluster:
the single-session commands never load it. Embedded Ray is started quietly on loopback with
``num_cpus=workers`` (no dashboard, no usage stats) and shut down at the end of the job.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from drotrack_annotate.errors import InputError

#: How often a worker sends its progress to the driver, and the driver polls it (seconds).
PROGRESS_EVERY_S = 0.25
#: Embedded Ray's object store: tasks return small values; do not take 30 % of a shared machine's RAM.
OBJECT_STORE_BYTES = 256 * 1024 * 1024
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
    """Where a job's time went: starting/connecting Ray, and running the tasks."""

    workers: int
    start_s: float
    run_s: float


def run_tasks(tasks: Sequence[Task], on_result: OnResult, *, workers: int = 1, ray_address: str | None = None,
              progress: Callable[[int], None] | None = None) -> JobStats:
    """Run every task once; ``on_result`` is called in the caller's thread as each finishes.

    ``workers == 1`` without ``ray_address`` runs in this process, in order. Otherwise at most
    ``workers`` tasks run at once as Ray tasks of one CPU each (``workers`` None with a cluster:
    as many as it has CPUs).
    """
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    if workers == 1 and ray_address is None:
        t0 = time.perf_counter()
        for t in tasks:
            on_result(t, t.fn(*t.args, progress=progress, **t.kwargs), None)
        return JobStats(1, 0.0, time.perf_counter() - t0)
    return _run_ray(tasks, on_result, workers, ray_address, progress)


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any], reporter: Any) -> Any:
    """The body of every Ray task: the task with a throttled progress line to the driver."""
    pending = [0]
    last = [time.monotonic()]

    def progress(k: int) -> None:
        pending[0] += k
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY_S:
            reporter.add.remote(pending[0])  # fire and forget: never wait on the driver
            pending[0], last[0] = 0, now

    try:
        return fn(*args, progress=progress, **kwargs)
    finally:
        if pending[0]:
            reporter.add.remote(pending[0])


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
            ray.init(num_cpus=workers, include_dashboard=False, object_store_memory=OBJECT_STORE_BYTES,
                     _node_ip_address=LOOPBACK, dashboard_host=LOOPBACK, **kw)
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"the Ray cluster at {ray_address}" if ray_address else "an embedded Ray"
        raise InputError(f"cannot start {where}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    return ray


def _run_ray(tasks: Sequence[Task], on_result: OnResult, workers: int | None, ray_address: str | None,
             progress: Callable[[int], None] | None) -> JobStats:
    t0 = time.perf_counter()
    ray = start_ray(workers, ray_address)
    t1 = time.perf_counter()
    try:
        limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        reporter = ray.remote(num_cpus=0)(_Progress).remote()
        remote = ray.remote(num_cpus=1, max_retries=0)(_call)
        queue = sorted(tasks, key=lambda t: -t.weight)  # longest first: the last worker idles least
        pending: dict[Any, Task] = {}
        last_poll = 0.0

        def poll() -> None:
            if progress is not None:
                n = ray.get(reporter.take.remote())
                if n:
                    progress(n)

        while queue or pending:
            while queue and len(pending) < limit:
                t = queue.pop(0)
                pending[remote.remote(t.fn, t.args, t.kwargs, reporter)] = t
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=PROGRESS_EVERY_S)
            if time.monotonic() - last_poll >= PROGRESS_EVERY_S or ready:
                poll()
                last_poll = time.monotonic()
            for ref in ready:
                t = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    raise e.as_instanceof_cause() from None  # a bug in the task: its own traceback
                except ray.exceptions.RayError as e:  # the worker or its node died
                    on_result(t, None, f"worker lost ({type(e).__name__})")
                    continue
                on_result(t, result, None)
        poll()
        return JobStats(limit, t1 - t0, time.perf_counter() - t1)
    finally:
        ray.shutdown()
