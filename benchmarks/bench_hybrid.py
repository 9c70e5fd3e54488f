"""The hybrid beside its two parts, frame by frame: where its box fails and a part was right.

Per sequence, one forward run (OPE) from frame 0's ground-truth box of

* ``hybrid`` (with ``--set`` overrides: HybridParams' fields, else its DroTrack's),
* its DroTrack alone (``engines.engine_params("hybrid")``, the same overrides for DroTrack),
* ``cv2.TrackerNano`` (NanoTrack v2 alone),

and the frames where the hybrid's box fails (IoU < 0.5 with the ground truth) while DroTrack
alone or NanoTrack alone was right there, grouped by the hybrid's decision on that frame
(``diagnostics.hybrid.decision``; "between checks" where NanoTrack was not consulted). Then
the simulated reviewer's corrections (``effort.simulate_corrections``), each with what the
hybrid decided on the failing frame and the IoU of DroTrack's and NanoTrack's own boxes there,
and the queue's AUROC after one forward run in process (``bench.queue_quality_of_first_run``'s
arithmetic: what ``bench_queue.py --preset hybrid`` measures through the CLI).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_hybrid.py                      # the six
    ... --seqs wakeboard10,truck4_1 --set hybrid:follow_up=3 -v                      # frames listed
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_quality import SEQS, SHARED, load, parse_sets  # noqa: E402
from drotrack_annotate.effort import first_run, simulate_corrections  # noqa: E402
from drotrack_annotate.errors import InputError  # noqa: E402
from drotrack_annotate.metrics import evaluate  # noqa: E402
from drotrack_annotate.params import DroTrackParams  # noqa: E402
from drotrack_annotate.review_queue import box_iou, frame_scores, queue_quality, rank, score_frames  # noqa: E402
from drotrack_annotate.types import Box  # noqa: E402


def make_hybrid(over: dict):  # type: ignore[no-untyped-def]
    from drotrack_annotate.peers import find_nano_dir
    from drotrack_annotate.tracker.engines import engine_params
    from drotrack_annotate.tracker.hybrid import HybridEngine, HybridParams

    names = {f.name for f in dataclasses.fields(HybridParams)}
    hp = HybridParams(**{k: v for k, v in over.items() if k in names})
    dp = DroTrackParams.from_dict({k: v for k, v in over.items() if k not in names}, engine_params("hybrid"))
    return HybridEngine(dp, nano_dir=find_nano_dir(), hybrid=hp)


def make_drotrack(over: dict):  # type: ignore[no-untyped-def]
    from drotrack_annotate.tracker import DroTrack
    from drotrack_annotate.tracker.engines import engine_params
    from drotrack_annotate.tracker.hybrid import HybridParams

    names = {f.name for f in dataclasses.fields(HybridParams)}
    return DroTrack(DroTrackParams.from_dict({k: v for k, v in over.items() if k not in names}, engine_params("hybrid")))


def _iou(a: Box | None, b: Box | None) -> float:
    return box_iou(a, b) if a is not None and b is not None else 0.0


def ope(trk, frames: np.ndarray, gt: list[Box | None], engine: bool) -> tuple[list[Box | None], list]:  # type: ignore[no-untyped-def]
    """Boxes (and FrameResults for an engine) of one forward run from frame 0."""
    trk.init(np.ascontiguousarray(frames[0]), gt[0])
    boxes: list[Box | None] = [gt[0]]
    results: list = [None]
    for i in range(1, len(frames)):
        r = trk.update(np.ascontiguousarray(frames[i]))
        boxes.append(r.box if engine else r)
        results.append(r if engine else None)
    return boxes, results


def decision_of(res) -> str:  # type: ignore[no-untyped-def]
    h = getattr(res.diagnostics, "hybrid", None)
    if h is None or not h.consulted:
        return "between checks"
    return h.decision or "?"


def side_by_side(seq: str, frames: np.ndarray, gt: list[Box | None], over: dict, verbose: bool) -> dict:
    from drotrack_annotate.peers import make_nano

    hb, hr = ope(make_hybrid(over), frames, gt, True)
    db, _ = ope(make_drotrack(over), frames, gt, True)
    nb, _ = ope(make_nano(), frames, gt, False)
    fails = Counter()
    rows = []
    n_fail = 0
    for f in range(1, len(gt)):
        if gt[f] is None:
            continue
        ih, idt, ino = _iou(hb[f], gt[f]), _iou(db[f], gt[f]), _iou(nb[f], gt[f])
        if ih >= 0.5:
            continue
        n_fail += 1
        who = "both right" if idt >= 0.5 and ino >= 0.5 else "drotrack right" if idt >= 0.5 else "nano right" if ino >= 0.5 else "neither"
        dec = decision_of(hr[f])
        fails[(who, dec)] += 1
        if verbose and who != "neither":
            h = hr[f].diagnostics.hybrid
            rows.append(f"  {f:4d} hyb {ih:.2f} dt {idt:.2f} nano {ino:.2f} | {dec} ({h.why}) score {h.nano_score:.2f} iou {h.iou:.2f} conf {hr[f].confidence:.2f}")
    hit = lambda bs: float(np.mean([_iou(bs[f], gt[f]) >= 0.5 for f in range(1, len(gt)) if gt[f] is not None]))  # noqa: E731
    return {"success": (hit(hb), hit(db), hit(nb)), "fails": n_fail, "why": fails, "rows": rows}


def corrections(seq: str, frames: np.ndarray, gt: list[Box | None], over: dict) -> tuple[int, list[str]]:
    """The simulated reviewer's corrections, and a line per correction: the failing frame's
    output IoU, DroTrack's and NanoTrack's own boxes' IoU (where consulted), the decision."""
    eng = make_hybrid(over)
    last: dict = {}

    def update(fr):  # type: ignore[no-untyped-def]
        r = eng.update(fr)
        last["r"] = r
        return r.box

    log: list[str] = []

    def init(fr, box):  # type: ignore[no-untyped-def]
        r = last.get("r")
        if r is not None and last.get("f") is not None:
            f = last["f"]
            h = r.diagnostics.hybrid
            dtb = Box(*h.drotrack_box) if h.drotrack_box else None
            nbx = Box(*h.nano_box) if h.nano_box else None
            log.append(f"  corr {f:4d} out {_iou(r.box, gt[f]):.2f} dt {_iou(dtb, gt[f]) if h.consulted else float('nan'):.2f} "
                       f"nano {_iou(nbx, gt[f]) if h.consulted else float('nan'):.2f} | {decision_of(r)} ({h.why}) src {h.source} conf {r.confidence:.2f}")
        eng.init(fr, box)

    def frames_it():  # type: ignore[no-untyped-def]
        for i in range(len(frames)):
            last["f"] = i
            yield i, np.ascontiguousarray(frames[i])

    n = simulate_corrections("hybrid", init, update, frames_it(), gt).corrections
    return n, log


