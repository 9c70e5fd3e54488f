"""Proposal quality on the six real sequences, DroTrack presets beside NanoTrack v2, one run.

Per sequence and pooled: P@20, AUC (OPE from frame 0's box), % of target frames reported lost,
corrections per 100 frames (effort.simulate_corrections: the reviewer corrects the first frame
with IoU < 0.5 or no box while the target is present and the tracker re-tracks from it),
confidence AUROC (1 - confidence vs failure, over frames with a target, and among frames where
a box is shown) and tracker fps (``update`` alone, decode excluded), with ratios to NanoTrack.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_quality.py -t full,angular,nano
    ... -t hybrid,nano-engine,nano                     # the tool's NanoTrack engines beside cv2's
    ... -t full --set full:recovery.enabled=false        # one switch off (ablation)
    ... -t full --seqs Gull2,boat1 --no-effort --dump /tmp/q.json
    ... -t angular,full,nano --no-effort --repeat 3    # speed: the fastest of 3 runs each
    ... -t hybrid,nano --set hybrid:check_every=5 --set hybrid:dcf.enabled=false
                                                       # hybrid: HybridParams fields, else its DroTrack's
    ... -t hybrid,hybrid@cv2,nano-engine,nano-engine@cv2,nano
                                                       # the tool's NanoTrack nets on onnxruntime / cv2.dnn
    ... -t angular,hybrid,nano --stride 3              # every third frame: the UAV123@10fps clips at 3.3 fps,
                                                       # Gull2 at 10; the engines told so (SEQ_FPS / 3)
    ... -t angular --stride 3 --no-fps                 # the same frames, the engine told nothing (as before)

``cpu x`` is the same ratio as ``x nano`` from process CPU time (all threads), which a loaded
machine disturbs less than the wall clock; ``nets%`` the share of frames the hybrid ran
NanoTrack's nets on.

Frames are decoded once into ``$TMPDIR/drotrack-frames/<seq>.npy`` and memory-mapped on later
runs (decode is ~10 s for the six; a cached run starts at once).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.boxio import read_boxes  # noqa: E402
from drotrack_annotate.datasets import strided  # noqa: E402
from drotrack_annotate.effort import simulate_corrections  # noqa: E402
from drotrack_annotate.metrics import boxes_to_array, evaluate, iou  # noqa: E402
from drotrack_annotate.params import DroTrackParams, preset  # noqa: E402
from drotrack_annotate.types import Box  # noqa: E402

SHARED = REPO.parent / "shared" / "data"
SEQS = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")
#: Each shared clip's own frame rate (its SOURCE.txt): five are UAV123@10fps footage (UAV123's
#: frames 1, 4, 7, ...: 301 of boat1's 901), Gull2 is DTB70's, taken as the 30 fps every folder
#: gets. ``--stride K`` tells the engines ``fps / K`` (``--no-fps``: nothing, the engine as
#: calibrated; ``--assume-fps F``: F / K for every clip, e.g. 30 as if all were 30 fps).
SEQ_FPS = {"Gull2": 30.0, "wakeboard10": 10.0, "boat1": 10.0, "truck4_1": 10.0, "car14": 10.0, "wakeboard4": 10.0}


def load(name: str, stride: int = 1) -> tuple[np.ndarray, list[Box | None]]:
    """(N, H, W, 3) uint8 frames (memory-mapped cache) and the ground truth; with ``stride``
    K > 1 frames 0, K, 2K, ... and their gt rows (``datasets.strided``: K = 3 is UAV123_10fps cut from UAV123; our UAV clips are that cut already, so 3.3 fps)."""
    d = SHARED / name
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / f"{name}.txt", expected=len(files))
    cache = Path(tempfile.gettempdir()) / "drotrack-frames" / f"{name}.npy"
    if not cache.exists():
        cache.parent.mkdir(parents=True, exist_ok=True)
        first = cv2.imread(str(files[0]))
        arr = np.lib.format.open_memmap(str(cache) + ".tmp.npy", mode="w+", dtype=np.uint8, shape=(len(files), *first.shape))
        for i, f in enumerate(files):
            arr[i] = cv2.imread(str(f))
        arr.flush()
        del arr
        os.replace(str(cache) + ".tmp.npy", cache)
    return strided(np.load(cache, mmap_mode="r"), gt, stride)


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """Rank AUROC (ties averaged); NaN without both classes."""
    pos, neg = int(positive.sum()), int((~positive).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    order = np.argsort(score, kind="stable")
    sv = score[order]
    r = np.empty(len(score))
    ranks = np.arange(1, len(score) + 1, dtype=float)
    # average ranks over ties
    _, start, counts = np.unique(sv, return_index=True, return_counts=True)
    for st, c in zip(start, counts):
        ranks[st:st + c] = st + (c + 1) / 2
    r[order] = ranks
    return float((r[positive].sum() - pos * (pos + 1) / 2) / (pos * neg))


def parse_sets(items: list[str]) -> dict[str, dict]:
    """``name:group.field=value`` -> {name: nested override dict}."""
    out: dict[str, dict] = {}
    for it in items:
        name, kv = it.split(":", 1)
        key, val = kv.split("=", 1)
        d = out.setdefault(name, {})
        *path, leaf = key.split(".")
        for p in path:
            d = d.setdefault(p, {})
        d[leaf] = json.loads(val)
    return out


class Drot:
    """DroTrack behind init/update with timing, confidence and status kept."""

    def __init__(self, params: DroTrackParams, fps: float | None = None) -> None:
        from drotrack_annotate.tracker import DroTrack

        self.t = DroTrack(params, fps=fps)
        self.last_time = 0.0
        self.last_confidence: float | None = None
        self.last_result = None

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.t.init(np.ascontiguousarray(frame), box)

    def update(self, frame: np.ndarray) -> Box | None:
        f = np.ascontiguousarray(frame)
        t0 = time.perf_counter()
        r = self.t.update(f)
        self.last_time = time.perf_counter() - t0
        self.last_result = r
        self.last_confidence = float(r.confidence)
        return r.box


def _hybrid_with(over: dict, fps: float | None = None):  # type: ignore[no-untyped-def]
    """``hybrid`` with overrides: HybridParams' fields, the rest for its DroTrack."""
    from drotrack_annotate.peers import DroTrackAdapter, find_nano_dir
    from drotrack_annotate.tracker.engines import engine_params
    from drotrack_annotate.tracker.hybrid import HybridEngine, HybridParams

    names = {f.name for f in dataclasses.fields(HybridParams)}
    hp = HybridParams(**{k: v for k, v in over.items() if k in names})
    dp = DroTrackParams.from_dict({k: v for k, v in over.items() if k not in names}, engine_params("hybrid"))
    a = DroTrackAdapter("hybrid", nano_dir=find_nano_dir())
    a._t = HybridEngine(dp, nano_dir=find_nano_dir(), hybrid=hp, fps=fps)
    return a


