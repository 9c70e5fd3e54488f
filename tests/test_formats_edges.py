"""The edges where users feed our files to the next tool (issue 14), and the conventions a
file leaves open: each test reproduces one defect that was reported."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from drotrack_annotate.cli import main
from drotrack_annotate.errors import InputError
from drotrack_annotate.export import FORMATS, detect_format, export_tracks, read_tracks
from drotrack_annotate.formats import LabelTrack, ReadOptions, kind
from drotrack_annotate.formats._common import link_boxes, parse_label_map
from drotrack_annotate.formats.otb import frame_namer
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo
from tests.sessionkit import make_session

P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW
INFO = SequenceInfo(640, 360, 29.97, 6, "/home/ann/private/flight-7.mp4", "flight7")


def track(tid: int, label: str, x0: float, states: list[FrameState] | None = None) -> LabelTrack:
    states = states or [P] * INFO.frame_count
    return LabelTrack(tid, label, [FrameLabel(i, None if s in (A, V) else Box(x0 + 3 * i, 40.0, 30.0, 20.0), s,
                                              BoxSource.CORRECTED) for i, s in enumerate(states)])  # fmt: skip


def run(*args: object) -> tuple[int, str, str]:
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    return r.exit_code, r.stdout, r.stderr


# -- 1. OTB names as OTB-100 / vot-toolkit, DTB70 as DTB70 --------------------------------
def test_otb_frames_are_four_digit_and_dtb70_five(tmp_path: Path) -> None:
    t = track(1, "drone", 10.0)
    export_tracks([t], INFO, "otb", tmp_path / "otb", frames=lambda i: b"%d" % i)
    export_tracks([t], INFO, "dtb70", tmp_path / "dtb", frames=lambda i: b"%d" % i)
    assert sorted(p.name for p in (tmp_path / "otb" / "img").iterdir())[:2] == ["0001.jpg", "0002.jpg"]
    assert sorted(p.name for p in (tmp_path / "dtb" / "img").iterdir())[:2] == ["00001.jpg", "00002.jpg"]
    assert (tmp_path / "otb" / "img" / "0006.jpg").read_bytes() == b"5"
    # Past 9999 frames the names widen, so that sorted names stay in frame order.
    name = frame_namer(12000, 4)
    names = [name(i) for i in (0, 998, 9998, 9999, 11999)]
    assert names == ["img/00001.jpg", "img/00999.jpg", "img/09999.jpg", "img/10000.jpg", "img/12000.jpg"]
    assert sorted(names) == names


# -- 2, 3, 12. MOT seqinfo and class ids ----------------------------------------------------
def test_mot_seqinfo_is_integers_and_class_1_by_default(tmp_path: Path) -> None:
    s = export_tracks([track(3, "drone", 10.0), track(5, "bird", 300.0)], INFO, "mot", tmp_path / "m")
    ini = (tmp_path / "m" / "seqinfo.ini").read_text()
    assert "frameRate=30\n" in ini, "MOTChallenge's seqinfo holds integers; datumaro int()s them"
    rows = [r.split(",") for r in (tmp_path / "m" / "gt" / "gt.txt").read_text().splitlines()]
    assert {r[7] for r in rows} == {"1"}, "class 1 (pedestrian) is what TrackEval scores"
    assert any("all written as class 1" in n and "--label-map" in n for n in s.notes)
    assert (tmp_path / "m" / "gt" / "labels.txt").read_text() == "object\n"


def test_label_map_sets_class_ids_in_mot_coco_yolo(tmp_path: Path) -> None:
    tracks = [track(1, "drone", 10.0), track(2, "bird", 300.0)]
    lmap = "bird=3,drone=1"
    export_tracks(tracks, INFO, "mot", tmp_path / "m", label_map=lmap)
    rows = [r.split(",") for r in (tmp_path / "m" / "gt" / "gt.txt").read_text().splitlines()]
    assert {(r[1], r[7]) for r in rows} == {("1", "1"), ("2", "3")}
    assert (tmp_path / "m" / "gt" / "labels.txt").read_text().splitlines() == ["drone", "person_on_vehicle", "bird"]
    assert [t.label for t in read_tracks("mot", tmp_path / "m", INFO).tracks] == ["drone", "bird"]
    export_tracks(tracks, INFO, "coco", tmp_path / "c.json", label_map=lmap)
    doc = json.loads((tmp_path / "c.json").read_text())
    assert doc["categories"] == [{"id": 1, "name": "drone", "supercategory": ""}, {"id": 3, "name": "bird", "supercategory": ""}]
    mapfile = tmp_path / "labels.map"
    mapfile.write_text("# class ids of the whole project\ndrone=0\nbird=2\n")
    export_tracks(tracks, INFO, "yolo", tmp_path / "y", label_map=mapfile)
    assert (tmp_path / "y" / "labels" / "frame_000000.txt").read_text().split("\n")[1].startswith("2 ")
    data = yaml.safe_load((tmp_path / "y" / "data.yaml").read_text())
    assert data["names"] == {0: "drone", 1: "class1", 2: "bird"} and data["nc"] == 3
    with pytest.raises(InputError, match=r"--label-map has no id for 'bird'"):
        export_tracks(tracks, INFO, "coco", tmp_path / "d.json", label_map="drone=1")
    with pytest.raises(InputError, match="the otb format has no class ids"):
        export_tracks(tracks[:1], INFO, "otb", tmp_path / "o", label_map="drone=1")
    with pytest.raises(InputError, match="ids in this format start at 1"):
        export_tracks(tracks, INFO, "mot", tmp_path / "m0", label_map="drone=0,bird=1")
    with pytest.raises(InputError, match="id 1 is given to 'a' and 'b'"):
        parse_label_map("a=1,b=1")


def test_class_ids_do_not_follow_track_creation_order(tmp_path: Path) -> None:
    """Two clips whose tracks were made in opposite orders get the same class ids."""
    a = [track(1, "drone", 10.0), track(2, "bird", 300.0)]
    b = [track(1, "bird", 300.0), track(2, "drone", 10.0)]
    for k, tracks in enumerate((a, b)):
        export_tracks(tracks, INFO, "coco", tmp_path / f"{k}.json")
        export_tracks(tracks, INFO, "yolo", tmp_path / f"y{k}")
    cats = [json.loads((tmp_path / f"{k}.json").read_text())["categories"] for k in (0, 1)]
    assert cats[0] == cats[1] and [c["name"] for c in cats[0]] == ["bird", "drone"]
    assert (tmp_path / "y0" / "data.yaml").read_text() == (tmp_path / "y1" / "data.yaml").read_text()


# -- 4, 5. MOT visibility 0 and 0-based files --------------------------------------------------
def _mot(tmp: Path, rows: str, seqinfo: bool, labels: bool) -> Path:
    seq = tmp / "SEQ"
    (seq / "gt").mkdir(parents=True)
    (seq / "gt" / "gt.txt").write_text(rows)
    if labels:
        (seq / "gt" / "labels.txt").write_text("drone\n")
    if seqinfo:
        (seq / "seqinfo.ini").write_text("[Sequence]\nname=SEQ\nimDir=img1\nframeRate=30\nseqLength=6\n"
                                         "imWidth=640\nimHeight=360\nimExt=.jpg\n")  # fmt: skip
    return seq


def test_mot_visibility_zero_is_an_occluded_box(tmp_path: Path) -> None:
    seq = _mot(tmp_path, "1,1,11,21,30,20,1,1,1\n2,1,12,21,30,20,1,1,0\n", True, False)
    (t,) = read_tracks("mot", seq, INFO).tracks
    assert kind(t.labels[1]) is O and t.labels[1].box == Box(11, 20, 30, 20)


def test_mot_pixel_base_from_the_option_and_from_datumaros_layout(tmp_path: Path) -> None:
    rows = "1,1,10,20,30,20,1,1,1\n"
    motc = _mot(tmp_path / "a", rows, seqinfo=True, labels=False)  # MOTChallenge: 1-based
    assert read_tracks("mot", motc, INFO).tracks[0].labels[0].box == Box(9, 19, 30, 20)
    assert read_tracks("mot", motc, INFO, ReadOptions(zero_based=True)).tracks[0].labels[0].box == Box(10, 20, 30, 20)
    dm = _mot(tmp_path / "b", rows, seqinfo=False, labels=True)  # what datumaro / CVAT write
    assert read_tracks("mot", dm, INFO).tracks[0].labels[0].box == Box(10, 20, 30, 20)
    assert read_tracks("mot", dm, INFO, ReadOptions(zero_based=False)).tracks[0].labels[0].box == Box(9, 19, 30, 20)
    fresh, _ = make_session(tmp_path / "s", n=6)
    bare = _mot(tmp_path / "c", rows, seqinfo=False, labels=False)
    code, out, err = run("import", fresh, bare, "--format", "mot", "--zero-based")
    assert code == 0, err
    with Session.open(fresh, read_only=True) as s:
        assert s.label(s.tracks()[0].track_id, 0).box == Box(10, 20, 30, 20)
    code, _, err = run("import", fresh, bare / "gt" / "gt.txt", "--format", "uav123", "--zero-based")
    assert code != 0 and "only MOT files leave the pixel base open, not uav123" in err


# -- 6. CVAT keyframes -----------------------------------------------------------------------
def test_one_reviewed_cvat_box_imports_as_one_box_not_a_track_of_keyframes(tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "src", n=40)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("drone", reviewer="ann")
        s.set_box(t, 5, boxes[5], reviewer="ann")
    xml = tmp_path / "a.xml"
    assert run("export", root, "-f", "cvat", "-o", xml, "--only-reviewed")[0] == 0
    fresh, _ = make_session(tmp_path / "fresh", n=40)
    code, out, err = run("import", fresh, xml)
    assert code == 0, err
    assert "1 boxes imported (34 interpolated boxes as proposals), 5 frames absent" in out
    with Session.open(fresh, read_only=True) as f:
        tid = f.tracks()[0].track_id
        labs = f.labels(tid)
        assert [lab.frame for lab in labs if lab.source is BoxSource.IMPORTED and lab.box] == [5]
        assert all(lab.source in (BoxSource.PROPOSAL, BoxSource.INTERPOLATED) for lab in labs[6:])
    skip, _ = make_session(tmp_path / "skip", n=40)
    code, out, err = run("import", skip, xml, "--interpolated", "skip")
    assert code == 0 and "1 boxes imported, 5 frames absent" in out, err
    with Session.open(skip, read_only=True) as f:
        assert all(lab.source is BoxSource.NONE for lab in f.labels(f.tracks()[0].track_id)[6:])


# -- 7. CVAT for images -----------------------------------------------------------------------
CVAT_IMAGES = """<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta><task><size>6</size><mode>annotation</mode><labels><label><name>car</name></label></labels>
  <original_size><width>640</width><height>360</height></original_size></task></meta>
  <image id="0" name="frame_000000.png" width="640" height="360">
    <box label="car" occluded="0" source="manual" xtl="10" ytl="40" xbr="40" ybr="60" z_order="0"></box>
    <box label="car" occluded="1" source="manual" xtl="300" ytl="40" xbr="330" ybr="60" z_order="0"></box>
  </image>
  <image id="1" name="frame_000001.png" width="640" height="360">
    <box label="car" occluded="0" source="manual" xtl="303" ytl="40" xbr="333" ybr="60" z_order="0"></box>
    <box label="car" occluded="0" source="manual" xtl="13" ytl="40" xbr="43" ybr="60" z_order="0"></box>
  </image>
  <image id="2" name="frame_000002.png" width="640" height="360">
  </image>
