"""Scaling of project jobs: ``ingest --project``, ``track PROJECT`` and ``bench`` with 1 vs N workers.

On the six real sequences of ``../shared/data`` (1,564 frames of 1280x720 JPEG), each job is
the real command as a user runs it (``python -m drotrack_annotate ...`` in a fresh process,
so every mode pays its own imports, Ray's start and shutdown), with 1 and then N workers,
alternated ``--repeat`` times (a shared machine's load drifts within minutes):

* ``ingest SOURCE -o P --project [--workers N]``
* ``track P [--workers N]`` (pre-labelling from the imported first boxes, ``--preset``), each
  on its own copy of one ingested project;
* ``bench DATA -t TRACKERS [--workers N]`` (1 worker: the serial ``bench.bench``; N: the
  (tracker, sequence) pairs as tasks).

Each command runs in its own session (``setsid``; its autogroup gets this script's nice
value): with the kernel's autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``)
a session shares the CPUs with the other sessions of the machine as one unit, so both modes
get the same treatment (and on a loaded machine N workers get no more CPU than 1), and the CPU
seconds of every process in it (the command, Ray's processes, its workers) are summed from
``/proc``. Each row: the wall time, the CPU seconds of the job's processes, the load during
it (1-minute load average at the start and end; the mean number of runnable threads on the
machine, ours included), and the N-worker row's speed-up over the 1-worker row of the same
repeat. The N-worker results are checked equal to the serial ones (proposals; bench boxes
and figures), so a faster wrong answer cannot pass.

Usage (from the repository root):
    .venv/bin/python benchmarks/bench_project.py [--workers 2] [--jobs track,bench] [--repeat 3]
        [--preset angular] [--trackers drotrack-full,drotrack-angular] [--wait-idle 1.5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import project as prj  # noqa: E402
from drotrack_annotate.params import DEFAULT_PRESET  # noqa: E402
from drotrack_annotate.parallel import run_tasks  # noqa: E402

HZ = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Row:
    job: str
    workers: int
    one_core: bool
    rep: int
    wall: float
    cpu: float
    load0: float
    load1: float
    runnable: float


class _Sampler(threading.Thread):
    """CPU seconds of every process of one session (the max seen per pid: a process that
    exits between two looks loses at most one interval), and the machine's runnable threads."""

    def __init__(self, sid: int) -> None:
        super().__init__(daemon=True)
        self.sid, self.cpu, self.runnable, self.stop = sid, {}, [], threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            self.look()
            self.stop.wait(0.2)

    def look(self) -> None:
        with open("/proc/loadavg") as f:
            self.runnable.append(int(f.read().split()[3].split("/")[0]))
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                with open(f"/proc/{d}/stat") as f:
                    st = f.read()
            except OSError:
                continue
            fields = st[st.rindex(")") + 2:].split()
            if int(fields[3]) == self.sid:
                self.cpu[d] = max(self.cpu.get(d, 0.0), (int(fields[11]) + int(fields[12])) / HZ)