def make(name: str, sets: dict[str, dict], fps: float | None = None):  # type: ignore[no-untyped-def]
    if "@" in name:
        # NAME@RUNTIME: one of the tool's NanoTrack engines on that runtime of its nets
        # (tracker/nanort.py: cv2 | onnxruntime), e.g. hybrid@cv2 beside hybrid, same run.
        from drotrack_annotate.tracker.nanort import RUNTIME_ENV

        base, rt = name.split("@", 1)
        old = os.environ.get(RUNTIME_ENV)
        os.environ[RUNTIME_ENV] = rt  # read once, when the engine loads its nets
        try:
            return make(base, {base: sets[name]} if name in sets else sets, fps)
        finally:
            if old is None:
                os.environ.pop(RUNTIME_ENV)
            else:
                os.environ[RUNTIME_ENV] = old
    if name == "nano":
        from drotrack_annotate.peers import make_nano

        return make_nano()
    if name.split("+")[0] == "hybrid" and name in sets:
        return _hybrid_with(sets[name], fps)
    if name in ("hybrid", "nano-engine"):
        # The tool's engines (tracker/engines.py); nano-engine: the `nano` preset (its own
        # confidence), beside `nano`, the cv2.TrackerNano peer every fps ratio is against.
        from drotrack_annotate.peers import DroTrackAdapter, find_nano_dir

        return DroTrackAdapter(name.split("-")[0], nano_dir=find_nano_dir(), fps=fps)
    base = name.split("+")[0]
    p = preset(base)
    if name in sets:
        p = DroTrackParams.from_dict(sets[name], p)
    return Drot(p, fps)