</annotations>
"""


def test_cvat_for_images_reads_and_links_two_objects_of_one_label(tmp_path: Path) -> None:
    p = tmp_path / "annotations.xml"
    p.write_text(CVAT_IMAGES)
    assert detect_format(p) == "cvat_images" and detect_format(tmp_path) == "cvat_images"
    a, b = read_tracks(None, p, INFO).tracks
    assert [lab.box.x if lab.box else None for lab in a.labels] == [10, 13, None, None, None, None]
    assert [lab.box.x if lab.box else None for lab in b.labels] == [300, 303, None, None, None, None]
    assert [kind(lab) for lab in b.labels] == [O, P, A, None, None, None], "image without boxes: absent"


def test_cvat_images_export_reads_back(tmp_path: Path) -> None:
    tracks = [track(1, "drone", 10.0, [P, O, A, P, V, P])]
    export_tracks(tracks, INFO, "cvat_images", tmp_path / "a.xml")
    text = (tmp_path / "a.xml").read_text()
    assert '<image id="1" name="frame_000001.jpg" width="640" height="360">' in text
    assert "<mode>annotation</mode>" in text
    (t,) = read_tracks(None, tmp_path / "a.xml", INFO).tracks
    assert [kind(lab) for lab in t.labels] == [P, O, A, P, A, P]


# -- 8. untracked data -------------------------------------------------------------------------
def test_two_objects_of_one_class_without_ids_import_as_two_tracks(tmp_path: Path) -> None:
    tracks = [track(1, "car", 10.0), track(2, "car", 300.0, [P, P, A, P, P, P])]
    export_tracks(tracks, INFO, "yolo", tmp_path / "y")
    got = read_tracks("yolo", tmp_path / "y", INFO).tracks
    assert len(got) == 2 and [kind(lab) for lab in got[1].labels] == [P, P, A, P, P, P]
    assert max(abs(p - q) for p, q in zip(got[1].labels[3].box.as_tuple(), tracks[1].labels[3].box.as_tuple())) < 1e-4
    # COCO without track ids, MOT with id -1: the same.
    export_tracks(tracks, INFO, "coco", tmp_path / "c.json")
    doc = json.loads((tmp_path / "c.json").read_text())
    for a in doc["annotations"]:
        del a["track_id"], a["attributes"]["track_id"]
    (tmp_path / "c.json").write_text(json.dumps(doc))
    assert [[kind(lab) for lab in t.labels] for t in read_tracks("coco", tmp_path / "c.json", INFO).tracks] == [
        [P] * 6, [P, P, A, P, P, P]]
    export_tracks(tracks, INFO, "mot", tmp_path / "m")
    gt = tmp_path / "m" / "gt" / "gt.txt"
    gt.write_text("".join(",".join([r.split(",")[0], "-1", *r.split(",")[2:]]) + "\n" for r in gt.read_text().splitlines()))
    got = read_tracks("mot", tmp_path / "m", INFO).tracks
    assert [lab.box.x + 1 if lab.box else None for lab in got[1].labels] == [301.0, 304.0, None, 310.0, 313.0, 316.0]


def test_linking_threshold_and_gap() -> None:
    b = Box(0, 0, 10, 10)
    far = Box(5, 0, 10, 10)  # IoU 1/3 with b
    dets = {0: [(b, P), (Box(100, 0, 10, 10), P)], 1: [(far, P), (Box(100, 0, 10, 10), P)]}
    assert len(link_boxes(dets, 0.5)) == 3, "IoU 0.33 < 0.5: a new track"
    assert len(link_boxes(dets, 0.3)) == 2
    gap = {0: [(b, P), (Box(100, 0, 10, 10), P)], 7: [(b, P), (Box(100, 0, 10, 10), P)]}
    assert len(link_boxes(gap, 0.5)) == 4, "more than 5 frames apart: not the same object"


# -- 9. datumaro's own format ------------------------------------------------------------------
def test_datumaro_is_not_mistaken_for_coco(tmp_path: Path) -> None:
    tracks = [track(1, "drone", 10.0, [P, O, A, P, P, P])]
    export_tracks(tracks, INFO, "datumaro", tmp_path / "dm")
    assert detect_format(tmp_path / "dm") == "datumaro"
    assert detect_format(tmp_path / "dm" / "annotations" / "default.json") == "datumaro"
    export_tracks(tracks, INFO, "coco", tmp_path / "c.json")
    assert detect_format(tmp_path / "c.json") == "coco"
    doc = json.loads((tmp_path / "dm" / "annotations" / "default.json").read_text())
    assert doc["dm_format_version"] == "1.0" and doc["items"][1]["attr"] == {"frame": 1}
    assert doc["items"][1]["annotations"][0]["attributes"]["occluded"] is True
    (t,) = read_tracks(None, tmp_path / "dm", INFO).tracks
    assert [kind(lab) for lab in t.labels] == [P, O, A, P, P, P]


# -- 10. YOLO data.yaml as Ultralytics resolves it ---------------------------------------------
def ultralytics_images(yaml_path: Path, key: str) -> list[Path]:
    """Ultralytics' check_det_dataset: no ``path`` -> the yaml's folder; a ``.txt`` split
    lists images, ``./`` relative to the list's folder."""
    data = yaml.safe_load(yaml_path.read_text())
    root = Path(data["path"]) if data.get("path") else yaml_path.parent
    split = root / data[key]
    lines = [ln.strip() for ln in split.read_text().splitlines() if ln.strip()]
    return [split.parent / ln[2:] if ln.startswith("./") else Path(ln) for ln in lines]


