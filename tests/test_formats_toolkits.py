"""Our exports read by code we did not write: the got10k toolkit's dataset classes (GOT-10k,
LaSOT, DTB70 loaders) and pycocotools, the reference COCO API."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from drotrack_annotate.export import export_tracks
from drotrack_annotate.formats import LabelTrack
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW
N = 10
INFO = SequenceInfo(640, 360, 10.0, N, "test", "seq")
STATES = [P, P, O, A, A, V, P, O, P, P]


def track(label: str = "airplane", x0: float = 100.0, track_id: int = 1) -> LabelTrack:
    labs = [
        FrameLabel(i, None if s in (A, V) else Box(x0 + 2.5 * i, 50.0 + i, 40.0, 30.0), s, BoxSource.CORRECTED)
        for i, s in enumerate(STATES)
    ]
    return LabelTrack(track_id, label, labs)


def jpeg(i: int) -> bytes:
    return b"\xff\xd8frame%d\xff\xd9" % i


def assert_frames_pair_up(img_files: list[str], name: str) -> None:
    """The loader's i-th image is our frame i, under the dataset's own 1-based file name
    (a loader sorts a glob, so names shifted by one would still load: check both)."""
    assert len(img_files) == N
    assert [Path(p).name for p in img_files] == [name.format(i + 1) for i in range(N)]
    assert [Path(p).read_bytes() for p in img_files] == [jpeg(i) for i in range(N)]


def test_got10k_toolkit_reads_our_otb_folder(tmp_path: Path) -> None:
    """got10k's OTB loader (it knows only OTB-100's names and globs img/*.jpg) on our OTB
    export named as an OTB-100 sequence; the names are OTB-100's img/0001.jpg."""
    from got10k.datasets import OTB

    t = track()
    export_tracks([t], INFO, "otb", tmp_path / "Car4", frames=jpeg)
    ds = OTB.__new__(OTB)  # its __init__ checks the whole OTB-100 is there
    ds.root_dir, ds.version = str(tmp_path), 2015
    ds.anno_files = [str(tmp_path / "Car4" / "groundtruth_rect.txt")]
    ds.seq_dirs = [str(tmp_path / "Car4")]
    ds.seq_names = ["Car4"]
    img_files, anno = ds[0]
    assert_frames_pair_up(img_files, "{:04d}.jpg")
    np.testing.assert_allclose(anno, one_based(t))


def one_based(t: LabelTrack) -> np.ndarray:
    return np.array([[b.x + 1, b.y + 1, b.w, b.h] if (b := lab.box) else [np.nan] * 4 for lab in t.labels])


def test_got10k_toolkit_reads_our_got10k_folder(tmp_path: Path) -> None:
    from got10k.datasets import GOT10k

    t = track()
    (tmp_path / "val").mkdir()
    export_tracks([t], INFO, "got10k", tmp_path / "val" / "GOT-10k_Val_000001", frames=jpeg)
    assert (tmp_path / "val" / "list.txt").read_text() == "GOT-10k_Val_000001\n", "written by the export"
    img_files, anno, meta = GOT10k(str(tmp_path), subset="val", return_meta=True)[0]
    assert_frames_pair_up(img_files, "{:08d}.jpg")
    visible = [i for i, s in enumerate(STATES) if s in (P, O)]
    np.testing.assert_allclose(anno[visible], one_based(t)[visible])
    assert list(meta["absence"]) == [0, 0, 0, 1, 1, 1, 0, 0, 0, 0]
    assert list(meta["cover"]) == [8, 8, 4, 0, 0, 0, 8, 4, 8, 8]
    assert meta["object_class"] == "airplane" and meta["resolution"] == "(640, 360)"


def test_got10k_toolkit_reads_our_lasot_folder(tmp_path: Path) -> None:
    from got10k.datasets import LaSOT

    t = track()
    (tmp_path / "airplane").mkdir()
    # "airplane-1" is a LaSOT test sequence name: the toolkit only knows the official names.
    export_tracks([t], INFO, "lasot", tmp_path / "airplane" / "airplane-1", frames=jpeg)
    # got10k 0.1.3's LaSOT.__init__ crashes (it calls _check_integrity with an extra argument):
    # set what __init__ sets (seq_dirs = root/<class>/<name>/img), then use its own reader.
    ds = LaSOT.__new__(LaSOT)
    ds.root_dir, ds.subset, ds.return_meta = str(tmp_path), "test", True
    ds.seq_names = ["airplane-1"]
    ds.seq_dirs = [str(tmp_path / "airplane" / "airplane-1" / "img")]
    ds.anno_files = [str(tmp_path / "airplane" / "airplane-1" / "groundtruth.txt")]
    img_files, anno, meta = ds["airplane-1"]
    assert_frames_pair_up(img_files, "{:08d}.jpg")  # LaSOT's own names: img/00000001.jpg
    visible = [i for i, s in enumerate(STATES) if s in (P, O)]
    np.testing.assert_allclose(anno[visible], one_based(t)[visible])
    assert list(meta["full_occlusion"]) == [0, 0, 0, 1, 1, 0, 0, 0, 0, 0]
    assert list(meta["out_of_view"]) == [0, 0, 0, 0, 0, 1, 0, 0, 0, 0]
    assert meta["nlp"] == "airplane"


def test_got10k_toolkit_reads_our_otb_folder_as_dtb70(tmp_path: Path) -> None:
    from got10k.datasets import DTB70

    t = track()
    export_tracks([t], INFO, "dtb70", tmp_path / "Gull9", frames=jpeg)
    img_files, anno = DTB70(str(tmp_path))["Gull9"]
    assert_frames_pair_up(img_files, "{:05d}.jpg")  # DTB70's own names: img/00001.jpg
    np.testing.assert_allclose(anno, one_based(t))  # NaN rows where absent, as UAV123's


def test_pycocotools_loads_and_scores_our_coco(tmp_path: Path) -> None:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    tracks = [track("drone"), track("bird", x0=300.0, track_id=2)]
    out = tmp_path / "instances.json"
    export_tracks(tracks, INFO, "coco", out)
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(out))
    assert len(gt.getImgIds()) == N
    # Category ids in sorted label order (not track order): clips exported apart agree.
    assert [(c["id"], c["name"]) for c in gt.loadCats(gt.getCatIds())] == [(1, "bird"), (2, "drone")]
    (ann,) = gt.loadAnns(gt.getAnnIds(imgIds=[1], catIds=[2]))
    assert ann["bbox"] == [100.0, 50.0, 40.0, 30.0] and ann["area"] == 1200.0
    assert gt.getAnnIds(imgIds=[4]) == [], "absent frame: an image without annotations"
    # The ground truth scored against itself: every box found, AP 1.
    dets = [dict(a, score=1.0) for a in gt.loadAnns(gt.getAnnIds())]
    with contextlib.redirect_stdout(io.StringIO()):
        ev = COCOeval(gt, gt.loadRes(dets), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0)


def test_got10k_toolkit_reads_our_uav123_file(tmp_path: Path) -> None:
    """got10k's UAV123 loader: anno/UAV123/<seq>.txt read with loadtxt(delimiter=','), frame
    i paired with data_seq/UAV123/<seq>/%06d.jpg from the dataset's start frame (1)."""
    from got10k.datasets import UAV123

    n = 433  # bike3's frames in the toolkit's uav123.json: the loader knows only real names
    info = SequenceInfo(640, 360, 30.0, n, "test", "bike3")
    labs = [FrameLabel(i, None if i % 50 == 7 else Box(10.5 + i * 0.25, 20.0, 30.0, 40.0), A if i % 50 == 7 else P,
                       BoxSource.CORRECTED) for i in range(n)]  # fmt: skip
    t = LabelTrack(1, "bike", labs)
    (tmp_path / "anno" / "UAV123").mkdir(parents=True)
    for d in ("data_seq", "x", "y"):  # the loader wants more than 3 entries in the root
        (tmp_path / d).mkdir(exist_ok=True)
    export_tracks([t], info, "uav123", tmp_path / "anno" / "UAV123" / "bike3.txt")
    with contextlib.redirect_stdout(io.StringIO()):  # it warns of each missing sequence
        ds = UAV123(str(tmp_path))
    img_files, anno = ds["bike3"]
    assert [Path(p).name for p in img_files[:2]] == ["000001.jpg", "000002.jpg"] and len(img_files) == n
    np.testing.assert_allclose(anno, one_based(t))