def run_ope(trk, frames: np.ndarray, gt: list[Box | None]) -> dict:  # type: ignore[no-untyped-def]
    n = len(frames)
    preds: list[Box | None] = [gt[0]]
    conf = [np.nan]
    times: list[float] = []
    cpu = 0.0
    trk.init(np.ascontiguousarray(frames[0]), gt[0])
    for i in range(1, n):
        f = np.ascontiguousarray(frames[i])
        c0 = time.process_time()
        b = trk.update(f)
        cpu += time.process_time() - c0
        times.append(trk.last_time)
        preds.append(b)
        c = trk.last_confidence
        conf.append(np.nan if c is None else c)
    eng = getattr(trk, "_t", None)
    nets = len(eng.consulted_frames) if hasattr(eng, "consulted_frames") else -1
    return {"preds": preds, "conf": np.array(conf, float), "times": times, "cpu": cpu, "nets": nets}


def seq_metrics(r: dict, gt: list[Box | None]) -> dict:
    ope = evaluate(r["preds"], gt)
    g = boxes_to_array(gt)
    p = boxes_to_array(r["preds"])
    present = ~np.isnan(g).any(axis=1)
    shown = ~np.isnan(p).any(axis=1)
    ov = np.nan_to_num(iou(p, g))
    idx = np.arange(len(gt)) >= 1
    m = present & idx
    fail = (ov < 0.5) | ~shown
    c = r["conf"]
    out = {
        "p20": ope.precision_20,
        "auc": ope.auc,
        "lost": float((m & ~shown).sum() / max(m.sum(), 1)),
        "target": int(m.sum()),
        "lost_n": int((m & ~shown).sum()),
        "fail": fail & m,
        "conf": c,
        "m": m,
        "shown": shown,
        "ov": ov,
    }
    if np.isfinite(c[m]).all() and m.any():
        out["auroc"] = auroc(1 - c[m], fail[m])
        ms = m & shown
        out["auroc_shown"] = auroc(1 - c[ms], fail[ms])
    else:
        out["auroc"] = out["auroc_shown"] = float("nan")
    return out