def test_yolo_yaml_resolves_against_its_folder_with_a_held_out_block(tmp_path: Path) -> None:
    n = 10
    info = SequenceInfo(640, 360, 30.0, n, "x", "seq")
    t = LabelTrack(1, "drone", [FrameLabel(i, Box(10 + i, 20, 30, 20), P, BoxSource.CORRECTED) for i in range(n)])
    out = tmp_path / "y"
    export_tracks([t], info, "yolo", out, frames=lambda i: b"jpeg%d" % i)
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert "path" not in data, "path: . is resolved against Ultralytics' datasets dir, not the yaml's"
    train, val = ultralytics_images(out / "data.yaml", "train"), ultralytics_images(out / "data.yaml", "val")
    assert not set(train) & set(val) and len(val) == 2 and len(train) == 8
    assert [p.name for p in val] == ["frame_000008.jpg", "frame_000009.jpg"], "the last frames, one block"
    for img in train + val:  # Ultralytics pairs image and label by /images/ -> /labels/
        label = Path(str(img).replace("/images/", "/labels/")).with_suffix(".txt")
        i = int(img.stem.split("_")[1])
        assert img.read_bytes() == b"jpeg%d" % i
        cx = float(label.read_text().split()[1]) * 640
        assert cx == pytest.approx(10 + i + 15)
    export_tracks([t], info, "yolo", tmp_path / "one", val_fraction=0.0)
    text = (tmp_path / "one" / "data.yaml").read_text()
    assert "one split: no frames held out" in text and yaml.safe_load(text)["val"] == "train.txt"


