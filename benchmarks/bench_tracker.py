"""DroTrack per variant and per stage: ms per stage per frame, fps, P@20, AUC, and how well the
confidence predicts failed frames (IoU < 0.5), on the real sequences (frames preloaded).

    .venv/bin/python benchmarks/bench_tracker.py                      # the 12 presets, real data
    .venv/bin/python benchmarks/bench_tracker.py --presets angular,full --synthetic
    .venv/bin/python benchmarks/bench_tracker.py --random-weights     # time the CNN path too

``--random-weights`` saves a randomly initialised VGG16 (up to the layer used) to a temporary
file so the CNN stage's *cost* can be measured on a machine without ImageNet weights; its
similarities are meaningless, so accuracy figures of fcm/full variants are then flagged.
Timings are the tracker's own (diagnostics' per-stage ms, perf_counter around ``update``);
frame decoding is excluded.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.boxio import read_boxes  # noqa: E402
from drotrack_annotate.metrics import boxes_to_array, evaluate, iou  # noqa: E402
from drotrack_annotate.params import DroTrackParams, preset, preset_names  # noqa: E402
from drotrack_annotate.tracker import DroTrack  # noqa: E402
from drotrack_annotate.types import Box, TrackStatus  # noqa: E402

SHARED = REPO.parent / "shared" / "data"
STAGES = ("prepare", "corners", "flow", "camera", "dcf", "correction", "scaling", "refine", "fcm", "cnn", "confidence", "recovery")


def load_real(name: str) -> tuple[list[np.ndarray], list[Box | None]]:
    d = SHARED / name
    files = sorted((d / "img").glob("*.jpg"))
    return [cv2.imread(str(f)) for f in files], read_boxes(d / f"{name}.txt", expected=len(files))


def load_synthetic(n: int) -> tuple[list[np.ndarray], list[Box | None]]:
    from drotrack_annotate.synth import make_sequence

    seq = make_sequence(n, 1280, 720, seed=0)
    return [seq.frame(i) for i in range(n)], list(seq.boxes)


def auroc(conf: np.ndarray, bad: np.ndarray) -> float:
    """P(conf of a failed frame < conf of a good frame); NaN when one class is empty."""
    if bad.all() or not bad.any():
        return float("nan")
    cb, cg = conf[bad], conf[~bad]
    return float((cb[:, None] < cg[None, :]).mean() + 0.5 * (cb[:, None] == cg[None, :]).mean())


def run_one(params: DroTrackParams, frames: list[np.ndarray], gt: list[Box | None], weights: str | None) -> dict:
    first = next(i for i, b in enumerate(gt) if b is not None)
    t = DroTrack(params, weights)
    t.init(frames[first], gt[first])  # type: ignore[arg-type]
    boxes: list[Box | None] = [None] * first + [gt[first]]
    conf = [1.0]
    ms = {k: 0.0 for k in STAGES}
    fcm_runs = 0
    wall = 0.0
    for f in frames[first + 1 :]:
        t0 = time.perf_counter()
        r = t.update(f)
        wall += time.perf_counter() - t0
        boxes.append(r.box if r.status is not TrackStatus.LOST else None)
        conf.append(r.confidence)
        for k in STAGES:
            ms[k] += getattr(r.diagnostics.timing, k)
        fcm_runs += int(r.diagnostics.fcm.ran)
    n = len(frames) - first - 1
    res = evaluate(boxes, gt)
    ious = np.nan_to_num(iou(boxes_to_array(boxes[first:]), boxes_to_array(gt[first:])), nan=0.0)
    valid = np.array([b is not None for b in gt[first:]])
    c = np.array(conf)
    bad = ious < 0.5
    return {
        "fps": n / wall if wall > 0 else float("nan"),
        "ms": {k: v / n for k, v in ms.items()},
        "p20": res.precision_20,
        "auc": res.auc,
        "miou": res.mean_iou,
        "lost": res.lost_frames,
        "conf_auroc": auroc(c[1:][valid[1:]], bad[1:][valid[1:]]),
        "fcm_runs": fcm_runs,
        "cnn": t.cnn_available,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default=",".join(preset_names()))
    ap.add_argument("--sequences", default="Gull2,wakeboard10")
    ap.add_argument("--synthetic", type=int, default=0, metavar="N", help="also a 1280x720 synthetic clip of N frames")
    ap.add_argument("--weights", default=None, help="VGG16 weights file (default: hub cache / $DROTRACK_WEIGHTS)")
    ap.add_argument("--random-weights", action="store_true", help="time the CNN path with random VGG16 weights")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--repeat", type=int, default=1, help="best-of-N timing")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    a = ap.parse_args()

    data: dict[str, tuple[list[np.ndarray], list[Box | None]]] = {}
    for s in [s for s in a.sequences.split(",") if s]:
        if (SHARED / s).is_dir():
            data[s] = load_real(s)
        else:
            print(f"skip {s}: not found under {SHARED}", file=sys.stderr)
    if a.synthetic:
        data["synthetic"] = load_synthetic(a.synthetic)
    weights = a.weights
    tmp = None
    if a.random_weights and weights is None:
        import torch

        from drotrack_annotate.tracker.features import LAYER_END, vgg16_features

        tmp = tempfile.NamedTemporaryFile(suffix=".pth", delete=False)
        torch.manual_seed(0)
        torch.save({f"features.{k}": v for k, v in vgg16_features(LAYER_END["pool4"]).state_dict().items()}, tmp.name)
        weights = tmp.name

    rows = []
    for name in [p for p in a.presets.split(",") if p]:
        params = DroTrackParams.from_dict({"cnn": {"device": a.device}}, base=preset(name))
        for seq, (frames, gt) in data.items():
            best = None
            for _ in range(a.repeat):
                r = run_one(params, frames, gt, weights)
                if best is None or r["fps"] > best["fps"]:
                    best = r
            assert best is not None
            rows.append({"preset": name, "sequence": seq, **best})
            print(".", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)

    head = f"{'preset':<16} {'sequence':<12} {'fps':>7} " + " ".join(f"{k[:6]:>6}" for k in STAGES) + f" {'P@20':>5} {'AUC':>5} {'mIoU':>5} {'lost':>4} {'cAUROC':>6} {'fcm':>4} cnn"
    print("ms per frame per stage (mean over tracked frames), fps = tracked frames / update() time")
    print(head)
    print("-" * len(head))
    for r in rows:
        flag = "yes" if r["cnn"] else "no"
        if r["cnn"] and a.random_weights:
            flag = "rand"
        print(
            f"{r['preset']:<16} {r['sequence']:<12} {r['fps']:>7.0f} "
            + " ".join(f"{r['ms'][k]:>6.3f}" for k in STAGES)
            + f" {r['p20']:>5.3f} {r['auc']:>5.3f} {r['miou']:>5.3f} {r['lost']:>4d} {r['conf_auroc']:>6.3f} {r['fcm_runs']:>4d} {flag}"
        )
    # Per preset, over sequences.
    print()
    print(f"{'preset':<16} {'mean fps':>8} {'P@20':>6} {'AUC':>6} {'cAUROC':>6}")
    for name in dict.fromkeys(r["preset"] for r in rows):
        rs = [r for r in rows if r["preset"] == name]
        print(
            f"{name:<16} {np.mean([r['fps'] for r in rs]):>8.0f} {np.mean([r['p20'] for r in rs]):>6.3f} "
            f"{np.mean([r['auc'] for r in rs]):>6.3f} {np.nanmean([r['conf_auroc'] for r in rs]):>6.3f}"
        )
    if a.random_weights:
        print("(cnn=rand: random VGG16 weights -- timings are real, fcm/full accuracy is not)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    if tmp is not None:
        Path(tmp.name).unlink(missing_ok=True)


if __name__ == "__main__":
    main()
