"""NanoTrack v2's nets per call on cv2.dnn and on ONNX Runtime, side by side, on real crops.

For each of the six sequences, crops at the ground-truth boxes of every k-th frame (the 127 px
exemplar, the 255 px search crop, the 191 px crop of a 12x12 check) go through each runtime in
turn: the backbone on each size, the head (16x16 and 12x12 maps), and a whole NanoTrack step
(backbone on 255 + head). The runtimes are interleaved call by call and each figure is the
minimum over batches of the mean per call (a loaded 2-core machine: the minimum is the run the
load touched least); ratios are to the tool's cv2.dnn setting of today (readNet, defaults).
Outputs are compared too (max abs difference against cv2.dnn's).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_nanort.py [--batches 15] [--every 25]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate.boxio import read_boxes  # noqa: E402
from drotrack_annotate.peers import find_nano_dir  # noqa: E402
from drotrack_annotate.tracker.nano import NANO_FILES, _quiet_opencv, find_models  # noqa: E402
from drotrack_annotate.tracker.nanosearch import (  # noqa: E402
    EXEMPLAR, INSTANCE, _blob, _crop, exemplar_side, head_for, instance_side)

SHARED = REPO.parent / "shared" / "data"
SEQS = ("Gull2", "wakeboard10", "boat1", "truck4_1", "car14", "wakeboard4")


def crops(every: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(exemplar, search 255, search 191) blobs at the gt box of every ``every``-th frame."""
    out = []
    for name in SEQS:
        d = SHARED / name
        files = sorted((d / "img").glob("*.jpg"))
        gt = read_boxes(d / f"{name}.txt", expected=len(files))
        for i in range(0, len(files), every):
            b = gt[i]
            if b is None or b.w < 1 or b.h < 1:
                continue
            f = cv2.imread(str(files[i]))
            side = exemplar_side(b.w, b.h, 0.5)
            z = _blob(_crop(f, b.cx, b.cy, int(side), EXEMPLAR))
            x = _blob(_crop(f, b.cx, b.cy, int(side * INSTANCE / EXEMPLAR), INSTANCE))
            x12 = _blob(_crop(f, b.cx, b.cy, int(side * instance_side(12) / EXEMPLAR), instance_side(12)))
            out.append((z, x, x12))
    return out


class Runner:
    """One runtime setting: backbone and heads, and how to call them."""

    def __init__(self, name: str, backbone, head16, head12, threads: int | None = None) -> None:
        self.name, self.bb, self.h16, self.h12, self.threads = name, backbone, head16, head12, threads

    def _set_threads(self) -> None:
        if self.threads is not None:
            cv2.setNumThreads(self.threads)

    def backbone(self, blob: np.ndarray) -> np.ndarray:
        self._set_threads()
        self.bb.setInput(blob)
        return self.bb.forward()

    def head(self, z: np.ndarray, x: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
        self._set_threads()
        h = self.h16 if cells == 16 else self.h12
        h.setInput(z, "input1")
        h.setInput(x, "input2")
        return h.forward(["output1", "output2"])


def cv2_runner(d: Path, name: str, threads: int | None, backend: int | None = None) -> Runner:
    bb = cv2.dnn.readNet(str(d / NANO_FILES[0]))
    h16 = cv2.dnn.readNet(str(d / NANO_FILES[1]))
    h12 = head_for(d / NANO_FILES[1], 12)
    if backend is not None:
        for n in (bb, h16, h12):
            n.setPreferableBackend(backend)
            n.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)
    return Runner(name, bb, h16, h12, threads)