# -- 11. what a format drops is said ------------------------------------------------------------
def test_export_warns_of_each_state_the_format_drops(tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "s", n=8)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("drone", reviewer="ann")
        for i in range(8):
            s.set_box(t, i, boxes[i], reviewer="ann")
        s.set_state(t, 2, FrameState.OCCLUDED, reviewer="ann")
        s.set_state(t, 3, FrameState.OCCLUDED, reviewer="ann")
        s.set_state(t, 5, FrameState.OUT_OF_VIEW, reviewer="ann")
    code, _, err = run("export", root, "-f", "otb", "-o", tmp_path / "o")
    assert code == 0
    assert ("warning: otb cannot say every state: 2 occluded frames written as plain boxes (present); "
            "1 out-of-view frame written as absent") in err  # fmt: skip
    code, _, err = run("export", root, "-f", "lasot", "-o", tmp_path / "drone-1")
    assert "2 occluded frames written as plain boxes" in err and "out-of-view" not in err
    code, _, err = run("export", root, "-f", "got10k", "-o", tmp_path / "g")
    assert "occluded" not in err and "1 out-of-view frame written as absent" in err


# -- 13. frames with COCO and CVAT ---------------------------------------------------------------
def test_coco_and_cvat_with_frames_write_a_folder_with_images(tmp_path: Path) -> None:
    t = track(1, "drone", 10.0, [P, O, A, P, P, P])
    jpeg = lambda i: b"\xff\xd8%d\xff\xd9" % i  # noqa: E731
    export_tracks([t], INFO, "coco", tmp_path / "c", frames=jpeg)
    doc = json.loads((tmp_path / "c" / "annotations" / "instances_default.json").read_text())
    for im in doc["images"]:
        assert (tmp_path / "c" / "images" / im["file_name"]).read_bytes() == jpeg(im["frame_index"])
    assert detect_format(tmp_path / "c") == "coco"
    assert len(read_tracks(None, tmp_path / "c", INFO).tracks) == 1
    export_tracks([t], INFO, "cvat", tmp_path / "cv", frames=jpeg)
    assert sorted(p.name for p in (tmp_path / "cv" / "images").iterdir()) == [f"frame_{i:06d}.jpg" for i in range(6)]
    assert all((tmp_path / "cv" / "images" / f"frame_{i:06d}.jpg").read_bytes() == jpeg(i) for i in range(6))
    assert detect_format(tmp_path / "cv") == "cvat"
    export_tracks([t], INFO, "cvat_images", tmp_path / "v", frames=jpeg)
    assert (tmp_path / "v" / "images" / "frame_000003.jpg").read_bytes() == jpeg(3)
    assert 'name="frame_000003.jpg" width="640" height="360"' in (tmp_path / "v" / "annotations.xml").read_text()


