"""Every dataset layout, on a tiny copy of it built in a tmp dir; plus the real shared sequences."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.datasets import UAV123_SPLITS, load_dataset
from drotrack_annotate.errors import DroTrackError, InputError
from drotrack_annotate.types import Box


def _img(path: Path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # the frame's index is written into its pixels so the tests can tell which file was read
    cv2.imwrite(str(path), np.full((24, 32, 3), value, np.uint8))


def _gt_lines(n: int, absent: tuple[int, ...] = ()) -> str:
    return "".join("NaN,NaN,NaN,NaN\n" if i in absent else f"{i + 1},2,10,8\n" for i in range(n))


def test_otb_dtb70(tmp_path: Path) -> None:
    for name in ("Animal1", "Gull1"):
        for i in range(1, 4):
            _img(tmp_path / name / "img" / f"{i:05d}.jpg", i * 10)
        (tmp_path / name / "groundtruth_rect.txt").write_text(_gt_lines(3))
    seqs = load_dataset(tmp_path)
    assert [s.name for s in seqs] == ["Animal1", "Gull1"] and seqs[0].layout == "otb"
    assert seqs[0].gt[1] == Box(1, 1, 10, 8)  # 1-based file -> 0-based box
    frames = [f for _, f in seqs[0].iter_frames()]
    assert len(frames) == 3 and abs(int(frames[2][0, 0, 0]) - 30) <= 2


def test_otb_partial_range_david(tmp_path: Path) -> None:
    d = tmp_path / "David"
    for i in range(1, 771):
        (d / "img").mkdir(parents=True, exist_ok=True)
        (d / "img" / f"{i:04d}.jpg").write_bytes(b"")  # never decoded here
    (d / "groundtruth_rect.txt").write_text(_gt_lines(471))
    (seq,) = load_dataset(d)
    assert seq.frame_paths[0].name == "0300.jpg" and seq.frame_paths[-1].name == "0770.jpg"


def test_uav123_splits_and_10fps(tmp_path: Path) -> None:
    for k in range(770, 780):
        _img(tmp_path / "data_seq" / "UAV123" / "bird1" / f"{k:06d}.jpg", 1)
    for k in range(1, 6):
        _img(tmp_path / "data_seq" / "UAV123" / "boat1" / f"{k:06d}.jpg", 1)
        _img(tmp_path / "data_seq" / "UAV123_10fps" / "bird1" / f"{258 + k:06d}.jpg", 1)
    anno = tmp_path / "anno"
    (anno / "UAV123").mkdir(parents=True)
    (anno / "UAV123_10fps").mkdir(parents=True)
    (anno / "UAV123" / "bird1_2.txt").write_text(_gt_lines(5, absent=(3,)))
    (anno / "UAV123" / "boat1.txt").write_text(_gt_lines(5))
    (anno / "UAV123_10fps" / "bird1_2.txt").write_text(_gt_lines(5))
    seqs = {(s.meta["version"], s.name): s for s in load_dataset(tmp_path)}
    b = seqs[("UAV123", "bird1_2")]
    assert b.layout == "uav123" and b.frame_paths[0].name == "000775.jpg" and b.frame_paths[0].parent.name == "bird1"
    assert b.gt[3] is None and b.absent == (False, False, False, True, False)
    assert seqs[("UAV123", "boat1")].frame_paths[0].name == "000001.jpg"
    # the 10 fps release starts bird1_2 at (775 - 1) / 3 + 1 = 259, as its configSeqs.m says
    assert seqs[("UAV123_10fps", "bird1_2")].frame_paths[0].name == "000259.jpg"


def test_uav20l_reads_uav123_folders(tmp_path: Path) -> None:
    for k in range(1, 8):
        _img(tmp_path / "data_seq" / "UAV123" / "bird1" / f"{k:06d}.jpg", 1)
    (tmp_path / "anno" / "UAV20L").mkdir(parents=True)
    (tmp_path / "anno" / "UAV20L" / "bird1.txt").write_text(_gt_lines(7))
    (seq,) = load_dataset(tmp_path)
    assert seq.meta["version"] == "UAV20L" and len(seq) == 7 and seq.frame_paths[0].parent.name == "bird1"


def test_uav123_missing_frames_is_one_line_error(tmp_path: Path) -> None:
    (tmp_path / "data_seq" / "UAV123" / "boat1").mkdir(parents=True)
    (tmp_path / "anno" / "UAV123").mkdir(parents=True)
    (tmp_path / "anno" / "UAV123" / "boat1.txt").write_text(_gt_lines(5))
    with pytest.raises(DroTrackError, match="000001.jpg: missing frame of boat1"):
        load_dataset(tmp_path)


def test_uav123_split_table_matches_got10k() -> None:
    """Our configSeqs ranges agree with the table the got10k toolkit ships (written by others)."""
    spec = importlib.util.find_spec("got10k")
    if spec is None or spec.origin is None:
        pytest.skip("got10k not installed")
    # read the json directly: importing got10k.datasets needs `six`, which is not installed
    meta = json.loads((Path(spec.origin).parent / "datasets" / "uav123.json").read_text())["UAV123"]
    for name, (folder, first, last) in UAV123_SPLITS.items():
        m = meta[name]
        assert (m["folder_name"], m["start_frame"], m["end_frame"]) == (folder, first, last), name
    split_names = {n for n, m in meta.items() if m["start_frame"] != 1 or m["folder_name"] != n}
    assert split_names <= set(UAV123_SPLITS)


def test_got10k(tmp_path: Path) -> None:
    d = tmp_path / "val" / "GOT-10k_Val_000001"
    for i in range(1, 5):
        _img(d / f"{i:08d}.jpg", 5)
    (d / "groundtruth.txt").write_text(_gt_lines(4))
    (d / "absence.label").write_text("0\n0\n1\n0\n")
    (d / "cover.label").write_text("8\n6\n0\n3\n")
    (seq,) = load_dataset(tmp_path / "val")
    assert seq.layout == "got10k" and seq.gt[2] is None and seq.absent == (False, False, True, False)
    assert seq.cover == (8, 6, 0, 3)


def test_got10k_test_split_refused(tmp_path: Path) -> None:
    for i in range(1, 4):
        _img(tmp_path / f"{i:08d}.jpg", 5)
    (tmp_path / "groundtruth.txt").write_text(_gt_lines(1))
    with pytest.raises(InputError, match="only the first frame is annotated"):
        load_dataset(tmp_path)


def test_lasot(tmp_path: Path) -> None:
    for n in (1, 2):
        d = tmp_path / "airplane" / f"airplane-{n}"
        for i in range(1, 5):
            _img(d / "img" / f"{i:08d}.jpg", 7)
        (d / "groundtruth.txt").write_text(_gt_lines(4))
        (d / "full_occlusion.txt").write_text("0,1,0,0")
        (d / "out_of_view.txt").write_text("0,0,0,1")
    seqs = load_dataset(tmp_path)
    assert [s.name for s in seqs] == ["airplane-1", "airplane-2"] and seqs[0].layout == "lasot"
    assert seqs[0].absent == (False, True, False, True) and seqs[0].gt[1] is None and seqs[0].gt[2] is not None


def test_plain_folder_and_selection(tmp_path: Path) -> None:
    for name in ("a", "b"):
        for i in range(1, 4):
            _img(tmp_path / name / "img" / f"{i:06d}.jpg", 1)
        (tmp_path / name / f"{name}.txt").write_text(_gt_lines(3))
    assert [s.layout for s in load_dataset(tmp_path)] == ["folder", "folder"]
    assert [s.name for s in load_dataset(tmp_path, ["b"])] == ["b"]
    with pytest.raises(InputError, match="no sequence named zzz"):
        load_dataset(tmp_path, ["zzz"])


def test_frame_count_mismatch_names_the_file(tmp_path: Path) -> None:
    for i in range(1, 4):
        _img(tmp_path / "s" / "img" / f"{i:06d}.jpg", 1)
    (tmp_path / "s" / "s.txt").write_text(_gt_lines(5))
    with pytest.raises(InputError, match=r"s\.txt: 5 ground-truth lines but 3 frames"):
        load_dataset(tmp_path)


def test_video_with_gt(tmp_path: Path) -> None:
    path = tmp_path / "sample.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(6):
        vw.write(np.full((24, 32, 3), i * 40, np.uint8))
    vw.release()
    (tmp_path / "sample_gt.txt").write_text(_gt_lines(6))
    (seq,) = load_dataset(tmp_path)
    assert seq.layout == "video" and len(seq) == 6
    vals = [int(f.mean()) for _, f in seq.iter_frames()]
    assert len(vals) == 6 and abs(vals[5] - 200) < 8


def test_session_with_imported_gt(tmp_path: Path) -> None:
    frames_mod = pytest.importorskip("drotrack_annotate.store.frames")
    jpegs = [cv2.imencode(".jpg", np.full((24, 32, 3), 30 * i, np.uint8))[1].tobytes() for i in range(4)]
    gt = [Box(1, 2, 10, 8), None, Box(3, 2, 10, 8), Box(4, 2, 10, 8)]
    sess = tmp_path / "s.session"
    sess.mkdir()
    frames_mod.write_frames(sess / "frames.mcap", jpegs, fps=10, width=32, height=24, name="clip", gt=gt)
    (seq,) = load_dataset(sess)
    assert seq.layout == "session" and seq.gt == tuple(gt) and seq.absent[1]
    assert len([f for _, f in seq.iter_frames()]) == 4


def test_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(DroTrackError, match="no such folder"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(DroTrackError, match="no sequences found"):
        load_dataset(tmp_path)


def test_real_shared_sequences(shared_data: Path) -> None:
    seqs = {s.name: s for s in load_dataset(shared_data)}
    assert len(seqs["Gull2"]) == 237 and len(seqs["wakeboard10"]) == 157
    assert seqs["Gull2"].gt[0] == Box(665, 11, 29, 24)  # "666,12,29,24" in the 1-based file
    assert seqs["Gull2"].layout == "folder"
