"""parallel.run_tasks: the embedded mode's two lanes (this process starts at once, Ray's
workers join when up), what a failed Ray start or a failing task does, the serial mode.

The project jobs on top (bit-identical results on every worker count, a real two-node
cluster) are in test_project.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from drotrack_annotate import parallel
from drotrack_annotate.errors import InputError
from drotrack_annotate.parallel import Task, run_tasks

REPO = Path(__file__).resolve().parent.parent


def _square(x: int, progress=None) -> int:  # noqa: ANN001
    if progress is not None:
        progress(x)
    return x * x


def _fails(x: int, progress=None) -> int:  # noqa: ANN001
    raise ValueError(f"bug in task {x}")


def _no_ray(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Ray's start fails at once (no Ray process is started); returns the warnings seen."""
    def start_ray(workers: int | None, address: str | None) -> None:
        raise InputError("cannot start an embedded Ray: no space left on device")

    monkeypatch.setattr(parallel, "start_ray", start_ray)
    return []


def test_serial_mode_runs_in_order_in_this_thread() -> None:
    seen: list[tuple[str, int, int]] = []
    done: list[int] = []
    tasks = [Task(f"t{i}", _square, (i,), weight=i) for i in range(5)]
    stats = run_tasks(tasks, lambda t, r, e: seen.append((t.key, r, threading.get_ident())), workers=1,
                      progress=done.append)
    assert [(k, r) for k, r, _ in seen] == [(f"t{i}", i * i) for i in range(5)]
    assert {tid for *_, tid in seen} == {threading.get_ident()}
    assert sum(done) == 10 and stats.on_driver == 5 and stats.on_ray == 0


def test_embedded_mode_finishes_the_job_here_when_ray_cannot_start(monkeypatch: pytest.MonkeyPatch) -> None:
    _no_ray(monkeypatch)
    warned: list[str] = []
    seen: list[tuple[str, int | None, str | None, int]] = []
    tasks = [Task(f"t{i}", _square, (i,), weight=i) for i in range(6)]
    stats = run_tasks(tasks, lambda t, r, e: seen.append((t.key, r, e, threading.get_ident())), workers=2,
                      warn=warned.append)
    # Every task once, longest first, in the caller's thread; one warning line, nothing lost.
    assert [k for k, *_ in seen] == [f"t{i}" for i in reversed(range(6))]
    assert all(r == int(k[1:]) ** 2 and e is None for k, r, e, _ in seen)
    assert {tid for *_, tid in seen} == {threading.get_ident()}
    assert len(warned) == 1 and "no space left on device" in warned[0] and "this process alone" in warned[0]
    assert (stats.on_driver, stats.on_ray, stats.start_s) == (6, 0, 0.0)
    assert not [t for t in threading.enumerate() if t.name == "drotrack-ray-lane"]


def test_a_ray_that_times_out_starting_is_a_warning_and_the_job_finishes_here(monkeypatch: pytest.MonkeyPatch) -> None:
    # Ray raises a bare Exception when its node does not come up in time (seen at load 25).
    ray = pytest.importorskip("ray")

    def init(*args: object, **kwargs: object) -> None:
        raise Exception("The current node timed out during startup. This could happen because ...")

    monkeypatch.setattr(ray, "init", init)
    with pytest.raises(InputError, match="cannot start an embedded Ray: The current node timed out during startup"):
        parallel.start_ray(1, None)
    warned: list[str] = []
    seen: list[str] = []
    stats = run_tasks([Task(f"t{i}", _square, (i,)) for i in range(3)], lambda t, r, e: seen.append(t.key),
                      workers=2, warn=warned.append)
    assert sorted(seen) == ["t0", "t1", "t2"] and stats.on_driver == 3
    assert len(warned) == 1 and "timed out during startup" in warned[0]


def test_embedded_mode_a_failing_task_stops_the_job_with_its_own_error(monkeypatch: pytest.MonkeyPatch) -> None:
    _no_ray(monkeypatch)
    tasks = [Task("ok", _square, (1,), weight=1), Task("bad", _fails, (2,), weight=2)]
    with pytest.raises(ValueError, match="bug in task 2"):
        run_tasks(tasks, lambda t, r, e: None, workers=2, warn=lambda line: None)
    assert not [t for t in threading.enumerate() if t.name == "drotrack-ray-lane"]  # joined, not left running