def effort(trk, frames: np.ndarray, gt: list[Box | None]) -> int:  # type: ignore[no-untyped-def]
    it = ((i, np.ascontiguousarray(frames[i])) for i in range(len(frames)))
    return simulate_corrections("x", trk.init, trk.update, it, gt).corrections


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-t", "--trackers", default="full,nano")
    ap.add_argument("--seqs", default=",".join(SEQS))
    ap.add_argument("--set", action="append", default=[], help="name:group.field=json (name may be base+tag)")
    ap.add_argument("--no-effort", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="OPE runs per tracker and sequence; fps from the fastest")
    ap.add_argument("--dump", help="write per-frame results (json) here")
    ap.add_argument("--stride", type=int, default=1,
                    help="evaluate frames 0, K, 2K, ... with their gt rows (the engines told each clip's SEQ_FPS / K)")
    ap.add_argument("--no-fps", action="store_true", help="tell the engines no frame rate (the engine as calibrated: the before figure)")
    ap.add_argument("--assume-fps", type=float, help="every clip's own frame rate taken as this (default: each clip's, SEQ_FPS)")
    a = ap.parse_args()
    if a.stride < 1:
        sys.exit(f"Error: --stride must be a positive integer, got {a.stride}")
    if a.assume_fps is not None and not a.assume_fps > 0:
        sys.exit(f"Error: --assume-fps must be a positive number, got {a.assume_fps}")
    names = a.trackers.split(",")
    seqs = a.seqs.split(",")
    sets = parse_sets(a.set)
    res: dict[str, dict[str, dict]] = {n: {} for n in names}
    for s in seqs:
        frames, gt = load(s, a.stride)
        fps = None if a.no_fps else (a.assume_fps or SEQ_FPS.get(s, 30.0)) / a.stride
        for n in names:
            trk = make(n, sets, fps)
            r = run_ope(trk, frames, gt)
            for _ in range(a.repeat - 1):
                # Speed on a shared machine: the fastest of several runs is the least disturbed.
                again = run_ope(make(n, sets, fps), frames, gt)
                if sum(again["times"]) < sum(r["times"]):
                    r["times"] = again["times"]
                r["cpu"] = min(r["cpu"], again["cpu"])
            met = seq_metrics(r, gt)
            met["fps"] = len(r["times"]) / max(sum(r["times"]), 1e-9)
            met["time"] = sum(r["times"])
            met["cpu"] = r["cpu"]
            met["nets"] = r["nets"]
            met["updates"] = len(r["times"])
            met["frames"] = len(gt)
            met["corr"] = effort(make(n, sets, fps), frames, gt) if not a.no_effort else -1
            met["preds"] = [None if b is None else list(b.as_tuple()) for b in r["preds"]]
            res[n][s] = met
        del frames

    hdr = f"{'seq':12s} {'tracker':22s} {'P@20':>6s} {'AUC':>6s} {'lost%':>6s} {'c/100':>6s} {'AUROC':>6s} {'AUR-sh':>6s} {'fps':>7s} {'x nano':>6s} {'cpu x':>6s} {'nets%':>5s}"
    print(hdr)
    for s in seqs + ["POOLED"]:
        for n in names:
            if s == "POOLED":
                rs = [res[n][q] for q in seqs]
                fail = np.concatenate([r["fail"] for r in rs])
                m = np.concatenate([r["m"] for r in rs])
                shown = np.concatenate([r["shown"] for r in rs])
                c = np.concatenate([r["conf"] for r in rs])
                frames_n = sum(r["frames"] for r in rs)
                # pooled over frames: weights every frame equally
                p20 = sum(r["p20"] * r["frames"] for r in rs) / frames_n
                auc_ = sum(r["auc"] * r["frames"] for r in rs) / frames_n
                lost = sum(r["lost_n"] for r in rs) / max(sum(r["target"] for r in rs), 1)
                corr = 100 * sum(r["corr"] for r in rs) / frames_n
                fps = sum(r["updates"] for r in rs) / sum(r["time"] for r in rs)
                cpu = sum(r["cpu"] for r in rs) / sum(r["updates"] for r in rs)
                nets = sum(r["nets"] for r in rs) / sum(r["updates"] for r in rs) if all(r["nets"] >= 0 for r in rs) else -1.0
                if np.isfinite(c[m]).all():
                    au = auroc(1 - c[m], fail[m])
                    ms = m & shown
                    aus = auroc(1 - c[ms], fail[ms])
                else:
                    au = aus = float("nan")
            else:
                r = res[n][s]
                p20, auc_, lost, fps, au, aus = r["p20"], r["auc"], r["lost"], r["fps"], r["auroc"], r["auroc_shown"]
                corr = 100 * r["corr"] / r["frames"]
                cpu = r["cpu"] / r["updates"]
                nets = r["nets"] / r["updates"] if r["nets"] >= 0 else -1.0
            nano_fps = nano_cpu = None
            if "nano" in res and s in res["nano"]:
                nano_fps = res["nano"][s]["fps"]
                nano_cpu = res["nano"][s]["cpu"] / res["nano"][s]["updates"]
            elif "nano" in res and s == "POOLED":
                rs = [res["nano"][q] for q in seqs]
                nano_fps = sum(r["updates"] for r in rs) / sum(r["time"] for r in rs)
                nano_cpu = sum(r["cpu"] for r in rs) / sum(r["updates"] for r in rs)
            ratio = f"{fps / nano_fps:6.2f}" if nano_fps else "     -"
            cratio = f"{nano_cpu / cpu:6.2f}" if nano_cpu and cpu > 0 else "     -"
            ns = f"{100 * nets:5.1f}" if nets >= 0 else "    -"
            cs = f"{corr:6.2f}" if corr >= 0 else "     -"
            print(f"{s:12s} {n:22s} {p20:6.3f} {auc_:6.3f} {100 * lost:6.1f} {cs} {au:6.3f} {aus:6.3f} {fps:7.1f} {ratio} {cratio} {ns}")
        print()
    if a.dump:
        out = {n: {s: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()} for s, d in res[n].items()} for n in names}
        Path(a.dump).write_text(json.dumps(out))


if __name__ == "__main__":
    main()
