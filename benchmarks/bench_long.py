"""Long work: peak memory of ``track`` over 1k vs 10k frames (memory must stay flat).

    .venv/bin/python benchmarks/bench_long.py [--frames 1000,10000] [--size 320x240]
                                             [--preset full] [--work DIR] [--no-session]

A synthetic drone-like video (``synth.make_sequence``, a 400-frame clip played forwards and
backwards so the motion stays continuous) of each length is written once (MJPG AVI). Each measurement runs the installed console script as the only child
of a fresh helper process, which reports ``getrusage(RUSAGE_CHILDREN).ru_maxrss``: the peak RSS
of that one command, imports included. Two modes:

* ``file``: ``track VIDEO --box B -o boxes.txt`` (the boxes are kept in a list: 4 floats/frame);
* ``session``: ``track SESSION --box B`` after ``ingest`` (proposals, diagnostics and the run
  file are written as it goes; the proposals are applied to the session at the end).

Prints one row per (mode, frames): peak RSS, wall time, tracker fps (from ``--json-stats`` in
file mode), frames reported lost (file mode), then the 10k/1k RSS ratio per mode. Flat memory means a ratio close to 1.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import boxio  # noqa: E402
from drotrack_annotate.synth import make_sequence, write_video  # noqa: E402

CONSOLE = str(Path(sys.executable).with_name("drotrack-annotate"))


def child_rss(argv: list[str]) -> None:
    """Helper mode: run ``argv`` as this process's only child; print its peak RSS (KiB) and time."""
    t = time.perf_counter()
    p = subprocess.run(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    print(json.dumps({"rc": p.returncode, "rss_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
                      "wall_s": wall, "stdout": p.stdout[-4000:], "stderr": p.stderr[-2000:]}))


def measure(argv: list[str]) -> dict:
    """Peak RSS and wall time of ``argv`` in a fresh helper process (so nothing else counts)."""
    out = subprocess.run([sys.executable, __file__, "--child-rss", "--", *argv], check=True,
                         stdout=subprocess.PIPE, text=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    if res["rc"] != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({res['rc']}): {res['stderr']}")
    return res


#: Frames of the synthetic clip; longer videos play it forwards and backwards (ping-pong), so
#: the motion stays continuous and the tracker keeps tracking instead of idling lost.
CLIP = 400


def pingpong(i: int, n: int) -> int:
    """Frame of an ``n``-frame clip shown at step ``i`` of a forwards-backwards loop."""
    k = i % (2 * n - 2)
    return k if k < n else 2 * n - 2 - k


def make_video(path: Path, n: int, width: int, height: int) -> str:
    """Write the synthetic video; return the 1-based init box of frame 0 as X,Y,W,H."""
    seq = make_sequence(min(n, CLIP), width, height, 7, occlusion=False)
    cache: dict[int, object] = {}

    def frames():
        for i in range(n):
            j = pingpong(i, len(seq))
            if j not in cache:
                cache[j] = seq[j]
            yield cache[j]

    got = write_video(frames(), path, fps=seq.fps, fourcc="MJPG")
    assert got == n
    b = seq.boxes[0]
    assert b is not None
    return boxio.format_box(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", default="1000,10000")
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--no-session", action="store_true", help="Only the file mode.")
    args = ap.parse_args()
    counts = [int(x) for x in args.frames.split(",")]
    width, height = (int(v) for v in args.size.lower().split("x"))
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-long-"))
    work.mkdir(parents=True, exist_ok=True)

    rows = []
    for n in counts:
        video = work / f"synth{n}.avi"
        box = make_video(video, n, width, height)
        out = work / f"boxes{n}.txt"
        r = measure([CONSOLE, "track", str(video), "--box", box, "--preset", args.preset, "-o", str(out),
                     "--force", "--quiet", "--json-stats"])
        stats = json.loads(r["stdout"].strip().splitlines()[-1])
        got = boxio.read_boxes(out)
        assert len(got) == n, f"{out}: {len(got)} lines for {n} frames"
        rows.append(("file", n, r["rss_kib"], r["wall_s"], stats.get("tracker_fps"), sum(b is None for b in got)))
        if not args.no_session:
            sess = work / f"synth{n}.session"
            subprocess.run([CONSOLE, "ingest", str(video), "-o", str(sess), "--force", "--quiet"], check=True,
                           stdout=subprocess.DEVNULL)
            r = measure([CONSOLE, "track", str(sess), "--box", box, "--preset", args.preset, "--quiet"])
            rows.append(("session", n, r["rss_kib"], r["wall_s"], n / r["wall_s"], None))

    print(f"# track memory over long videos ({width}x{height}, preset {args.preset}; "
          f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')})")
    print(f"{'mode':<8} {'frames':>7} {'peak RSS MiB':>13} {'wall s':>8} {'fps':>8} {'lost':>6}")
    for mode, n, rss, wall, fps, lost in rows:
        fps_s = f"{fps:8.1f}" if isinstance(fps, (int, float)) else f"{'-':>8}"
        print(f"{mode:<8} {n:>7} {rss / 1024:>13.1f} {wall:>8.1f} {fps_s} {'-' if lost is None else lost:>6}")
    print("(fps: tracker fps from --json-stats in file mode; whole command, imports included, in session mode)")
    for mode in sorted({r[0] for r in rows}):
        mine = sorted((r for r in rows if r[0] == mode), key=lambda r: r[1])
        if len(mine) >= 2:
            a, b = mine[0], mine[-1]
            print(f"{mode}: peak RSS {b[1]} / {a[1]} frames = {b[2] / a[2]:.3f}x "
                  f"(+{(b[2] - a[2]) / 1024:.1f} MiB for {b[1] - a[1]} more frames)")


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child-rss":
        child_rss(sys.argv[3:] if sys.argv[2] == "--" else sys.argv[2:])
    else:
        main()