def queue_auroc(frames: np.ndarray, gt: list[Box | None], over: dict) -> tuple[float, float, list[float], list[Box | None]]:
    """The queue's AUROC (overall, where shown) after one forward run, its frame scores and boxes."""
    h, w = frames.shape[1:3]
    labels, extras = first_run(lambda: make_hybrid(over), lambda i: np.ascontiguousarray(frames[i]), gt, w, h)
    scores = frame_scores(rank(score_frames(labels, extras), None), len(gt))
    q = queue_quality(scores, [lab.box for lab in labels], gt)
    return q.auroc, q.silent_auroc, scores, [lab.box for lab in labels]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seqs", default=",".join(SEQS))
    ap.add_argument("--set", action="append", default=[], help="hybrid:FIELD=json (HybridParams' field, else its DroTrack's)")
    ap.add_argument("--no-side", action="store_true", help="skip the side-by-side runs")
    ap.add_argument("--no-effort", action="store_true")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args()
    try:
        over = parse_sets(a.set).get("hybrid", {})
        make_hybrid(over)
    except (InputError, ValueError, TypeError) as e:
        sys.exit(f"Error: {e}")
    seqs = a.seqs.split(",")
    missing = [s for s in seqs if not (SHARED / s / "img").is_dir()]
    if missing:
        sys.exit(f"Error: no sequence {', '.join(missing)} under {SHARED}")
    pooled = ([0.0], [None], [None])
    total_c = total_n = 0
    auc_w: list[tuple[float, float, int]] = []
    for s in seqs:
        frames, gt = load(s)
        if not a.no_side:
            r = side_by_side(s, frames, gt, over, a.verbose)
            sh, sd, sn = r["success"]
            print(f"{s}: success (IoU >= 0.5) hybrid {sh:.3f} drotrack {sd:.3f} nano {sn:.3f}; hybrid fails on {r['fails']} frames")
            for (who, dec), k in sorted(r["why"].items(), key=lambda kv: -kv[1]):
                print(f"  {k:4d}  {who:15s} {dec}")
            for row in r["rows"]:
                print(row)
        au, aus, scores, boxes = queue_auroc(frames, gt, over)
        for acc, v in zip(pooled, (scores, boxes, gt)):
            acc.extend(v[1:])
        ev = evaluate(boxes, gt)  # the queue's forward run from frame 0 is an OPE run
        auc_w.append((ev.precision_20, ev.auc, len(gt)))
        line = f"{s}: P@20 {ev.precision_20:.3f} AUC {ev.auc:.3f}; queue AUROC {au:.3f} (shown {aus:.3f})"
        if not a.no_effort:
            c, log = corrections(s, frames, gt, over)
            total_c, total_n = total_c + c, total_n + len(gt)
            line += f"; corrections {c} ({100 * c / len(gt):.2f} /100)"
        print(line, flush=True)
        if not a.no_effort and a.verbose:
            print("\n".join(log))
        del frames
    q = queue_quality(*pooled)
    nf = sum(n for _, _, n in auc_w)
    print(f"POOLED: P@20 {sum(p * n for p, _, n in auc_w) / nf:.3f} AUC {sum(a * n for _, a, n in auc_w) / nf:.3f}; queue AUROC {q.auroc:.3f} (shown {q.silent_auroc:.3f}, {q.failures} failure frames)"
          + (f"; corrections {total_c} ({100 * total_c / max(total_n, 1):.2f} /100)" if not a.no_effort else ""))


if __name__ == "__main__":
    main()