def ort_runner(d: Path, name: str, threads: int) -> Runner:
    from drotrack_annotate.tracker.nanort import OrtNet

    raw = (d / NANO_FILES[1]).read_bytes()
    from drotrack_annotate.tracker.nanosearch import _MAP_SHAPE
    raw12 = raw.replace(_MAP_SHAPE, np.array([1, -1, 12, 12], "<i8").tobytes())
    return Runner(name, OrtNet(d / NANO_FILES[0], threads), OrtNet(raw, threads), OrtNet(raw12, threads), None)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=15)
    ap.add_argument("--every", type=int, default=25, help="crop every k-th frame of each sequence")
    a = ap.parse_args(argv)
    if a.batches < 1 or a.every < 1:
        print("Error: --batches and --every must be >= 1", file=sys.stderr)
        return 2
    _quiet_opencv()
    d = find_models(find_nano_dir())
    data = crops(a.every)
    default_threads = cv2.getNumThreads()
    runners = [cv2_runner(d, f"cv2.dnn (today: defaults, {default_threads} threads)", default_threads)]
    runners.append(cv2_runner(d, "cv2.dnn 1 thread", 1))
    runners.append(cv2_runner(d, "cv2.dnn BACKEND_OPENCV/CPU", None, cv2.dnn.DNN_BACKEND_OPENCV))
    try:
        runners += [ort_runner(d, "onnxruntime 1 thread", 1), ort_runner(d, "onnxruntime 2 threads", 2)]
    except Exception as e:  # noqa: BLE001 - reported, the cv2 rows still run
        print(f"onnxruntime not measured: {str(e).splitlines()[0]}")
    # Template features once per crop (the head's input1), from the reference runner.
    ref = runners[0]
    zf = [ref.backbone(z).copy() for z, _, _ in data]
    xf = [ref.backbone(x).copy() for _, x, _ in data]
    x12f = [ref.backbone(x12).copy() for _, _, x12 in data]

    stages: dict[str, Callable[[Runner, int], object]] = {
        "backbone 127": lambda r, i: r.backbone(data[i][0]),
        "backbone 255": lambda r, i: r.backbone(data[i][1]),
        "backbone 191": lambda r, i: r.backbone(data[i][2]),
        "head 16x16": lambda r, i: r.head(zf[i], xf[i], 16),
        "head 12x12": lambda r, i: r.head(zf[i], x12f[i], 12),
        "step (255 + head)": lambda r, i: r.head(zf[i], r.backbone(data[i][1]), 16),
        "check (191 + head12)": lambda r, i: r.head(zf[i], r.backbone(data[i][2]), 12),
    }
    # Agreement with cv2.dnn (today's), on every crop.
    diffs = {r.name: 0.0 for r in runners}
    for r in runners:
        for i in range(len(data)):
            for key, got in (("bb", r.backbone(data[i][1])), ("head", r.head(zf[i], xf[i], 16))):
                want = ref.backbone(data[i][1]) if key == "bb" else ref.head(zf[i], xf[i], 16)
                got_t = got if isinstance(got, tuple) else (got,)
                want_t = want if isinstance(want, tuple) else (want,)
                for g, w in zip(got_t, want_t):
                    diffs[r.name] = max(diffs[r.name], float(np.abs(np.asarray(g) - np.asarray(w)).max()))
    best = {(s, r.name): float("inf") for s in stages for r in runners}
    best_cpu = dict(best)
    n = len(data)
    for _ in range(a.batches):
        for s, fn in stages.items():
            for r in runners:  # interleaved: each runner's batch right after the others'
                c0, t0 = time.process_time(), time.perf_counter()
                for i in range(n):
                    fn(r, i)
                t1, c1 = time.perf_counter(), time.process_time()
                best[s, r.name] = min(best[s, r.name], (t1 - t0) * 1000 / n)
                best_cpu[s, r.name] = min(best_cpu[s, r.name], (c1 - c0) * 1000 / n)
    cv2.setNumThreads(default_threads)
    print(f"{n} real crops (six sequences, every {a.every}th frame), {a.batches} interleaved batches, "
          f"min per-call ms (wall / CPU), ratio = cv2.dnn today's wall / this wall\n")
    head = "| stage | " + " | ".join(r.name for r in runners) + " |"
    print(head)
    print("|---" * (len(runners) + 1) + "|")
    for s in stages:
        base = best[s, ref.name]
        cells = [f"{best[s, r.name]:.2f} / {best_cpu[s, r.name]:.2f} ({base / best[s, r.name]:.2f}x)" for r in runners]
        print(f"| {s} | " + " | ".join(cells) + " |")
    print("| max abs diff vs cv2.dnn (backbone 255, head) | " + " | ".join(f"{diffs[r.name]:.1e}" for r in runners) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