# -- 14. no local paths in shared files; import messages count boxes ------------------------------
def test_no_local_path_in_coco_or_got10k(tmp_path: Path) -> None:
    export_tracks([track(1, "drone", 10.0)], INFO, "coco", tmp_path / "c.json")
    export_tracks([track(1, "drone", 10.0)], INFO, "got10k", tmp_path / "GOT-10k_Val_000001")
    for p in (tmp_path / "c.json", tmp_path / "GOT-10k_Val_000001" / "meta_info.ini"):
        assert "/home/ann" not in p.read_text() and "flight-7" not in p.read_text()
    assert json.loads((tmp_path / "c.json").read_text())["info"]["url"] == ""


def test_got10k_list_txt_names_the_sequence_and_keeps_the_others(tmp_path: Path) -> None:
    (tmp_path / "list.txt").write_text("GOT-10k_Val_000009\n")
    export_tracks([track(1, "drone", 10.0)], INFO, "got10k", tmp_path / "GOT-10k_Val_000001")
    export_tracks([track(1, "drone", 10.0)], INFO, "got10k", tmp_path / "GOT-10k_Val_000001", force=True)
    assert (tmp_path / "list.txt").read_text() == "GOT-10k_Val_000009\nGOT-10k_Val_000001\n"
    # Outside a split folder (and with no list.txt there) nothing beside the sequence is written.
    (tmp_path / "elsewhere").mkdir()
    export_tracks([track(1, "drone", 10.0)], INFO, "got10k", tmp_path / "elsewhere" / "seq")
    assert sorted(p.name for p in (tmp_path / "elsewhere").iterdir()) == ["seq"]


