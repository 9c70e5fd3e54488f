"""Our exports read by code we did not write, in its own interpreter: datumaro (the dataset
framework CVAT uses) imports every multi-object export and must give back the same boxes
and pair every frame file with its own image; datumaro converts our CVAT to MOT / COCO /
YOLO and we import that; TrackEval scores our MOT ground truth against itself.

datumaro and TrackEval cannot share ``.venv`` (datumaro pins opencv-python-headless 4.x,
TrackEval pulls opencv-python), so they live in ``.venv-readers``, built by
``benchmarks/setup_readers_env.sh``, and run as subprocesses (``tests/readers/*.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.export import FORMATS, export_tracks, read_tracks
from drotrack_annotate.formats import LabelTrack, kind
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

from conftest import REPO

READERS = Path(os.environ.get("DROTRACK_READERS_PYTHON", REPO / ".venv-readers" / "bin" / "python"))
pytestmark = pytest.mark.skipif(
    not READERS.exists(), reason=f"no {READERS}: run benchmarks/setup_readers_env.sh (datumaro, TrackEval)"
)
P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW
N = 8
INFO = SequenceInfo(320, 180, 25.0, N, "x", "SEQ-01")
TOL = 0.01  # px, as the issue asks


def _jpeg(i: int) -> bytes:
    img = np.full((INFO.height, INFO.width, 3), 20 + 25 * i, np.uint8)
    cv2.putText(img, str(i), (10, 100), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


JPEGS = {i: _jpeg(i) for i in range(N)}
SHA = {hashlib.sha1(b).hexdigest(): i for i, b in JPEGS.items()}
assert len(SHA) == N, "every frame's JPEG differs: a file paired with the wrong frame is seen"


def tracks(all_visible: bool = False) -> list[LabelTrack]:
    s1 = [P, O, P, A, P, O, P, P] if not all_visible else [P, O, P, P, O, P, P, P]
    a = LabelTrack(1, "drone", [FrameLabel(i, None if s is A else Box(40.25 + 5.5 * i, 30.5 + i, 40.125, 30.0), s,
                                           BoxSource.CORRECTED) for i, s in enumerate(s1)])  # fmt: skip
    b = LabelTrack(2, "bird", [FrameLabel(i, Box(200.0 - 3 * i, 100.75, 20.5, 14.0), O if i == 6 else P,
                                          BoxSource.CORRECTED) for i in range(N)])  # fmt: skip
    return [a, b]


def datumaro(cmd: str, *args: object) -> dict:
    r = subprocess.run([str(READERS), str(REPO / "tests" / "readers" / "dm_roundtrip.py"), cmd, *map(str, args)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def expected(ts: list[LabelTrack]) -> dict[int, list[tuple]]:
    out: dict[int, list[tuple]] = {}
    for t in ts:
        for lab in t.labels:
            if kind(lab) in (P, O):
                assert lab.box is not None
                out.setdefault(lab.frame, []).append((t.label, *lab.box.as_tuple()))
    return {f: sorted(v) for f, v in out.items()}


def _frame(fmt: str, item: dict) -> int:
    if fmt == "mot":  # datumaro's MOT items are MOT's 1-based frame numbers
        return int(item["id"]) - 1
    if "frame" in item["attr"]:
        return int(item["attr"]["frame"])
    return int(item["id"].rsplit("_", 1)[1])


def assert_same_boxes(want: dict[int, list[tuple]], got: dict[int, list[tuple]], shift: float = 0.0) -> None:
    assert sorted(got) == sorted(want), "the same frames carry boxes"
    for f in want:
        assert len(got[f]) == len(want[f]), f
        for w, g in zip(want[f], sorted(got[f])):
            assert w[0] == g[0], (f, w, g)
            assert max(abs(w[1] + shift - g[1]), abs(w[2] + shift - g[2]), abs(w[3] - g[3]), abs(w[4] - g[4])) < TOL, (f, w, g)


# Our format -> (datumaro's importer, where our export goes, with frames, datumaro pairs frames)
DATUMARO = {
    "mot": ("mot_seq", "SEQ-01", True),
    "coco": ("coco_instances", "coco", True),
    "yolo": ("yolo", "yolo", True),
    "cvat": ("cvat", "cvat/annotations.xml", False),  # a video task's frames: datumaro wants .png names
    "cvat_images": ("cvat", "cvat_images", True),
    "datumaro": ("datumaro", "dm", True),
    "voc": ("voc_detection", "voc", True),
}


def test_every_multi_object_format_is_covered() -> None:
    assert {f for f, s in FORMATS.items() if s.multi_track} == set(DATUMARO)


@pytest.mark.parametrize("fmt", sorted(DATUMARO))
def test_datumaro_reads_our_export_with_the_same_boxes_and_frames(fmt: str, tmp_path: Path) -> None:
    dm_fmt, rel, with_frames = DATUMARO[fmt]
    ts = tracks()
    target = tmp_path / rel.split("/")[0]
    (tmp_path / "cvat").mkdir()
    export_tracks(ts, INFO, fmt, target if fmt != "cvat" else tmp_path / rel,
                  frames=JPEGS.__getitem__ if with_frames else None, label_map={"drone": 1, "bird": 2} if fmt == "mot" else None)  # fmt: skip
    if fmt == "cvat":
        target = tmp_path / rel
    doc = datumaro("read", target, dm_fmt)
    got: dict[int, list[tuple]] = {}
    occluded: dict[tuple[int, str], object] = {}
    for item in doc["items"]:
        f = _frame(fmt, item)
        if with_frames:
            # The frame file datumaro pairs with this item holds this frame's image.
            assert item["exists"], (fmt, item["id"], item["image"])
            assert SHA.get(item["sha1"]) == f, f"{fmt}: item {item['id']} (frame {f}) shows frame {SHA.get(item['sha1'])}"
            assert item["size"] == [INFO.height, INFO.width]
        for b in item["boxes"]:
            if b["attributes"].get("outside") is True:
                continue  # CVAT's end-of-track marker, not a box
            got.setdefault(f, []).append((b["label"], *b["bbox"]))
            # datumaro's MOT reader: occluded only at visibility 0; ours writes 0.5 (partly hidden)
            key = "visibility" if fmt == "mot" else "occluded"
            occluded[(f, b["label"])] = b["attributes"].get(key)
    # datumaro reads MOT's pixels as they are; MOTChallenge's are 1-based, so every box is
    # 1 px right and down in datumaro's 0-based view (the convention, not a loss).
    assert_same_boxes(expected(ts), got, shift=1.0 if fmt == "mot" else 0.0)
    if fmt != "yolo":  # YOLO cannot say occluded
        want_occ = {(lab.frame, t.label) for t in ts for lab in t.labels if kind(lab) is O}
        flagged = {k for k, v in occluded.items() if (v == 0.5 if fmt == "mot" else v is True)}
        assert flagged == want_occ, fmt
    if fmt in ("mot", "coco", "cvat", "datumaro"):  # formats with track ids
        ids = {b["attributes"].get("track_id") for item in doc["items"] for b in item["boxes"]}
        assert ids == {1, 2}


@pytest.mark.parametrize("via", ["mot_seq_gt", "coco_instances", "yolo_ultralytics"])
def test_cvat_through_datumaro_to_mot_coco_yolo_and_back_keeps_every_box(via: str, tmp_path: Path) -> None:
    """A CVAT task (ours) converted by datumaro, as a CVAT user converts one, then imported."""
    ts = tracks(all_visible=True)  # datumaro writes CVAT's outside boxes as boxes: none here
    if via == "yolo_ultralytics":  # YOLO needs each frame's size: CVAT for images carries it
        export_tracks(ts, INFO, "cvat_images", tmp_path / "cvat", frames=JPEGS.__getitem__)
        src = tmp_path / "cvat"
    else:
        export_tracks(ts, INFO, "cvat", tmp_path / "annotations.xml")
        src = tmp_path / "annotations.xml"
    datumaro("convert", src, "cvat", tmp_path / "out", via)
    ours = {"mot_seq_gt": "mot", "coco_instances": "coco", "yolo_ultralytics": "yolo"}[via]
    got = read_tracks(ours, tmp_path / "out", INFO).tracks
    by_label = {t.label: t for t in got}
    assert sorted(by_label) == ["bird", "drone"] and len(got) == 2
    for t in ts:
        g = by_label[t.label]
        for a, b in zip(t.labels, g.labels):
            assert b.box is not None and a.box is not None, (via, a.frame)
            assert max(abs(p - q) for p, q in zip(a.box.as_tuple(), b.box.as_tuple())) < TOL, (via, a, b)
            if ours != "yolo":  # YOLO has no occluded flag
                assert kind(b) == kind(a), (via, a.frame, kind(a), kind(b))


def _trackeval(seq: Path, work: Path) -> dict:
    work.mkdir()
    r = subprocess.run([str(READERS), str(REPO / "tests" / "readers" / "trackeval_self.py"), str(seq), str(work)],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def test_trackeval_scores_our_mot_ground_truth_against_itself_as_perfect(tmp_path: Path) -> None:
    ts = tracks()
    export_tracks(ts, INFO, "mot", tmp_path / "SEQ-01")
    res = _trackeval(tmp_path / "SEQ-01", tmp_path / "w")
    n_boxes = sum(kind(lab) in (P, O) for t in ts for lab in t.labels)
    assert res["gt_dets"] == n_boxes == res["TP"], "every box is scored (class 1, pedestrian)"
    assert res["MOTA"] == 1.0 and res["HOTA"] == pytest.approx(1.0) and res["IDF1"] == 1.0 and res["IDSW"] == 0
    # TrackEval does read the class column: bird as class 2 (a MOT17 distractor) is not scored.
    (tmp_path / "m2").mkdir()
    export_tracks(ts, INFO, "mot", tmp_path / "m2" / "SEQ-01", label_map={"drone": 1, "bird": 2})
    res = _trackeval(tmp_path / "m2" / "SEQ-01", tmp_path / "w2")
    assert res["gt_dets"] == sum(kind(lab) in (P, O) for lab in ts[0].labels)
