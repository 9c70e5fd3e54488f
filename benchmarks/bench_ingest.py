"""Ingest throughput, random-access latency and ingest memory for 1280x720 sequences.

    .venv/bin/python benchmarks/bench_ingest.py [--shared ../shared] [--long 1000] [--work DIR]

Prints three tables:
1. ingest frames/s: the DTB70 Gull2 JPEG folder (stored as is) and a synthetic 1280x720 mp4
   (decoded and re-encoded at quality 90);
2. random access (200 random frames, median / p95 ms): our FrameStore (stored JPEG, full and
   half decode) against mcap's SeekingReader with a time filter (what a plain reader does);
3. peak RSS of ``drotrack-annotate ingest`` for a short and a 10x longer synthetic video, each
   ingest run as the only child of a fresh helper process (``resource.getrusage(RUSAGE_CHILDREN)``).
"""

from __future__ import annotations

import argparse
import json
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.ingest import ingest  # noqa: E402
from drotrack_annotate.store.frames import IMAGE_TOPIC, FrameStore, frame_time_ns  # noqa: E402
from drotrack_annotate.synth import make_sequence, write_video  # noqa: E402


def _ms(samples: list[float]) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s) * 1e3, s[min(len(s) - 1, int(round(0.95 * (len(s) - 1))))] * 1e3


def time_ingest(src: Path, out: Path, fps: float | None = None) -> tuple[int, float]:
    t = time.perf_counter()
    info = ingest(src, out, fps=fps, force=True)
    return info.frame_count, time.perf_counter() - t


def random_access(session: Path, n: int = 200, seed: int = 0) -> dict[str, tuple[float, float]]:
    from mcap.reader import make_reader

    res: dict[str, tuple[float, float]] = {}
    with FrameStore.open(session) as fs:
        idx = [random.Random(seed).randrange(len(fs)) for _ in range(n)]
        opens = []
        for _ in range(7):
            t0 = time.perf_counter()
            FrameStore.open(session).close()
            opens.append(time.perf_counter() - t0)
        res["open (summary + index build)"] = _ms(opens)
        for name, fn in (("jpeg(i) bytes", lambda i: fs.jpeg(i)),
                         ("frame(i) full decode", lambda i: fs.frame(i)),
                         ("frame(i, half=True)", lambda i: fs.frame(i, half=True))):
            times = []
            for i in idx:
                t = time.perf_counter()
                fn(i)
                times.append(time.perf_counter() - t)
            res[name] = _ms(times)
        fps = fs.info.fps
        t = time.perf_counter()
        for _ in fs.iter_frames():
            pass
        res["iter_frames() per frame"] = ((time.perf_counter() - t) / len(fs) * 1e3,) * 2
    with open(fs.path, "rb") as fh:
        reader = make_reader(fh)
        reader.get_summary()
        times = []
        for i in idx[: n // 2]:
            ft = frame_time_ns(i, fps)
            t = time.perf_counter()
            next(reader.iter_messages(topics=[IMAGE_TOPIC], starting_at=ft, ending_at=ft))
            times.append(time.perf_counter() - t)
        res["mcap SeekingReader time seek (bytes)"] = _ms(times)
    return res


def child_rss(argv: list[str]) -> int:
    """Peak RSS (KiB) of ``argv`` run as this helper's only child."""
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss


def peak_rss_of_ingest(video: Path, out: Path, via_cli: bool) -> int:
    """Peak RSS (KiB) of one ingest in a fresh process: the CLI, or the library alone."""
    if via_cli:
        cmd = [sys.executable, "-m", "drotrack_annotate", "ingest", str(video), "-o", str(out), "--force", "--quiet"]
    else:
        cmd = [sys.executable, "-c", "import sys; from drotrack_annotate.ingest import ingest; "
               "ingest(sys.argv[1], sys.argv[2], force=True)", str(video), str(out)]
    helper = [sys.executable, __file__, "--child-rss", "--", *cmd]
    res = subprocess.run(helper, check=True, capture_output=True, text=True)
    return int(res.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared")
    ap.add_argument("--short", type=int, default=100, help="frames in the short synthetic video")
    ap.add_argument("--long", type=int, default=1000, help="frames in the long one (10x)")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--child-rss", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("cmd", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_rss:
        print(child_rss(args.cmd))
        return 0

    tmp = tempfile.TemporaryDirectory(prefix="bench-ingest-") if args.work is None else None
    work = Path(tmp.name) if tmp is not None else args.work
    work.mkdir(parents=True, exist_ok=True)
    print(f"# bench_ingest  (python {sys.version.split()[0]}, {work})\n")

    # Synthetic 1280x720 videos: 300 frames for speed, short/long for memory.
    videos = {}
    for n in sorted({300, args.short, args.long}):
        p = work / f"synth_{n}.mp4"
        if not p.exists():
            write_video(make_sequence(n, 1280, 720, seed=11), p, 30.0, "mp4v")
        videos[n] = p

    rows = []
    gull = args.shared / "data" / "Gull2" / "img"
    sessions = {}
    if gull.is_dir():
        n, dt = time_ingest(gull, work / "gull2.session")
        rows.append(("Gull2 img/ (DTB70, JPEG stored as is)", n, dt))
        sessions["Gull2"] = work / "gull2.session"
    n, dt = time_ingest(videos[300], work / "synth300.session")
    rows.append(("synthetic mp4 (decode + JPEG q90)", n, dt))
    sessions["synthetic"] = work / "synth300.session"
    print("## Ingest, 1280x720\n")
    print("| source | frames | seconds | frames/s | MB/frame on disk |")
    print("|---|---|---|---|---|")
    for (name, n, dt), s in zip(rows, sessions.values()):
        size = (s / "frames.mcap").stat().st_size / n / 1e6
        print(f"| {name} | {n} | {dt:.2f} | {n / dt:.0f} | {size:.3f} |")

    print("\n## Random access, 1280x720 (200 random frames; ms median / p95)\n")
    results = {k: random_access(v) for k, v in sessions.items()}
    names = list(sessions)
    print("| operation | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for op in next(iter(results.values())):
        cells = []
        for k in names:
            med, p95 = results[k][op]
            cells.append(f"{med:.2f}" if med == p95 else f"{med:.2f} / {p95:.2f}")
        print(f"| {op} | " + " | ".join(cells) + " |")
    for k in names:
        ours = results[k]["jpeg(i) bytes"][0]
        theirs = results[k]["mcap SeekingReader time seek (bytes)"][0]
        print(f"\n{k}: FrameStore.jpeg is {theirs / ours:.0f}x faster than a SeekingReader time seek (median)")

    print("\n## Peak RSS of one ingest (fresh process each), synthetic 1280x720 mp4\n")
    print("| how | short frames | short MiB | long frames | long MiB | memory ratio | frames ratio |")
    print("|---|---|---|---|---|---|---|")
    rss = {}
    for via_cli, label in ((False, "library `ingest()`"), (True, "`drotrack-annotate ingest` CLI")):
        a = peak_rss_of_ingest(videos[args.short], work / "short.session", via_cli)
        b = peak_rss_of_ingest(videos[args.long], work / "long.session", via_cli)
        rss[label] = (a, b)
        print(f"| {label} | {args.short} | {a / 1024:.0f} | {args.long} | {b / 1024:.0f} | {b / a:.2f} | "
              f"{args.long / args.short:.0f} |")
    print(json.dumps({"ingest": [(r[0], r[1], round(r[1] / r[2], 1)) for r in rows], "rss_kib": rss}))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
