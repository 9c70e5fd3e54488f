"""NanoTrack's nets on ONNX Runtime (tracker/nanort.py) against cv2.dnn's, on the real
sequences: the same boxes on every frame of whole runs, and the runtime switch's errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.tracker import nanort
from drotrack_annotate.tracker.nano import NanoEngine, load_nets, nano_runtime
from drotrack_annotate.tracker.nanort import OrtNet, RuntimeMissing, free_spatial_dims
from drotrack_annotate.tracker.nanosearch import NanoNets, NanoTrackPy

REPO = Path(__file__).resolve().parent.parent


def _seq(shared_data: Path, seq: str) -> tuple[list[Path], list]:
    files = sorted((shared_data / seq / "img").glob("*.jpg"))
    return files, boxio.read_boxes(shared_data / seq / f"{seq}.txt", expected=len(files))


@pytest.mark.slow
@pytest.mark.parametrize("seq", ["truck4_1", "car14"])
def test_a_whole_run_on_onnxruntime_is_the_cv2_dnn_run(shared_data: Path, nanotrack_dir: Path, seq: str) -> None:
    """Every frame of two whole sequences (the 11x8 px truck, the car that leaves the view):
    NanoTrack stepped on ONNX Runtime reports cv2.dnn's integer box, its state within 0.01 px
    and its score within 1e-4 (the runtimes' float sums differ in the last digits)."""
    files, gt = _seq(shared_data, seq)
    a = NanoTrackPy(load_nets(nanotrack_dir, runtime="cv2"))
    b = NanoTrackPy(load_nets(nanotrack_dir, runtime="onnxruntime"))
    f0 = cv2.imread(str(files[0]))
    a.init(f0, gt[0])
    b.init(f0, gt[0])
    moved = 0.0
    for i in range(1, len(files)):
        f = cv2.imread(str(files[i]))
        ra, rb = a.update(f), b.update(f)
        assert a.int_box() == b.int_box(), (seq, i)
        assert max(abs(p - q) for p, q in zip((a.cx, a.cy, a.w, a.h), (b.cx, b.cy, b.w, b.h))) < 0.01, (seq, i)
        assert abs(ra.score - rb.score) < 1e-4 and abs(ra.second - rb.second) < 1e-4, (seq, i)
        moved = max(moved, abs(a.cx - gt[0].cx))
    assert moved > 20  # the target moved: the runs tracked something, not a still frame


def test_the_backbone_takes_any_crop_size_on_onnxruntime(shared_data: Path, nanotrack_dir: Path) -> None:
    """The file declares a 255 px input; with its sizes made symbolic ONNX Runtime encodes the
    127 px exemplar and the 191 px crop too, as cv2.dnn does (the same features to 1e-4)."""
    raw = (nanotrack_dir / "nanotrack_backbone_sim.onnx").read_bytes()
    files, _ = _seq(shared_data, "boat1")
    frame = cv2.imread(str(files[0]))
    ref = cv2.dnn.readNetFromONNX(np.frombuffer(raw, np.uint8))
    mine = OrtNet(raw)
    for side, cells in ((127, 8), (191, 12), (255, 16)):
        blob = cv2.dnn.blobFromImage(cv2.resize(frame[:side, :side], (side, side)), 1.0, swapRB=True)
        ref.setInput(blob)
        want = ref.forward()
        mine.setInput(blob)
        got = mine.forward()
        assert got.shape == want.shape == (1, 48, cells, cells)
        assert float(np.abs(got - want).max()) < 1e-4 * max(1.0, float(np.abs(want).max()))


def test_the_free_model_keeps_every_node_and_weight(nanotrack_dir: Path) -> None:
    """free_spatial_dims rewrites the graph's inputs' and outputs' shapes and drops the recorded
    intermediate shapes; every other field (nodes, initializers) is kept as it was."""
    raw = (nanotrack_dir / "nanotrack_head_sim.onnx").read_bytes()
    graph = lambda b: [f for f in nanort._fields(b) if f[0] == 7][0]  # noqa: E731
    before = nanort._fields(nanort._payload(graph(raw)[2]))
    after = nanort._fields(nanort._payload(graph(free_spatial_dims(raw))[2]))
    keep = lambda fs: [e for n, _, e in fs if n not in (11, 12, 13)]  # noqa: E731
    assert keep(before) == keep(after)
    assert sum(n == 13 for n, _, _ in before) > 0 and sum(n == 13 for n, _, _ in after) == 0
    assert [n for n, _, _ in before if n in (11, 12)] == [n for n, _, _ in after if n in (11, 12)]
    assert b"d2" in free_spatial_dims(raw) and b"d3" in free_spatial_dims(raw)


def test_the_runtime_switch(monkeypatch: pytest.MonkeyPatch, nanotrack_dir: Path) -> None:
    """Auto picks ONNX Runtime where installed, else cv2.dnn; a name that is no runtime, and
    onnxruntime asked for where it is missing, are one-line errors."""
    monkeypatch.delenv(nanort.RUNTIME_ENV, raising=False)
    assert nano_runtime() == "onnxruntime"
    assert isinstance(load_nets(nanotrack_dir).backbone, OrtNet)
    assert not isinstance(load_nets(nanotrack_dir, runtime="cv2").backbone, OrtNet)
    monkeypatch.setenv(nanort.RUNTIME_ENV, "cv2")
    assert nano_runtime() == "cv2" and nano_runtime("onnxruntime") == "onnxruntime"
    monkeypatch.setenv(nanort.RUNTIME_ENV, "tensorrt")
    with pytest.raises(InputError, match=r"DROTRACK_NANO_RUNTIME='tensorrt': must be one of cv2, onnxruntime"):
        nano_runtime()
    monkeypatch.delenv(nanort.RUNTIME_ENV)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # as if not installed: import fails
    assert nano_runtime() == "cv2"
    assert isinstance(load_nets(nanotrack_dir).backbone, cv2.dnn.Net)
    with pytest.raises(RuntimeMissing, match="onnxruntime package is not installed") as e:
        NanoEngine(nanotrack_dir, runtime="onnxruntime")
    assert "\n" not in str(e.value)


def test_a_bad_runtime_is_one_error_line_from_the_cli(tmp_path: Path, nanotrack_dir: Path) -> None:
    """``track --preset nano`` with DROTRACK_NANO_RUNTIME set to no runtime: one line, exit != 0."""
    import os

    env = dict(os.environ, DROTRACK_NANO_RUNTIME="gpu", DROTRACK_NANOTRACK_DIR=str(nanotrack_dir),
               PYTHONPATH=str(REPO))
    seq = REPO / "sample_data" / "sample.mp4"
    r = subprocess.run([sys.executable, "-m", "drotrack_annotate", "track", str(seq), "--box", "10,10,20,20",
                        "--preset", "nano", "-o", str(tmp_path / "out.txt")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "DROTRACK_NANO_RUNTIME='gpu'" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_nanonets_runs_on_any_reader(nanotrack_dir: Path) -> None:
    """NanoNets loads its nets through the reader it is given (both files, and the rewritten
    12-cell head), so a runtime is one function of the model's bytes."""
    seen: list[int] = []

    def reader(raw: bytes) -> OrtNet:
        seen.append(len(raw))
        return OrtNet(raw)

    nets = NanoNets(nanotrack_dir, ("nanotrack_backbone_sim.onnx", "nanotrack_head_sim.onnx"), None, reader)
    assert nets.head_of(12) is not None and len(seen) == 3


@pytest.mark.parametrize("runtime", ["cv2", "onnxruntime"])
def test_a_broken_model_file_is_one_line(tmp_path: Path, nanotrack_dir: Path, runtime: str) -> None:
    """A backbone file that is no ONNX model: on either runtime, NanoModelsMissing in one line."""
    from drotrack_annotate.tracker.nano import NanoModelsMissing

    (tmp_path / "nanotrack_backbone_sim.onnx").write_bytes(b"\x08\x07not a model" * 40)
    (tmp_path / "nanotrack_head_sim.onnx").write_bytes((nanotrack_dir / "nanotrack_head_sim.onnx").read_bytes())
    with pytest.raises(NanoModelsMissing, match=f"cannot load the ONNX models in .*{runtime}") as e:
        load_nets(tmp_path, runtime=runtime)
    assert "\n" not in str(e.value)


def test_the_thread_count_is_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(nanort.THREADS_ENV, "2")
    assert nanort.ort_threads() == 2
    monkeypatch.setenv(nanort.THREADS_ENV, "two")
    with pytest.raises(InputError, match="DROTRACK_ORT_THREADS='two': must be a whole number"):
        nanort.ort_threads()
    monkeypatch.delenv(nanort.THREADS_ENV)
    assert nanort.ort_threads() == nanort.ORT_THREADS == 1
