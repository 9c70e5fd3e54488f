"""``track`` end to end on the six real 1280x720 JPEG sequences: fps, where the time goes, ratios.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_track.py [--shared ../shared] [--rounds 3]
        [--baseline DIR]   # also the CLI of another checkout (e.g. `git archive` of main), same rounds

Every row runs over all six sequences of ``<shared>/data`` (each from its ground truth's first
valid box, as ``track --gt`` does), one sequence after the other; rows are interleaved round by
round (a shared, loaded machine drifts: each round measures every row under the same load) and
the table shows the median round. Rows:

* ``CLI folder``: ``drotrack-annotate track <seq>/img --gt ... -o boxes.txt --json-stats --quiet``
  in a subprocess, as a user runs it (start-up and imports included);
* ``CLI session``: the same on a session ingested from the folder (the run, its proposals and
  diagnostics written to the session's MCAP files; a new track each time);
* ``library folder`` / ``library session``: ``track_sequence`` on the open folder, and
  ``Session.retrack`` on the session, in this process (no start-up);
* ``decode only``: the frames the library path gets, read and decoded ahead, no tracker (the
  ceiling of the library path), and the engine alone on frames decoded beforehand;
* presets: ``angular`` (the default), ``nano`` (NanoTrack v2, ``--nano-models``).

Split columns (seconds over the six sequences): start-up = from spawning the CLI to its
``track`` command running (interpreter, imports, argument parsing; from ``--json-stats``'s
``command_started_unix``); open = listing and header checks; load = the engine's creation;
wait = the tracker blocked on the next decoded frame; engine = in the tracker; write = the
box file; rest = everything else (process exit included). For the session rows the writing is
everything but waiting and tracking. Load average is printed before and after: on a loaded
2-core machine absolute fps move by 2x from minute to minute, compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import boxio  # noqa: E402
from drotrack_annotate.tracker.run import LoopClock, track_sequence  # noqa: E402

SEQUENCES = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")


@dataclass(frozen=True)
class Seq:
    name: str
    folder: Path
    gt: Path
    start: int
    frames: int


@dataclass
class Sample:
    """One row's figures over every sequence in one round."""

    frames: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    split: dict[str, float] = field(default_factory=dict)

    def add(self, frames: int, wall_s: float, split: dict[str, float], cpu_s: float = 0.0) -> None:
        self.frames += frames
        self.wall_s += wall_s
        self.cpu_s += cpu_s
        for k, v in split.items():
            self.split[k] = self.split.get(k, 0.0) + v

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def cpu_ms(self) -> float:
        """CPU time (user + system, every thread) per frame: what the load does not change much."""
        return 1e3 * self.cpu_s / self.frames if self.frames else float("nan")