def test_cluster_mode_refuses_an_address_nothing_listens_on() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(InputError, match="nothing answers there") as e:
        run_tasks([Task("t", _square, (1,))], lambda t, r, e: None, ray_address=f"127.0.0.1:{port}", workers=None)
    assert "alone" not in str(e.value)  # a cluster job does not fall back to this process


# A job in a fresh interpreter (Ray is started there, not in pytest's process). The driver's
# first task waits until a task has run in another process: it passes only if Ray's worker
# joined the job while this process was working on it. Task functions live in __main__, so
# Ray ships them to the worker by value.
_LANES = r"""
import json, os, sys, threading, time
from pathlib import Path
from drotrack_annotate.parallel import Task, run_tasks

GATE = Path(sys.argv[1])
DRIVER = os.getpid()
FAILED = GATE.parent / (GATE.name + ".ray-failed")

def work(key, progress=None):
    from drotrack_annotate import video
    (GATE / f"{key}.{os.getpid()}").write_text(str(video._ONE_CORE))  # each lane decodes in its own thread
    if os.getpid() == DRIVER:
        deadline = time.monotonic() + 300
        while not any(p.suffix[1:].isdigit() and int(p.suffix[1:]) != DRIVER for p in GATE.iterdir()):
            if FAILED.exists():  # Ray could not start: the driver runs every task (checked below)
                break
            if time.monotonic() > deadline:
                raise TimeoutError("no task ran on a Ray worker within 300 s")
            time.sleep(0.05)
        for d in Path("/proc").iterdir():  # the niceness of the Ray processes this one started
            try:
                st = (d / "stat").read_text()
            except (OSError, ValueError):
                continue
            f = st[st.rindex(")") + 2:].split()
            if d.name.isdigit() and int(f[1]) == DRIVER and st[st.index("(") + 1:st.rindex(")")] in ("gcs_server", "raylet"):
                NICE[st[st.index("(") + 1:st.rindex(")")]] = int(f[16])
            if d.name.isdigit() and int(f[1]) == DRIVER:
                with open(d / "cmdline") as c:
                    CHILDREN.append(c.read().replace("\0", " "))
    if progress is not None:
        progress(10)
    return os.getpid()

seen, frames, main, NICE, CHILDREN = [], [0], threading.get_ident(), {}, []

def on_result(t, r, e):
    assert threading.get_ident() == main, "on_result outside the caller's thread"
    seen.append((t.key, r, e))

def progress(k):
    assert threading.get_ident() == main, "progress outside the caller's thread"
    frames[0] += k

tasks = [Task(f"t{i}", work, (f"t{i}",), weight=10 - i) for i in range(6)]
def warn(line):
    FAILED.write_text(line)

st = run_tasks(tasks, on_result, workers=2, progress=progress, warn=warn)
print(json.dumps({"driver": DRIVER, "seen": seen, "frames": frames[0], "on_driver": st.on_driver,
                  "on_ray": st.on_ray, "start_s": st.start_s, "run_s": st.run_s, "nice": NICE,
                  "driver_nice": os.nice(0), "children": CHILDREN,
                  "ray_failed": FAILED.read_text() if FAILED.exists() else None}))
"""


