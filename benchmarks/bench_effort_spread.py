"""How far the simulated reviewer's corrections move under changes that should not matter.

``effort.simulate_corrections`` counts a correction at the first frame with IoU < 0.5 after
each re-initialisation, so one frame's IoU crossing 0.5 by 0.01 moves every later frame's
start: the count of one run is one sample of a chaotic process. This script re-runs it with
Lucas-Kanade's convergence criteria nudged (``flow.epsilon`` 0.01 -> 0.009 / 0.011,
``flow.iterations`` 30 -> 29 / 31: sub-pixel differences in where each point stops) and
prints, per sequence, the corrections of each run, their mean and range, and the pooled
corrections per 100 frames (mean and worst). A candidate change earns its place when it lowers
the mean by more than that spread, not when it lowers one run's count.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_effort_spread.py -t angular
    ... -t angular,angular+x --set angular+x:extent.every=1    # a candidate beside the default
    ... -t angular --seqs wakeboard4,Gull2
    ... -t angular --stride 3                                   # every third frame (3.3 fps; Gull2 10), engines told so
    ... -t angular --stride 3 --no-fps                          # the same, the engines told nothing

The same tracker names and ``--set`` syntax as ``bench_quality.py`` (DroTrack presets and
``hybrid``, whose DroTrack gets the jitters: the jitters are DroTrack's LK parameters).

    ... -t hybrid,hybrid+x --set hybrid+x:follow_up=3      # a hybrid candidate beside hybrid
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_quality import SEQ_FPS, SEQS, SHARED, effort, load, make, parse_sets  # noqa: E402
from drotrack_annotate.errors import InputError  # noqa: E402

# Neutral perturbations: LK's stopping rule, not any stage's decision.
JITTERS: tuple[tuple[str, dict], ...] = (
    ("as is", {}),
    ("eps .009", {"flow": {"epsilon": 0.009}}),
    ("eps .011", {"flow": {"epsilon": 0.011}}),
    ("iter 29", {"flow": {"iterations": 29}}),
    ("iter 31", {"flow": {"iterations": 31}}),
)


def merged(base: dict, extra: dict) -> dict:
    """``base`` with ``extra``'s nested keys laid over it (neither is modified)."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        out[k] = merged(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-t", "--trackers", default="angular")
    ap.add_argument("--seqs", default=",".join(SEQS))
    ap.add_argument("--set", action="append", default=[], help="name:group.field=json (name may be base+tag)")
    ap.add_argument("--stride", type=int, default=1, help="frames 0, K, 2K, ... with their gt rows (the engines told each clip's rate / K)")
    ap.add_argument("--no-fps", action="store_true", help="tell the engines no frame rate (as bench_quality.py)")
    a = ap.parse_args()
    if a.stride < 1:
        sys.exit(f"Error: --stride must be a positive integer, got {a.stride}")
    names = a.trackers.split(",")
    seqs = a.seqs.split(",")
    sets = parse_sets(a.set)
    # hybrid's jitters go to its DroTrack (bench_quality's --set: what is not a HybridParams
    # field is its DroTrack's); NanoTrack alone has no LK to jitter.
    if any(n.split("+")[0] in ("nano", "nano-engine") for n in names):
        sys.exit("Error: the jitters are DroTrack's LK parameters; give DroTrack presets or hybrid")
    # Bad names fail here, in one line, before any frame is decoded.
    for n in names:
        try:
            make(n, {n: sets.get(n, {})})
        except (InputError, ValueError, TypeError) as e:
            sys.exit(f"Error: {n}: {e}")
    missing = [s for s in seqs if not (SHARED / s / "img").is_dir()]
    if missing:
        sys.exit(f"Error: no sequence {', '.join(missing)} under {SHARED}")
    counts = {n: np.zeros((len(seqs), len(JITTERS)), int) for n in names}
    frames_n = []
    for i, s in enumerate(seqs):
        frames, gt = load(s, a.stride)
        frames_n.append(len(gt))
        fps = None if a.no_fps else SEQ_FPS.get(s, 30.0) / a.stride
        for n in names:
            for j, (_, jit) in enumerate(JITTERS):
                counts[n][i, j] = effort(make(n, {n: merged(sets.get(n, {}), jit)}, fps), frames, gt)
        del frames
    total = sum(frames_n)
    print(f"{'seq':12s} {'tracker':22s} " + " ".join(f"{lab:>8s}" for lab, _ in JITTERS) + f" {'mean':>6s} {'range':>5s}")
    for i, s in enumerate(seqs):
        for n in names:
            c = counts[n][i]
            print(f"{s:12s} {n:22s} " + " ".join(f"{v:8d}" for v in c) + f" {c.mean():6.1f} {c.max() - c.min():5d}")
    for n in names:
        t = counts[n].sum(0)
        print(f"{'TOTAL':12s} {n:22s} " + " ".join(f"{v:8d}" for v in t) + f" {t.mean():6.1f} {t.max() - t.min():5d}")
    print()
    for n in names:
        t = 100 * counts[n].sum(0) / total
        print(f"{n}: corrections /100 over {total} frames: mean {t.mean():.2f}, as is {t[0]:.2f}, worst {t.max():.2f}, best {t.min():.2f}")


if __name__ == "__main__":
    main()