def cpu(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


class CpuClock:
    """CPU seconds of this process (threads included), or of its finished children."""

    def __init__(self, children: bool = False) -> None:
        self.who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
        self.t0 = cpu(self.who)

    def __call__(self) -> float:
        return cpu(self.who) - self.t0


def load_sequences(data: Path) -> list[Seq]:
    out = []
    for name in SEQUENCES:
        d = data / name
        gt = d / f"{name}.txt"
        boxes = boxio.read_boxes(gt)
        start = next(i for i, b in enumerate(boxes) if b is not None)
        out.append(Seq(name, d / "img", gt, start, len(boxes) - start))
    return out


# --------------------------------------------------------------------------------------------
# The CLI, as a user runs it
# --------------------------------------------------------------------------------------------
def cli(code: Path, args: list[str]) -> tuple[float, float, dict, float]:
    """Run ``drotrack-annotate`` of checkout ``code``; (spawn time, wall s, --json-stats dict or {}, CPU s)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    env.pop("DROTRACK_TEST_PAUSE_AFTER_FRAME", None)
    t_spawn = time.time()
    c = CpuClock(children=True)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "drotrack_annotate", *args], env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t
    cpu_s = c()
    if p.returncode != 0:
        raise SystemExit(f"drotrack-annotate {' '.join(args)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    stats = {}
    for line in p.stdout.splitlines():
        if line.startswith("{"):
            stats = json.loads(line)
    return t_spawn, wall, stats, cpu_s


def cli_folder(code: Path, seqs: list[Seq], preset: str, nano: list[str], work: Path) -> Sample:
    s = Sample()
    for q in seqs:
        out = work / f"{q.name}.{preset}.txt"
        t_spawn, wall, st, cpu_s = cli(code, ["track", str(q.folder), "--gt", str(q.gt), "--preset", preset, *nano,
                                       "-o", str(out), "--force", "--quiet", "--json-stats"])
        split = {}
        if "split_s" in st:
            sp = st["split_s"]
            startup = st["command_started_unix"] - t_spawn
            split = {"startup": startup, "open": sp["open_s"], "load": sp["engine_load_s"], "wait": sp["frames_wait_s"],
                     "engine": sp["engine_s"], "write": sp["write_s"]}
            split["rest"] = wall - sum(split.values())
        s.add(q.frames, wall, split, cpu_s)
    return s


def fresh(session: Path) -> Path:
    """A copy of a just-ingested session (untimed): every run starts from the same files."""
    copy = session.with_name("run.session")
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(session, copy)
    return copy


def cli_session(code: Path, sessions: dict[str, Path], seqs: list[Seq], preset: str, nano: list[str]) -> Sample:
    s = Sample()
    for q in seqs:
        _t, wall, _st, cpu_s = cli(code, ["track", str(fresh(sessions[q.name])), "--gt", str(q.gt), "--preset", preset, *nano, "--quiet"])
        s.add(q.frames, wall, {}, cpu_s)
    return s


# --------------------------------------------------------------------------------------------
# The library, in this process
# --------------------------------------------------------------------------------------------
def make(preset: str, nano_dir: Path | None) -> Callable[[], object]:
    from drotrack_annotate.tracker.engines import make_engine

    return lambda: make_engine(preset, nano_dir=nano_dir)


def lib_folder(seqs: list[Seq], preset: str, nano_dir: Path | None) -> Sample:
    from drotrack_annotate.video import open_source

    s = Sample()
    for q in seqs:
        c = CpuClock()
        t = time.perf_counter()
        with open_source(q.folder) as src:
            t_open = time.perf_counter() - t
            t = time.perf_counter()
            tracker = make(preset, nano_dir)()
            t_load = time.perf_counter() - t
            init = boxio.read_boxes(q.gt)[q.start]
            clock = LoopClock()
            t = time.perf_counter()
            n = sum(1 for _ in track_sequence(src, init, preset, q.start, tracker=tracker, clock=clock))  # type: ignore[arg-type]
            loop = time.perf_counter() - t
        wall = t_open + t_load + loop
        s.add(n, wall, {"open": t_open, "load": t_load, "wait": clock.frames_s, "engine": clock.engine_s, "rest": loop - clock.frames_s - clock.engine_s}, c())
    return s


class _TimedEngine:
    """An engine whose init/update time is summed (for the session rows' split)."""

    def __init__(self, inner: object, acc: dict[str, float]) -> None:
        self._inner, self._acc = inner, acc

    def __getattr__(self, name: str) -> object:
        return getattr(self._inner, name)

    def init(self, frame, box):  # noqa: ANN001, ANN201
        t = time.perf_counter()
        try:
            return self._inner.init(frame, box)  # type: ignore[attr-defined]
        finally:
            self._acc["engine"] += time.perf_counter() - t

    def update(self, frame):  # noqa: ANN001, ANN201
        t = time.perf_counter()
        try:
            return self._inner.update(frame)  # type: ignore[attr-defined]
        finally:
            self._acc["engine"] += time.perf_counter() - t


def lib_session(sessions: dict[str, Path], seqs: list[Seq], preset: str, nano_dir: Path | None) -> Sample:
    from drotrack_annotate.session import Session

    s = Sample()
    for q in seqs:
        acc = {"engine": 0.0}
        base = make(preset, nano_dir)
        init = boxio.read_boxes(q.gt)[q.start]
        path = fresh(sessions[q.name])
        c = CpuClock()
        t = time.perf_counter()
        with Session.open(path, autosave_s=None) as ses:
            t_open = time.perf_counter() - t
            tid = ses.add_track("object")
            ses.set_box(tid, q.start, init)
            t = time.perf_counter()
            ses.retrack(tid, q.start, preset=preset, tracker_factory=lambda: _TimedEngine(base(), acc))
            t_run = time.perf_counter() - t
            t = time.perf_counter()
        t_close = time.perf_counter() - t  # saving the session
        s.add(q.frames, t_open + t_run + t_close, {"open": t_open, "engine": acc["engine"], "rest": t_run - acc["engine"] + t_close}, c())
    return s


def decode_only(seqs: list[Seq], sessions: dict[str, Path] | None) -> Sample:
    from drotrack_annotate.video import open_source

    s = Sample()
    for q in seqs:
        c = CpuClock()
        t = time.perf_counter()
        with open_source(sessions[q.name] if sessions else q.folder) as src:
            n = sum(1 for _ in src.iter_frames(q.start))
        s.add(n, time.perf_counter() - t, {}, c())
    return s


def engine_only(seqs: list[Seq], preset: str, nano_dir: Path | None, frames: dict[str, list]) -> Sample:
    class Listed(list):
        def frame(self, i: int):  # noqa: ANN201
            return self[i]

    s = Sample()
    for q in seqs:
        src = Listed(frames[q.name])
        tracker = make(preset, nano_dir)()
        clock = LoopClock()
        c = CpuClock()
        t = time.perf_counter()
        n = sum(1 for _ in track_sequence(src, boxio.read_boxes(q.gt)[q.start], preset, q.start, tracker=tracker, clock=clock))  # type: ignore[arg-type]
        s.add(n, time.perf_counter() - t, {"engine": clock.engine_s}, c())
    return s


# --------------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--baseline", type=Path, help="another checkout whose CLI runs in the same rounds (rows marked 'baseline')")
    ap.add_argument("--no-nano", action="store_true", help="leave out the NanoTrack rows")
    ap.add_argument("--json", type=Path, help="also write the medians as JSON here")
    args = ap.parse_args()
    args.shared = args.shared.resolve()
    seqs = load_sequences(args.shared / "data")
    nano_dir = args.shared / "models" / "nanotrackv2"
    nano = ["--nano-models", str(nano_dir)]
    work = Path(tempfile.mkdtemp(prefix="bench_track-"))
    load0 = os.getloadavg()
    try:
        from drotrack_annotate.ingest import ingest
        from drotrack_annotate.video import open_source

        sessions = {}
        for q in seqs:
            sessions[q.name] = work / f"{q.name}.session"
            ingest(q.folder, sessions[q.name])
        frames = {}
        for q in seqs:
            with open_source(q.folder) as src:
                frames[q.name] = [src.frame(i) for i in range(len(src))]

        rows: dict[str, Callable[[], Sample]] = {
            "decode only, folder (library)": lambda: decode_only(seqs, None),
            "decode only, session (library)": lambda: decode_only(seqs, sessions),
            "engine only angular (frames in memory)": lambda: engine_only(seqs, "angular", None, frames),
            "CLI folder angular": lambda: cli_folder(REPO, seqs, "angular", [], work),
            "CLI session angular": lambda: cli_session(REPO, sessions, seqs, "angular", []),
            "library folder angular": lambda: lib_folder(seqs, "angular", None),
            "library session angular": lambda: lib_session(sessions, seqs, "angular", None),
        }
        if not args.no_nano:
            rows.update({
                "engine only nano (frames in memory)": lambda: engine_only(seqs, "nano", nano_dir, frames),
                "CLI folder nano": lambda: cli_folder(REPO, seqs, "nano", nano, work),
                "library folder nano": lambda: lib_folder(seqs, "nano", nano_dir),
            })
        if args.baseline is not None:
            base = args.baseline.resolve()
            rows["baseline: CLI folder angular"] = lambda: cli_folder(base, seqs, "angular", [], work)
            rows["baseline: CLI session angular"] = lambda: cli_session(base, sessions, seqs, "angular", [])
        samples: dict[str, list[Sample]] = {k: [] for k in rows}
        for r in range(args.rounds):
            for name, fn in rows.items():
                samples[name].append(fn())
            print(f"round {r + 1}/{args.rounds} done, load {os.getloadavg()[0]:.2f}", file=sys.stderr)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load1 = os.getloadavg()
    report(samples, seqs, load0, load1, args.rounds, args.json)


def report(samples: dict[str, list[Sample]], seqs: list[Seq], load0: tuple, load1: tuple, rounds: int, out: Path | None) -> None:
    med = {k: sorted(v, key=lambda s: s.fps)[len(v) // 2] for k, v in samples.items()}
    n = sum(q.frames for q in seqs)
    print(f"\n`track` end to end, six real 1280x720 JPEG sequences ({n} frames), median of {rounds} interleaved rounds")
    print(f"machine: {os.cpu_count()} cores; load average (1/5/15 min) before {'/'.join(f'{x:.2f}' for x in load0)}, "
          f"after {'/'.join(f'{x:.2f}' for x in load1)}\n")
    ref = med.get("CLI folder angular")
    cols = ["startup", "open", "load", "wait", "engine", "write", "rest"]
    print(f"| row | fps | fps range | x CLI folder angular | CPU ms/frame | frames per CPU s | {' | '.join(c + ' s' for c in cols)} |")
    print("|---|---|---|---|---|---|" + "---|" * len(cols))
    for k, m in med.items():
        lo, hi = min(s.fps for s in samples[k]), max(s.fps for s in samples[k])
        ratio = f"{m.fps / ref.fps:.2f}" if ref else ""
        sp = " | ".join(f"{m.split[c]:.2f}" if c in m.split else "" for c in cols)
        cpu_ms = statistics.median(x.cpu_ms for x in samples[k])
        print(f"| {k} | {m.fps:.0f} | {lo:.0f}-{hi:.0f} | {ratio} | {cpu_ms:.2f} | {1e3 / cpu_ms:.0f} | {sp} |")
    ratios = []
    def r(a: str, b: str) -> None:
        if a in med and b in med:
            ratios.append(f"{a} / {b}: {med[a].fps / med[b].fps:.2f}")
    r("CLI folder angular", "decode only, folder (library)")
    r("library folder angular", "decode only, folder (library)")
    r("CLI folder angular", "CLI folder nano")
    r("engine only angular (frames in memory)", "engine only nano (frames in memory)")
    r("CLI session angular", "CLI folder angular")
    r("CLI folder angular", "baseline: CLI folder angular")
    r("CLI session angular", "baseline: CLI session angular")
    print("\nratios (median rounds): " + "; ".join(ratios))
    print("CPU ms/frame: every thread's user + system time per frame (the CLI's start-up included): on an idle "
          "machine the fps is at most 1000 / CPU ms x the cores the run keeps busy")
    if out is not None:
        out.write_text(json.dumps({k: {"fps": m.fps, "frames": m.frames, "wall_s": m.wall_s, "cpu_s": m.cpu_s, "split_s": m.split} for k, m in med.items()}, indent=1))


if __name__ == "__main__":
    main()