@pytest.mark.slow
def _lanes_job(gate: Path) -> dict:
    # A $RAY_ADDRESS naming a cluster that is gone (a user's, an earlier job's) must not capture
    # the embedded Ray: before address="local" this job then ran alone and the driver's first
    # task waited for a Ray worker that never came.
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ADDRESS="127.0.0.1:1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    gate.mkdir()
    p = subprocess.run([sys.executable, "-c", _LANES, str(gate)], capture_output=True, text=True,
                       timeout=600, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_embedded_mode_works_here_at_once_and_ray_workers_join(tmp_path: Path) -> None:
    # Ray gives its raylet 30 s to register (ray/_private/node.py, not configurable); on a
    # machine at load 15-20, at RAY_NICE, it sometimes does not, and the job then warns once and
    # finishes in this process, which is checked here too. The claim under test (Ray's worker
    # joins while the driver works) needs a Ray that started: up to three jobs for one.
    for attempt in range(3):
        tmp_path = tmp_path.parent / f"{tmp_path.name}-{attempt}"
        out = _lanes_job(tmp_path)
        if out["ray_failed"] is None:
            break
        assert "cannot start an embedded Ray" in out["ray_failed"], out["ray_failed"]
        assert sorted(k for k, _, _ in out["seen"]) == [f"t{i}" for i in range(6)]
        assert out["on_driver"] == 6 and out["on_ray"] == 0 and out["frames"] == 60
        assert {r for _, r, _ in out["seen"]} == {out["driver"]}
    assert out["ray_failed"] is None, f"the embedded Ray did not start in three jobs: {out['ray_failed']}"
    keys = sorted(k for k, _, _ in out["seen"])
    assert keys == [f"t{i}" for i in range(6)]  # every task exactly once
    assert all(e is None for _, _, e in out["seen"])
    pids = {r for _, r, _ in out["seen"]}
    assert out["driver"] in pids and len(pids) == 2, pids  # this process and one Ray worker (2 - 1 CPUs)
    ran = sorted(q.name for q in tmp_path.iterdir())
    assert len(ran) == 6, ran  # no task ran twice (in both lanes)
    assert {q.read_text() for q in tmp_path.iterdir()} == {"True"}  # no decode thread in either lane
    assert out["on_driver"] + out["on_ray"] == 6 and out["on_driver"] >= 1 and out["on_ray"] >= 1
    # The first task (the longest) is the driver's, started before Ray was up.
    assert (tmp_path / f"t0.{out['driver']}").exists()
    assert out["frames"] == 60  # the workers' progress reached the caller too
    assert 0 < out["start_s"] < out["run_s"]
    # Ray's start does not take the driver's CPU: its processes run nicer than the driver.
    assert set(out["nice"]) == {"gcs_server", "raylet"}, out["nice"]
    assert all(v >= min(19, out["driver_nice"] + parallel.RAY_NICE) for v in out["nice"].values()), out
    # A lean head: the GCS and raylet, none of the autoscaler monitor, log monitor or API server.
    started = " | ".join(out["children"])
    assert "gcs_server" in started and "raylet" in started, started
    for skipped in ("autoscaler/_private/monitor.py", "log_monitor.py", "dashboard/dashboard.py"):
        assert skipped not in started, (skipped, started)


def test_task_thread_settings_reach_a_torch_imported_later() -> None:
    # A task's one-thread setting must hold for torch whether it was imported before (full
    # preset in a warm process) or only later by the tracker (it is not imported for it).
    code = ("import sys\nfrom drotrack_annotate.project import _set_threads\n"
            "pre = sys.argv[1] == 'pre'\n"
            "if pre:\n    import torch\n"
            "_set_threads()\nassert pre or 'torch' not in sys.modules\n"
            "import torch, cv2\nprint(torch.get_num_threads(), cv2.getNumThreads())\n")
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    for when in ("pre", "post"):
        p = subprocess.run([sys.executable, "-c", code, when], capture_output=True, text=True, timeout=300, env=env)
        assert p.returncode == 0, p.stderr
        assert p.stdout.split() == ["1", "1"], (when, p.stdout)


def test_a_lane_decodes_its_frames_in_its_own_thread_and_the_frames_are_the_same() -> None:
    # A lane of a parallel job is one core: no decode thread beside it (it would take CPU from
    # the other lane), and the same frames as the serial path's read-ahead.
    import numpy as np

    from drotrack_annotate.video import decode_frames_ahead, one_core

    def frame(i: int) -> np.ndarray:
        threads.add(threading.get_ident())
        return np.full((4, 4, 3), i, np.uint8)

    threads: set[int] = set()
    with one_core():
        inline = [(i, f.copy()) for i, f in decode_frames_ahead(frame, range(20))]
    assert threads == {threading.get_ident()}
    ahead = [(i, f.copy()) for i, f in decode_frames_ahead(frame, range(20))]
    assert [i for i, _ in inline] == [i for i, _ in ahead] == list(range(20))
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(inline, ahead, strict=True))