def _cli(args: list[str], one_core: bool = False) -> tuple[float, float, float]:
    """Run the command in a session of its own; (wall s, CPU s of its processes, runnable).
    ``one_core``: on the first usable core only (the serial command's own read-ahead thread
    included), the baseline a per-core scaling figure needs."""
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    cores = {min(os.sched_getaffinity(0))} if one_core else None
    p = subprocess.Popen([sys.executable, "-m", "drotrack_annotate", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True,
                         preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None)
    # A new session is a new autogroup, whose weight ignores the process's nice value: give
    # it ours, so that `nice -n 10 bench_project.py` stays polite on a shared machine.
    try:
        Path(f"/proc/{p.pid}/autogroup").write_text(str(os.nice(0)))
    except OSError:
        pass
    s = _Sampler(p.pid)
    s.start()
    out, _ = p.communicate()
    wall = time.perf_counter() - t0
    s.stop.set()
    s.join()
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed (rc {p.returncode}):\n{out[-3000:]}")
    return wall, sum(s.cpu.values()), sum(s.runnable) / max(1, len(s.runnable))


def _proposals(project: Path) -> dict[str, list]:
    from drotrack_annotate.session import Session

    out = {}
    for e in prj.read_manifest(project).sessions:
        with Session.open(prj.session_path(project, e.name), read_only=True, autosave_s=None) as s:
            out[e.name] = [(t.track_id, f, None if p.box is None else p.box.as_tuple(), p.confidence, p.status.value)
                           for t in s.tracks() for f in range(len(s)) if (p := s.proposal(t.track_id, f)) is not None]
    return out


def _bench_figures(out: Path) -> tuple[dict, dict]:
    """The bench's per-frame boxes (results/*.txt) and its figures without times."""
    files = {str(q.relative_to(out)): q.read_bytes() for q in sorted((out / "results").rglob("*.txt"))}
    j = json.loads((out / "results.json").read_text())
    strip = {k: {m: v for m, v in x.items() if "fps" not in m and "time" not in m and m != "stage_ms"}
             for k, x in j["per_sequence"].items()}
    return files, {"per_sequence": strip, "effort": j.get("effort"), "status": j.get("status")}


def _wait_idle(limit: float | None, most_s: float) -> None:
    if limit is None:
        return
    t0 = time.monotonic()
    while os.getloadavg()[0] > limit and time.monotonic() - t0 < most_s:
        time.sleep(5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default=DEFAULT_PRESET, help="track's preset (default: track's own default)")
    ap.add_argument("--trackers", default="drotrack-full,drotrack-angular")
    ap.add_argument("--no-effort", action="store_true", help="bench: OPE only")
    ap.add_argument("--jobs", default="ingest,track,bench", help="which jobs to measure")
    ap.add_argument("--repeat", type=int, default=1,
                    help="1 and N workers alternated this many times (a shared machine's load drifts)")
    ap.add_argument("--wait-idle", type=float, default=None, metavar="LOAD",
                    help="before each pair of runs, wait (at most --wait-max s) for the 1-minute load to fall to LOAD")
    ap.add_argument("--wait-max", type=float, default=600.0)
    ap.add_argument("--no-one-core", action="store_true",
                    help="skip the 1-worker run restricted to one core (the per-core scaling baseline)")
    args = ap.parse_args()
    n = args.workers
    jobs = [j for j in ("ingest", "track", "bench") if j in args.jobs.split(",")]
    rows: list[Row] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_project-"))
    try:
        clips = prj.discover(args.data)
        frames = sum(c.frames_hint or 0 for c in clips)
        base = tmp / "base"
        m = prj.new_project(base, args.data, clips, False)
        prj.write_manifest(base, m)
        run_tasks(prj.ingest_tasks(base, clips, m), lambda t, r, e: None, workers=1)
        prj.write_manifest(base, replace(m, sessions=tuple(replace(e, status=prj.INGESTED) for e in m.sessions)))
        nano = REPO.parent / "shared" / "models" / "nanotrackv2"
        bench_args = ["bench", str(args.data), "-t", args.trackers, "--quiet", "--force",
                      *(["--nano-models", str(nano)] if nano.is_dir() else []), *(["--no-effort"] if args.no_effort else [])]
        for rep in range(args.repeat):
            for job in jobs:
                _wait_idle(args.wait_idle, args.wait_max)
                got = {}
                for w, one in ((1, False), (1, True), (n, False)):
                    if one and args.no_one_core:
                        continue
                    wk = [] if w == 1 else ["--workers", str(w)]
                    p = tmp / f"{job}{rep}-{w}{'c' if one else ''}"
                    if job == "ingest":
                        cmd = ["ingest", str(args.data), "-o", str(p), "--project", "-q", *wk]
                    elif job == "track":
                        shutil.copytree(base, p)
                        cmd = ["track", str(p), "--preset", args.preset, "--quiet", *wk]
                    else:
                        cmd = [*bench_args, "-o", str(p), *wk]
                    load0 = os.getloadavg()[0]
                    wall, cpu, runnable = _cli(cmd, one)
                    rows.append(Row(job, w, one, rep, wall, cpu, load0, os.getloadavg()[0], runnable))
                    print(f"# {rows[-1]}", file=sys.stderr, flush=True)  # what a killed run still shows
                    if job == "track":
                        got[(w, one)] = _proposals(p)
                    elif job == "bench":
                        got[(w, one)] = _bench_figures(p)
                    else:
                        got[(w, one)] = prj.read_manifest(p).sessions
                    shutil.rmtree(p)
                for k, v in got.items():
                    assert v == got[(1, False)], f"{job} with {k[0]} worker(s){' on one core' if k[1] else ''} differs from the serial {job}"
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _report(rows, args, len(clips), frames, n)


def _report(rows: list[Row], args: argparse.Namespace, clips: int, frames: int, n: int) -> None:
    trackers = args.trackers.split(",")
    units = {"ingest": frames, "track": frames, "bench": frames * len(trackers)}
    label = {"ingest": "ingest --project", "track": f"track PROJECT ({args.preset})",
             "bench": f"bench ({len(trackers)} trackers{', OPE only' if args.no_effort else ''})"}
    print(f"Project jobs on {clips} sequences, {frames} frames ({args.data}); {os.cpu_count()} cores; "
          f"the real commands, each in its own session; bench trackers: {args.trackers}")
    print("workers '1 (1 core)': the serial command on one core (sched_setaffinity), its read-ahead thread included")
    print()
    print("| job | rep | workers | wall s | CPU s (all its processes) | CPU s / wall s | frames/s | load 1-min start → end "
          "| runnable threads (mean) | speed-up vs 1 | vs 1 (1 core) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    base = {(r.job, r.rep): r for r in rows if r.workers == 1 and not r.one_core}
    core = {(r.job, r.rep): r for r in rows if r.workers == 1 and r.one_core}
    for r in rows:
        c = core.get((r.job, r.rep))
        vs_core = f"{c.wall / r.wall:.2f}x" if c is not None else "–"
        print(f"| {label[r.job]} | {r.rep + 1} | {r.workers}{' (1 core)' if r.one_core else ''} | {r.wall:.1f} | "
              f"{r.cpu:.1f} | {r.cpu / r.wall:.2f} | {units[r.job] / r.wall:.1f} | {r.load0:.1f} → {r.load1:.1f} | "
              f"{r.runnable:.1f} | {base[(r.job, r.rep)].wall / r.wall:.2f}x | {vs_core} |")
    print()

    def gm(xs: list[float]) -> float:
        return math.exp(sum(math.log(x) for x in xs) / len(xs))

    for job in dict.fromkeys(r.job for r in rows):
        par = [r for r in rows if r.job == job and r.workers == n]
        sps = [base[(r.job, r.rep)].wall / r.wall for r in par]
        line = f"{label[job]}: {n} workers vs 1: {', '.join(f'{x:.2f}x' for x in sps)} (geometric mean {gm(sps):.2f}x)"
        if all((r.job, r.rep) in core for r in par):
            spc = [core[(r.job, r.rep)].wall / r.wall for r in par]
            line += f"; vs 1 on one core: {', '.join(f'{x:.2f}x' for x in spc)} (geometric mean {gm(spc):.2f}x)"
        print(line)
        # On N idle cores a job takes at least its CPU / N: the speed-up the extra CPU of the
        # N-worker job (Ray, a second process's imports) still allows, whatever the load.
        c1 = gm([base[(r.job, r.rep)].cpu for r in par])
        cn = gm([r.cpu for r in par])
        cc = [core[(r.job, r.rep)].cpu for r in par if (r.job, r.rep) in core]
        bound = f"  CPU s: 1 worker {c1:.1f}, {n} workers {cn:.1f} (+{cn - c1:.1f}): on {n} idle cores at most " \
                f"{n * c1 / cn:.2f}x a one-core run of the serial command"
        if cc:
            bound += f" ({n * gm(cc) / cn:.2f}x from the one-core runs' CPU)"
        print(bound)


if __name__ == "__main__":
    main()
