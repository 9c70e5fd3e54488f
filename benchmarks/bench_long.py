"""Long work: peak memory of ``track`` over 1k vs 10k frames (memory must stay flat).

    .venv/bin/python benchmarks/bench_long.py [--frames 1000,10000] [--size 320x240]
                                             [--preset full] [--work DIR] [--no-session]

A synthetic video with exact ground truth (a textured 40x40 square gliding over a noise
background, its 200-step motion played forwards and backwards so it stays continuous and the
tracker keeps tracking) of each length is written once (MJPG AVI). Each measurement runs the installed console script as the only child
of a fresh helper process, which reports ``getrusage(RUSAGE_CHILDREN).ru_maxrss``: the peak RSS
of that one command, imports included. Two modes:

* ``file``: ``track VIDEO --box B -o boxes.txt`` (the boxes are kept in a list: 4 floats/frame);
* ``session``: ``track SESSION --box B`` after ``ingest`` (proposals, diagnostics and the run
  file are written as it goes; the proposals are applied to the session at the end).

Prints one row per (mode, frames): peak RSS, wall time, tracker fps (from ``--json-stats`` in
file mode), frames off target (lost or IoU < 0.5, file mode), then the 10k/1k RSS ratio per mode. Flat memory means a ratio close to 1.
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

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drotrack_annotate import boxio  # noqa: E402
from drotrack_annotate.review_queue import box_iou  # noqa: E402
from drotrack_annotate.synth import write_video  # noqa: E402
from drotrack_annotate.types import Box  # noqa: E402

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


#: Steps of the clip's motion; longer videos play it forwards and backwards (ping-pong), so the
#: motion stays continuous and the tracker keeps tracking (a tracker idling LOST is cheaper and
#: would flatter the long run).
STEPS = 200


def pingpong(i: int, n: int) -> int:
    """Position of step ``i`` in a forwards-backwards loop over ``n`` positions."""
    k = i % (2 * n - 2)
    return k if k < n else 2 * n - 2 - k


def clip_frame(i: int, bg: np.ndarray, tex: np.ndarray) -> tuple[np.ndarray, Box]:
    """Frame ``i`` (BGR uint8 ``(H, W, 3)``): a textured square gliding over a noise background,
    and its exact 0-based box."""
    k = pingpong(i, STEPS)
    s = tex.shape[0]
    x, y = 20 + k, int(bg.shape[0] / 2 - s / 2 + 30 * np.sin(k / 15))
    im = bg.copy()
    im[y : y + s, x : x + s] = tex
    return im, Box(float(x), float(y), float(s), float(s))


def make_video(path: Path, n: int, width: int, height: int) -> tuple[str, list[Box]]:
    """Write the video; return the 1-based init box (X,Y,W,H) and the exact box of every frame."""
    rng = np.random.default_rng(0)
    bg = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (0, 0), 2.0)
    tex = cv2.resize(rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), (40, 40), interpolation=cv2.INTER_NEAREST)
    gt = [clip_frame(i, bg, tex)[1] for i in range(n)]
    got = write_video((clip_frame(i, bg, tex)[0] for i in range(n)), path, fps=30.0, fourcc="MJPG")
    assert got == n
    return boxio.format_box(gt[0]), gt


def off_target(boxes: list[Box | None], gt: list[Box]) -> int:
    """Frames where the tracker's box is missing or overlaps the true box by IoU < 0.5."""
    return sum(b is None or box_iou(b, g) < 0.5 for b, g in zip(boxes, gt))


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
        box, gt = make_video(video, n, width, height)
        out = work / f"boxes{n}.txt"
        r = measure([CONSOLE, "track", str(video), "--box", box, "--preset", args.preset, "-o", str(out),
                     "--force", "--quiet", "--json-stats"])
        stats = json.loads(r["stdout"].strip().splitlines()[-1])
        got = boxio.read_boxes(out)
        assert len(got) == n, f"{out}: {len(got)} lines for {n} frames"
        rows.append(("file", n, r["rss_kib"], r["wall_s"], stats.get("tracker_fps"), off_target(got, gt)))
        if not args.no_session:
            sess = work / f"synth{n}.session"
            subprocess.run([CONSOLE, "ingest", str(video), "-o", str(sess), "--force", "--quiet"], check=True,
                           stdout=subprocess.DEVNULL)
            r = measure([CONSOLE, "track", str(sess), "--box", box, "--preset", args.preset, "--quiet"])
            rows.append(("session", n, r["rss_kib"], r["wall_s"], n / r["wall_s"], None))

    print(f"# track memory over long videos ({width}x{height}, preset {args.preset}; "
          f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')})")
    print(f"{'mode':<8} {'frames':>7} {'peak RSS MiB':>13} {'wall s':>8} {'fps':>8} {'off':>6}")
    for mode, n, rss, wall, fps, lost in rows:
        fps_s = f"{fps:8.1f}" if isinstance(fps, (int, float)) else f"{'-':>8}"
        print(f"{mode:<8} {n:>7} {rss / 1024:>13.1f} {wall:>8.1f} {fps_s} {'-' if lost is None else lost:>6}")
    print("(fps: tracker fps from --json-stats in file mode; whole command, imports included, in session mode;"
          " off: frames lost or at IoU < 0.5 with the exact box, file mode)")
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
