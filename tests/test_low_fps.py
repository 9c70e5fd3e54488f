"""A clip seen at 1 / K of its frame rate (``datasets.strided``, ``bench_quality.py --stride K``).

The subsampling is checked on a synthetic sequence whose frames carry their own index and whose
ground truth is exact: frame ``j`` of the strided clip must be input frame ``j * K`` and gt row
``j`` its box, through the benchmark's own loader and its effort simulation.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from drotrack_annotate.boxio import write_boxes
from drotrack_annotate.datasets import strided
from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import iou
from drotrack_annotate.synth import make_small, read_frame_index, write_folder

REPO = Path(__file__).resolve().parent.parent


def _bench_quality():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_quality", REPO / "benchmarks" / "bench_quality.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules.setdefault("bench_quality", mod)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


@pytest.fixture(scope="module")
def seq():  # type: ignore[no-untyped-def]
    return make_small(31, seed=3, stamp_index=True)


@pytest.mark.parametrize("k", [1, 2, 3, 7])
def test_strided_keeps_frames_0_k_2k_with_their_boxes(seq, k: int) -> None:  # type: ignore[no-untyped-def]
    frames = np.stack(list(seq))
    f, g = strided(frames, list(seq.boxes), k)
    assert len(f) == len(g) == len(range(0, len(seq), k))
    for j in range(len(f)):
        assert read_frame_index(f[j]) == j * k
        assert g[j] == seq.boxes[j * k]


def test_strided_lists_and_absent_rows() -> None:
    frames = list(range(10))
    gt = [None if i % 4 == 0 else i for i in range(10)]
    f, g = strided(frames, gt, 3)  # type: ignore[arg-type]
    assert f == [0, 3, 6, 9] and g == [None, 3, 6, 9]


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "3"])
def test_strided_rejects_a_bad_stride(bad: object) -> None:
    with pytest.raises(InputError, match="stride"):
        strided([1, 2], [None, None], bad)  # type: ignore[arg-type]


def test_strided_rejects_misaligned_rows() -> None:
    with pytest.raises(InputError, match="ground-truth rows"):
        strided([1, 2, 3], [None, None], 2)


def test_bench_loader_and_effort_see_the_same_strided_frames(seq, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """bench_quality.load(name, 3) on a folder written from the synthetic sequence: frames and
    gt rows line up (index strip, exact boxes), and the effort simulation is fed frame j * 3 with
    gt row j (a tracker that returns the exact box of the frame it sees is never corrected; one
    fed the wrong frame would be, the car moves several pixels a frame)."""
    bq = _bench_quality()
    name = "synthstride"
    d = tmp_path / name
    write_folder(list(seq), d / "img", ext=".jpg", quality=98)
    write_boxes(d / f"{name}.txt", seq.boxes)
    monkeypatch.setattr(bq, "SHARED", tmp_path)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "cache"))
    monkeypatch.setattr(bq.tempfile, "tempdir", None)
    frames, gt = bq.load(name, 3)
    assert len(frames) == len(gt) == 11
    for j in range(len(frames)):
        assert read_frame_index(np.ascontiguousarray(frames[j])) == 3 * j
        want = seq.boxes[3 * j]
        assert iou(np.array([gt[j].as_tuple()]), np.array([want.as_tuple()]))[0] > 0.999

    class Oracle:
        """Reads the frame's index strip and answers that frame's true box."""

        def __init__(self) -> None:
            self.inits: list[int] = []

        def init(self, frame: np.ndarray, box) -> None:  # type: ignore[no-untyped-def]
            self.inits.append(read_frame_index(frame))
            # re-initialised with that frame's own box (the gt file keeps 2 decimals)
            assert iou(np.array([box.as_tuple()]), np.array([seq.boxes[self.inits[-1]].as_tuple()]))[0] > 0.99

        def update(self, frame: np.ndarray):  # type: ignore[no-untyped-def]
            return seq.boxes[read_frame_index(frame)]

    oracle = Oracle()
    assert bq.effort(oracle, frames, gt) == 0 and oracle.inits == [0]

    class OneBehind(Oracle):
        """The box of the input frame before the one it sees: the neighbour at the full frame rate."""

        def update(self, frame: np.ndarray):  # type: ignore[no-untyped-def]
            return seq.boxes[max(0, read_frame_index(frame) - 3)]

    behind = OneBehind()
    assert bq.effort(behind, frames, gt) > 0
    assert all(i % 3 == 0 for i in behind.inits) and len(behind.inits) > 1


def _iou(a, b) -> float:  # type: ignore[no-untyped-def]
    return 0.0 if a is None else float(iou(np.array([a.as_tuple()]), np.array([b.as_tuple()]))[0])


@pytest.mark.parametrize("start", [6, 39, 60, 180])
def test_dcf_ring_finds_the_rider_a_box_side_away_at_3_fps(shared_data: Path, start: int) -> None:
    """``dcf.ring`` (off in the default): wakeboard4 (UAV123@10fps) seen at 3.3 fps, the tracker initialised on
    the reviewer's box and asked for the frame three later, where the rider is 0.9-1.6 box sides
    away. LK loses every point and the filter's own window (2.5 boxes) does not reach the rider:
    without the ring the track coasts onto the spray (IoU < 0.2); with it one of the 8 windows
    around the prediction holds the rider's peak (IoU > 0.7 in each)."""
    import cv2

    from drotrack_annotate.boxio import read_boxes
    from drotrack_annotate.params import DroTrackParams, preset
    from drotrack_annotate.tracker import DroTrack

    d = shared_data / "wakeboard4"
    files = sorted((d / "img").glob("*.jpg"))
    gt = read_boxes(d / "wakeboard4.txt", expected=len(files))
    a, b = cv2.imread(str(files[start])), cv2.imread(str(files[start + 3]))
    got = {}
    for name, over in (("off", {}), ("ring", {"dcf": {"ring": 0.5}})):
        t = DroTrack(DroTrackParams.from_dict(over, preset("angular")))
        t.init(a, gt[start])
        got[name] = _iou(t.update(b).box, gt[start + 3])
    assert got["off"] < 0.2 and got["ring"] > 0.7, got


def test_dcf_ring_is_off_in_the_default_and_validated() -> None:
    from drotrack_annotate.params import DroTrackParams, preset

    assert preset("angular").dcf.ring == 0.0
    with pytest.raises(InputError, match="dcf.ring"):
        DroTrackParams.from_dict({"dcf": {"ring": -0.5}}, preset("angular"))
