"""Proposal quality under stress: the six real sequences blurred, zoomed and shaken.

The held-out clips the default is judged on (UAV123@10fps, DTB70, UAVDT) have heavy motion
blur from the first frames, zooms of many times and strong camera motion; our six do not.
This builds stressed versions of the six with ``drotrack_annotate.stress`` (fixed seeds, the
ground truth moved by the same map as the pixels) and scores the engines on them exactly as
``bench_quality.py`` does (its ``make``, ``run_ope``, ``seq_metrics``, ``effort``): OPE P@20 /
AUC from frame 0's box, % of target frames reported lost, the first frame reported lost,
corrections per 100 frames (``effort.simulate_corrections``), with ratios to NanoTrack.

Variants: ``blur`` (a line kernel 15-25 px at 1280 wide on an opening stretch from frame 0
and on later stretches), ``zoomin`` / ``zoomout`` (a crop about a moving point, its scale
changing 6x over the clip), ``shake`` (smooth translation up to ~30 px a frame, +-2 degrees),
``plain`` (the clip as it is).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_stress.py                       # angular,hybrid,nano; all four
    ... -t angular --variants blur,zoomin --seqs Gull2,car14 --no-effort
    ... -t angular,angular+x --set angular+x:recovery.n_scales=5 --dump /tmp/s.json
    ... --save-frames /tmp/stress                                                  # write the stressed clips (jpg + gt) to look at

Stressed frames are cached in ``$TMPDIR/drotrack-stress/<variant>-<seed>/<seq>.npy``
(memory-mapped on later runs).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_quality import SEQS, SHARED, effort, load, make, parse_sets, run_ope, seq_metrics  # noqa: E402
from drotrack_annotate.errors import InputError  # noqa: E402
from drotrack_annotate.stress import VARIANTS, stress  # noqa: E402
from drotrack_annotate.types import Box  # noqa: E402

#: Bumped when a plan changes, so a stale cache is never read.
CACHE_VERSION = 1


def stressed(variant: str, seq: str, seed: int) -> tuple[np.ndarray, list[Box | None]]:
    """(N, H, W, 3) uint8 frames of ``seq`` under ``variant`` (cached) and its ground truth."""
    frames, gt = load(seq)
    fn, sgt = stress(variant, frames, gt, seed)
    if variant == "plain":
        return frames, sgt
    cache = Path(tempfile.gettempdir()) / "drotrack-stress" / f"{variant}-{seed}-v{CACHE_VERSION}" / f"{seq}.npy"
    if not cache.exists():
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = str(cache) + f".{os.getpid()}.tmp.npy"
        arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=frames.shape)
        for i in range(len(frames)):
            arr[i] = fn(i)
        arr.flush()
        del arr
        os.replace(tmp, cache)
    return np.load(cache, mmap_mode="r"), sgt


def first_lost(preds: list[Box | None], gt: list[Box | None]) -> int:
    """The first frame with the target where no box was reported (-1: never)."""
    for i, (p, g) in enumerate(zip(preds, gt)):
        if i and g is not None and p is None:
            return i
    return -1


def save_frames(out: Path, variant: str, seq: str, frames: np.ndarray, gt: list[Box | None]) -> None:
    """The stressed clip as jpgs with the ground truth drawn, and the gt as a UAV123 file."""
    d = out / variant / seq
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(len(frames)):
        f = np.ascontiguousarray(frames[i]).copy()
        g = gt[i]
        if g is not None:
            cv2.rectangle(f, (int(g.x), int(g.y)), (int(g.x + g.w), int(g.y + g.h)), (0, 255, 0), 1)
        cv2.imwrite(str(d / f"{i + 1:06d}.jpg"), f)
        rows.append("NaN,NaN,NaN,NaN" if g is None else f"{g.x + 1:.2f},{g.y + 1:.2f},{g.w:.2f},{g.h:.2f}")
    (d / f"{seq}.txt").write_text("\n".join(rows) + "\n")


def pooled(rs: list[dict]) -> dict:
    """Frame-weighted P@20 / AUC, lost share and corrections per 100 over ``rs``."""
    n = sum(r["frames"] for r in rs)
    return {
        "p20": sum(r["p20"] * r["frames"] for r in rs) / n,
        "auc": sum(r["auc"] * r["frames"] for r in rs) / n,
        "lost": sum(r["lost_n"] for r in rs) / max(sum(r["target"] for r in rs), 1),
        "c100": 100 * sum(r["corr"] for r in rs) / n if all(r["corr"] >= 0 for r in rs) else -1.0,
    }


def _ratio(a: float, b: float) -> str:
    return f"{a / b:6.2f}" if b > 0 and a >= 0 else "     -"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-t", "--trackers", default="angular,hybrid,nano")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"of plain,{','.join(VARIANTS)}")
    ap.add_argument("--seqs", default=",".join(SEQS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="name:group.field=json (name may be base+tag)")
    ap.add_argument("--no-effort", action="store_true")
    ap.add_argument("--dump", help="write per-sequence figures and boxes (json) here")
    ap.add_argument("--peers", help="a --dump of an earlier run: its trackers not run now are shown beside (nano, hybrid run once)")
    ap.add_argument("--save-frames", help="also write each stressed clip (jpg, gt drawn) under this folder")
    a = ap.parse_args()
    names = a.trackers.split(",")
    variants = a.variants.split(",")
    seqs = a.seqs.split(",")
    bad = [v for v in variants if v not in ("plain", *VARIANTS)]
    if bad:
        sys.exit(f"Error: unknown variant {', '.join(bad)} (one of plain, {', '.join(VARIANTS)})")
    missing = [s for s in seqs if not (SHARED / s / "img").is_dir()]
    if missing:
        sys.exit(f"Error: no sequence {', '.join(missing)} under {SHARED}")
    try:
        sets = parse_sets(a.set)
        for n in names:
            make(n, sets)
    except (InputError, ValueError, TypeError, KeyError) as e:
        sys.exit(f"Error: {e}")
    peers: dict = {}
    if a.peers:
        try:
            peers = json.loads(Path(a.peers).read_text())
        except (OSError, ValueError) as e:
            sys.exit(f"Error: --peers {a.peers}: {e}")
    shown = names + [n for v in variants for n in peers.get(v, {}) if n not in names]
    shown = list(dict.fromkeys(shown))
    res: dict[str, dict[str, dict[str, dict]]] = {}
    for v in variants:
        res[v] = {n: {} for n in names}
        for n, per in peers.get(v, {}).items():
            if n not in names and all(q in per for q in seqs):
                res[v][n] = per
        for s in seqs:
            frames, gt = stressed(v, s, a.seed)
            if a.save_frames:
                save_frames(Path(a.save_frames), v, s, frames, gt)
            for n in names:
                r = run_ope(make(n, sets), frames, gt)
                met = seq_metrics(r, gt)
                res[v][n][s] = {
                    "p20": met["p20"], "auc": met["auc"], "lost": met["lost"], "lost_n": met["lost_n"],
                    "target": met["target"], "frames": len(gt), "first_lost": first_lost(r["preds"], gt),
                    "corr": effort(make(n, sets), frames, gt) if not a.no_effort else -1,
                    "preds": [None if b is None else list(b.as_tuple()) for b in r["preds"]],
                }
            del frames
        print_variant(v, res[v], [n for n in shown if n in res[v]], seqs)
        if a.dump:
            # After every variant: a long run cut short keeps what it measured.
            Path(a.dump).write_text(json.dumps(res))
    print("== all variants pooled (P@20 / AUC / c/100) ==")
    print(f"{'tracker':22s} " + " ".join(f"{v:>20s}" for v in variants))
    for n in shown:
        cells = []
        for v in variants:
            if n not in res[v]:
                cells.append("-")
                continue
            p = pooled([res[v][n][q] for q in seqs])
            cells.append(f"{p['p20']:.3f}/{p['auc']:.3f}/{p['c100']:5.2f}")
        print(f"{n:22s} " + " ".join(f"{c:>20s}" for c in cells))


def print_variant(v: str, res: dict[str, dict[str, dict]], names: list[str], seqs: list[str]) -> None:
    """One variant's table: per sequence and pooled, each tracker, ratios to NanoTrack."""
    ref = "nano" if "nano" in res else None
    print(f"== {v} ==")
    print(f"{'seq':12s} {'tracker':22s} {'P@20':>6s} {'AUC':>6s} {'lost%':>6s} {'1stlost':>7s} {'c/100':>6s} {'AUC x':>6s} {'c/100 x':>7s}")
    for s in seqs + ["POOLED"]:
        for n in names:
            if s == "POOLED":
                p = pooled([res[n][q] for q in seqs])
                fl = "      -"
                ref_p = pooled([res[ref][q] for q in seqs]) if ref else None
            else:
                r = res[n][s]
                p = {"p20": r["p20"], "auc": r["auc"], "lost": r["lost"],
                     "c100": 100 * r["corr"] / r["frames"] if r["corr"] >= 0 else -1.0}
                fl = f"{r['first_lost']:7d}"
                ref_p = None
                if ref:
                    rr = res[ref][s]
                    ref_p = {"auc": rr["auc"], "c100": 100 * rr["corr"] / rr["frames"] if rr["corr"] >= 0 else -1.0}
            cs = f"{p['c100']:6.2f}" if p["c100"] >= 0 else "     -"
            ra = _ratio(p["auc"], ref_p["auc"]) if ref_p else "     -"
            rc = _ratio(p["c100"], ref_p["c100"]) if ref_p else "     -"
            print(f"{s:12s} {n:22s} {p['p20']:6.3f} {p['auc']:6.3f} {100 * p['lost']:6.1f} {fl} {cs} {ra} {rc:>7s}")
        print()
    sys.stdout.flush()


if __name__ == "__main__":
    main()