def test_import_message_counts_boxes_not_frames(tmp_path: Path) -> None:
    fresh, _ = make_session(tmp_path / "s", n=6)
    p = tmp_path / "g.txt"
    p.write_text("11,41,30,20\nNaN,NaN,NaN,NaN\n11,41,30,20\n11,41,30,20\nNaN,NaN,NaN,NaN\n11,41,30,20\n")
    code, out, err = run("import", fresh, p, "-f", "uav123")
    assert code == 0 and "track 1 (object): 4 boxes imported, 2 frames absent from" in out, err


# -- issue 13 item 10: absurd boxes ---------------------------------------------------------------
@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_export_refuses_absurd_boxes(fmt: str, tmp_path: Path) -> None:
    t = track(1, "drone", 10.0)
    labs = list(t.labels)
    labs[3] = FrameLabel(3, Box(1, 1, 1e200, 1e200), P, BoxSource.CORRECTED)
    with pytest.raises(InputError, match=r"track 1 \(drone\), frame 3: box 1,1,1e\+200,1e\+200 is not a box"):
        export_tracks([LabelTrack(1, "drone", labs)], INFO, fmt, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_export_and_import_refuse_absurd_boxes_in_one_line(tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "s", n=6)
    with Session.create(root, autosave_s=None) as s:
        w, h = s.info.width, s.info.height
        t = s.add_track("drone", reviewer="ann")
        s.set_box(t, 0, boxes[0], reviewer="ann")
        s.import_labels(t, [FrameLabel(2, Box(1, 1, 1e200, 1e200), P, BoxSource.IMPORTED)])
    code, _, err = run("export", root, "-f", "coco", "-o", tmp_path / "c.json")
    assert code != 0 and err.count("\n") == 1 and err.startswith("Error: cannot export: track 1 (drone), frame 2")
    assert not (tmp_path / "c.json").exists()
    bad = tmp_path / "bad.txt"
    bad.write_text("1,1,10,10\n1,1,1e200,1e200\n" + "1,1,10,10\n" * 4)
    fresh, _ = make_session(tmp_path / "f", n=6)
    code, _, err = run("import", fresh, bad, "-f", "uav123")
    assert code != 0 and err.startswith(f"Error: {bad}: cannot import: track 1 (object), frame 1") and "Traceback" not in err
    with Session.open(fresh, read_only=True) as f:
        assert f.tracks() == []
    assert math.isinf(1e200 * 1e200), "why: COCO's area would be Infinity"


# -- import --as proposals ---------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["mot", "coco", "uav123", "yolo"])
def test_import_as_proposals_is_tracker_output_to_review(fmt: str, tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "s", n=6)
    with Session.create(root, autosave_s=None) as s:
        info = s.info
        t = s.add_track("drone", reviewer="ann")
        s.set_box(t, 0, boxes[0], reviewer="ann")
    out_trk = LabelTrack(1, "drone", [FrameLabel(i, Box(b.x + 1, b.y, b.w, b.h), P, BoxSource.PROPOSAL) for i, b in enumerate(boxes)])
    out = tmp_path / ("o.json" if fmt == "coco" else ("o.txt" if fmt == "uav123" else "o"))
    export_tracks([out_trk], info, fmt, out)
    code, stdout, err = run("import", root, out, "-f", fmt, "--track", "1", "--as", "proposals")
    assert code == 0 and "track 1 (drone): 6 boxes imported as proposals" in stdout, err
    with Session.open(root, read_only=True) as s:
        labs = s.labels(1)
        assert labs[0].source is BoxSource.CORRECTED and labs[0].box == boxes[0], "a reviewer's keyframe stays"
        assert all(lab.source is BoxSource.PROPOSAL for lab in labs[1:])
        assert max(abs(p - q) for p, q in zip(labs[3].box.as_tuple(), (boxes[3].x + 1, boxes[3].y, boxes[3].w, boxes[3].h))) < 1e-3
        assert s.keyframes(1) == [0], "proposals are not ground truth"


def test_cli_label_map_file_val_fraction_and_link_iou(tmp_path: Path) -> None:
    root, boxes = make_session(tmp_path / "s", n=6)
    with Session.create(root, autosave_s=None) as s:
        for label, dx in (("car", 0.0), ("car", 60.0)):
            t = s.add_track(label, reviewer="ann")
            for i in range(6):
                b = boxes[i]
                s.set_box(t, i, Box(min(b.x + dx, 100.0), b.y, 20.0, 20.0), reviewer="ann")
    lm = tmp_path / "classes.txt"
    lm.write_text("car=4\n")
    code, _, err = run("export", root, "-f", "yolo", "-o", tmp_path / "y", "--label-map", lm, "--val-fraction", "0.5")
    assert code == 0, err
    assert (tmp_path / "y" / "labels" / "frame_000000.txt").read_text().startswith("4 ")
    assert len((tmp_path / "y" / "val.txt").read_text().splitlines()) == 3
    code, _, err = run("export", root, "-f", "mot", "-o", tmp_path / "m", "--val-fraction", "0.5")
    assert code != 0 and "Error: --val-fraction: only the yolo format has a train/val split" in err
    code, _, err = run("export", root, "-f", "coco", "-o", tmp_path / "c.json", "--label-map", tmp_path / "nope")
    assert code != 0 and "no such file, and not NAME=ID" in err
    fresh, _ = make_session(tmp_path / "f", n=6)
    code, out, err = run("import", fresh, tmp_path / "y", "-f", "yolo")
    assert code == 0 and out.count("boxes imported") == 2, (out, err)
    code, _, err = run("import", fresh, tmp_path / "y", "-f", "yolo", "--link-iou", "0")
    assert code != 0 and "--link-iou" in err
