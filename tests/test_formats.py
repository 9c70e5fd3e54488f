"""Ground-truth formats: round trips, each toolkit's quirks, hand-written samples, bad files.

The samples under ``tests/data/formats/`` were written by hand after each toolkit's docs and
code (CVAT's exporters, MOTChallenge devkit, GOT-10k/LaSOT toolkits, Ultralytics); they all
describe one 8-frame 640x360 sequence whose drone is at 0-based (100, 50, 40, 30) on frame 0.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drotrack_annotate.errors import InputError
from drotrack_annotate.export import FORMATS, detect_format, export_tracks, read_tracks, select_tracks, spec
from drotrack_annotate.formats import LabelTrack, kind
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

from conftest import REPO

DATA = REPO / "tests" / "data" / "formats"
INFO8 = SequenceInfo(640, 360, 30.0, 8, "sample", "drone")
P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW
#: Text formats write 4 decimals (5e-5 px); YOLO 8 normalised decimals (< 1e-5 px here).
TOL = 1e-4


def out_path(tmp: Path, fmt: str) -> Path:
    if fmt == "lasot":
        return tmp / "drone-1"  # LaSOT names a sequence <class>-<n>: the class comes back
    return tmp / f"{fmt}_out{FORMATS[fmt].suffix}"


def mixed_track(track_id: int = 1, label: str = "drone", n: int = 12, x0: float = 100.25) -> LabelTrack:
    """Every state and source, sub-pixel boxes, one box touching the frame's corner."""
    labs = []
    for i in range(n):
        box = Box(x0 + 3.1234 * i, 50.5 + 1.75 * i, 40.125, 30.0 + i / 8)
        state, src = [(P, BoxSource.CORRECTED), (O, BoxSource.PROPOSAL), (P, BoxSource.ACCEPTED),
                      (A, BoxSource.CORRECTED), (V, BoxSource.IMPORTED), (P, BoxSource.INTERPOLATED)][i % 6]  # fmt: skip
        labs.append(FrameLabel(i, None if state in (A, V) else box, state, src))
    labs[0] = FrameLabel(0, Box(0.0, 0.0, 40.0, 30.0), P, BoxSource.CORRECTED)
    return LabelTrack(track_id, label, labs)


def info_for(n: int) -> SequenceInfo:
    return SequenceInfo(640, 360, 25.0, n, "test", "seq")


def assert_round_trip(fmt: str, sent: list[LabelTrack], got: list[LabelTrack]) -> None:
    keeps = FORMATS[fmt].keeps
    assert len(got) == len(sent)
    for s, g in zip(sent, got):
        assert len(g.labels) == len(s.labels)
        for a, b in zip(s.labels, g.labels):
            want = keeps[kind(a)]
            assert kind(b) == want, f"{fmt} frame {a.frame}: {kind(a)} -> {kind(b)}, want {want}"
            if want in (P, O):
                assert a.box is not None and b.box is not None
                assert max(abs(p - q) for p, q in zip(a.box.as_tuple(), b.box.as_tuple())) < TOL, (fmt, a, b)


# -- round trips ---------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_round_trip_every_state(fmt: str, tmp_path: Path) -> None:
    t = mixed_track()
    info = info_for(len(t.labels))
    out = out_path(tmp_path, fmt)
    export_tracks([t], info, fmt, out)
    got = read_tracks(fmt, out, info)
    assert_round_trip(fmt, [t], list(got.tracks))
    if FORMATS[fmt].multi_track or fmt in ("got10k", "lasot"):
        assert got.tracks[0].label == "drone", "the label survives formats that carry one"
    assert detect_format(out) in (fmt, "otb" if fmt == "dtb70" else fmt)


def with_classes(fmt: str, names: list[str]) -> dict:
    """The label map that keeps ``names`` apart, in this order, where the format has class ids."""
    return {"label_map": {n: k + 1 for k, n in enumerate(names)}} if fmt in ("mot", "coco", "yolo") else {}


@pytest.mark.parametrize("fmt", [f for f, s in FORMATS.items() if s.multi_track])
def test_round_trip_several_tracks(fmt: str, tmp_path: Path) -> None:
    tracks = [mixed_track(1, "drone"), mixed_track(4, "bird", x0=300.5)]
    info = info_for(12)
    out = out_path(tmp_path, fmt)
    export_tracks(tracks, info, fmt, out, **with_classes(fmt, ["drone", "bird"]))
    got = list(read_tracks(fmt, out, info).tracks)
    if fmt in ("cvat_images", "voc"):  # no class ids, no track ids: one track per label, in name order
        tracks = tracks[::-1]
    assert [t.label for t in got] == [t.label for t in tracks]
    if fmt not in ("yolo", "cvat_images", "voc"):  # no track ids: classes become tracks 1, 2
        assert [t.track_id for t in got] == [1, 4]
    assert_round_trip(fmt, tracks, got)


def test_one_object_formats_need_a_track_choice() -> None:
    tracks = [mixed_track(1, "drone"), mixed_track(3, "bird")]
    for fmt in ("uav123", "otb", "got10k", "lasot"):
        with pytest.raises(InputError, match=r"holds one object.*--track.*1 \(drone\), 3 \(bird\)"):
            select_tracks(tracks, spec(fmt), None)
        assert [t.track_id for t in select_tracks(tracks, spec(fmt), 3)] == [3]
    with pytest.raises(InputError, match="no track 7"):
        select_tracks(tracks, spec("mot"), 7)


# -- property: export -> import is the identity up to what the format can say -------------
def _labels(draw: st.DrawFn, n: int, unknown_ok: bool) -> list[FrameLabel]:
    states = [P, O, A, V] + ([None] if unknown_ok else [])
    out = []
    for i in range(n):
        s = draw(st.sampled_from(states))
        if s is None:
            out.append(FrameLabel(i, None, P, BoxSource.NONE))
            continue
        x = draw(st.floats(0, 600, allow_nan=False))
        y = draw(st.floats(0, 320, allow_nan=False))
        w = draw(st.floats(0.5, 640 - x, allow_nan=False))
        h = draw(st.floats(0.5, 360 - y, allow_nan=False))
        box = None if s in (A, V) else Box(x, y, w, h)
        out.append(FrameLabel(i, box, s, draw(st.sampled_from(list(BoxSource)))))
    return out


@st.composite
def tracks_strategy(draw: st.DrawFn, fmt: str) -> list[LabelTrack]:
    n = draw(st.integers(1, 9))
    k = draw(st.integers(1, 3)) if FORMATS[fmt].multi_track else 1
    # CVAT reads a frame left out as CVAT shows it (interpolated): tested in its own test.
    unknown_ok = fmt != "cvat"
    return [LabelTrack(i + 1, f"class{i}", _labels(draw, n, unknown_ok)) for i in range(k)]


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_property_export_import_identity(fmt: str, data: st.DataObject, tmp_path_factory: pytest.TempPathFactory) -> None:
    tracks = data.draw(tracks_strategy(fmt))
    n = len(tracks[0].labels)
    # A frame no track knows anything of has no COCO image / YOLO file: the reader then cannot
    # tell absent from unknown for another track on a frame that others left unknown.
    if fmt in ("coco", "yolo", "cvat_images", "datumaro", "voc") and len(tracks) > 1:
        tracks = [LabelTrack(t.track_id, t.label, [lab if kind(lab) is not None else FrameLabel(lab.frame, None, A, BoxSource.CORRECTED) for lab in t.labels]) for t in tracks]
    events = ("mot", "cvat", "cvat_images", "coco", "yolo", "datumaro", "voc")
    if not any(kind(lab) in (P, O) for t in tracks for lab in t.labels) and fmt in events:
        return  # an empty file is refused on import ("no boxes"), tested elsewhere
    info = SequenceInfo(640, 360, 30.0, n, "prop", "prop")
    out = out_path(tmp_path_factory.mktemp(fmt), fmt)
    export_tracks(tracks, info, fmt, out, **with_classes(fmt, [t.label for t in tracks]))
    got = list(read_tracks(fmt, out, info).tracks)
    if fmt in events:
        # Tracks without a single box leave no trace in event formats.
        tracks = [t for t in tracks if any(kind(lab) in (P, O) for lab in t.labels)]
    assert_round_trip(fmt, tracks, got)


# -- each toolkit's quirks -----------------------------------------------------------------
def test_uav123_nan_rows_and_one_based(tmp_path: Path) -> None:
    t = LabelTrack(1, "x", [FrameLabel(0, Box(0, 0, 10, 20)), FrameLabel(1, None, A), FrameLabel(2, None, V)])
    out = tmp_path / "seq.txt"
    export_tracks([t], info_for(3), "uav123", out)
    assert out.read_text() == "1,1,10,20\nNaN,NaN,NaN,NaN\nNaN,NaN,NaN,NaN\n"


def test_otb_folder_with_frames_copies_jpegs_and_keeps_other_files(tmp_path: Path) -> None:
    t = mixed_track(n=3)
    jpegs = {i: b"\xff\xd8fake-jpeg-%d\xff\xd9" % i for i in range(3)}
    out = tmp_path / "Seq"
    export_tracks([t], info_for(3), "otb", out, frames=jpegs.__getitem__)
    assert (out / "groundtruth_rect.txt").read_text().splitlines()[0] == "1,1,40,30"
    # OTB-100's names (vot-toolkit's OTB loader asks for img/%04d.jpg); DTB70's have 5 digits.
    assert sorted(p.name for p in (out / "img").iterdir()) == ["0001.jpg", "0002.jpg", "0003.jpg"]
    assert (out / "img" / "0002.jpg").read_bytes() == jpegs[1]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"groundtruth_rect.txt: already exists \(use --force"):
        export_tracks([t], info_for(3), "otb", out)
    export_tracks([t], info_for(3), "otb", out, force=True)  # no frames this time
    assert (out / "notes.txt").read_text() == "mine", "files the format does not write stay"
    assert (out / "img" / "0003.jpg").exists(), "img/ is left alone when frames are not written"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")], "no temporary left behind"


def test_got10k_cover_levels_and_label_files(tmp_path: Path) -> None:
    boxes = [Box(10, 10, 20, 20), Box(10, 10, 20, 20), None, None, Box(630, 10, 20, 20)]
    states = [P, O, A, V, P]
    t = LabelTrack(1, "drone", [FrameLabel(i, b, s) for i, (b, s) in enumerate(zip(boxes, states))])
    out = tmp_path / "GOT-10k_Train_000001"
    export_tracks([t], info_for(5), "got10k", out)
    assert (out / "cover.label").read_text().split() == ["8", "4", "0", "0", "8"]
    assert (out / "absence.label").read_text().split() == ["0", "0", "1", "1", "0"]
    assert (out / "cut_by_image.label").read_text().split() == ["0", "0", "0", "0", "1"]
    assert (out / "groundtruth.txt").read_text().splitlines()[2] == "0,0,0,0"
    # The GOT-10k toolkit's own parser: first line dropped, the rest split on ': '.
    meta = dict(line.split(": ") for line in (out / "meta_info.ini").read_text().strip().split("\n")[1:])
    assert meta["object_class"] == "drone" and meta["resolution"] == "(640, 360)"


def test_got10k_test_split_first_frame_only(tmp_path: Path) -> None:
    seq = tmp_path / "GOT-10k_Test_000001"
    seq.mkdir()
    (seq / "groundtruth.txt").write_text("11.0000,21.0000,30.0000,40.0000\n")
    (t,) = read_tracks("got10k", seq, info_for(5)).tracks
    assert t.labels[0].box == Box(10, 20, 30, 40) and kind(t.labels[0]) is P
    assert all(kind(lab) is None for lab in t.labels[1:])


def test_lasot_flags_are_one_comma_separated_line(tmp_path: Path) -> None:
    t = LabelTrack(1, "drone", [FrameLabel(0, Box(1, 1, 5, 5)), FrameLabel(1, None, A), FrameLabel(2, None, V), FrameLabel(3, Box(1, 1, 5, 5), O)])
    out = tmp_path / "drone-1"
    export_tracks([t], info_for(4), "lasot", out)
    assert (out / "full_occlusion.txt").read_text() == "0,1,0,0\n"
    assert (out / "out_of_view.txt").read_text() == "0,0,1,0\n"
    assert read_tracks("lasot", out, info_for(4)).tracks[0].label == "drone"


def test_mot_one_based_frames_and_pixels(tmp_path: Path) -> None:
    t = LabelTrack(7, "drone", [FrameLabel(0, None, A), FrameLabel(1, Box(0, 0, 10, 20), O), FrameLabel(2, Box(5.5, 6, 10, 20))])
    out = tmp_path / "MOT-01"
    export_tracks([t], info_for(3), "mot", out)
    assert (out / "gt" / "gt.txt").read_text() == "2,7,1,1,10,20,1,1,0.5\n3,7,6.5,7,10,20,1,1,1\n"
    assert (out / "gt" / "labels.txt").read_text() == "drone\n"
    ini = (out / "seqinfo.ini").read_text()
    assert "seqLength=3" in ini and "imWidth=640" in ini and "imHeight=360" in ini


def test_cvat_zero_based_frames_keyframes_and_outside(tmp_path: Path) -> None:
    labs = [FrameLabel(0, None, A), FrameLabel(1, Box(10, 20, 30, 40), P, BoxSource.CORRECTED),
            FrameLabel(2, Box(12, 20, 30, 40), O, BoxSource.PROPOSAL), FrameLabel(3, None, V, BoxSource.CORRECTED),
            FrameLabel(4, None, A), FrameLabel(5, Box(20, 20, 30, 40), P, BoxSource.PROPOSAL)]  # fmt: skip
    out = tmp_path / "a.xml"
    export_tracks([LabelTrack(0, "drone", labs)], info_for(6), "cvat", out)
    text = out.read_text()
    assert '<box frame="1" keyframe="1" outside="0" occluded="0" xtl="10" ytl="20" xbr="40" ybr="60"' in text
    assert '<box frame="2" keyframe="0" outside="0" occluded="1" xtl="12"' in text, "proposals: keyframe=0"
    assert '<box frame="3" keyframe="1" outside="1" occluded="0" xtl="12"' in text, "outside at the last box"
    assert '<box frame="0"' not in text and '<box frame="4"' not in text
    assert '<box frame="5" keyframe="1"' in text, "a segment after outside starts with a keyframe"
    assert "<stop_frame>5</stop_frame>" in text and "<width>640</width>" in text


def test_cvat_reader_interpolates_gaps_and_holds_the_last_box(tmp_path: Path) -> None:
    labs = [FrameLabel(0, Box(0, 0, 10, 10), P, BoxSource.CORRECTED), FrameLabel(1, None), FrameLabel(2, None),
            FrameLabel(3, Box(30, 0, 10, 10), P, BoxSource.CORRECTED), FrameLabel(4, None)]  # fmt: skip
    out = tmp_path / "a.xml"
    export_tracks([LabelTrack(0, "d", labs)], info_for(5), "cvat", out, reviewed_only=True)
    (t,) = read_tracks("cvat", out, info_for(5)).tracks
    assert [lab.box.x for lab in t.labels] == [0, 10, 20, 30, 30]  # type: ignore[union-attr]
    assert [lab.source for lab in t.labels] == [BoxSource.IMPORTED, BoxSource.INTERPOLATED, BoxSource.INTERPOLATED, BoxSource.IMPORTED, BoxSource.INTERPOLATED]


def test_yolo_normalised_clipped_and_empty_files(tmp_path: Path) -> None:
    t = LabelTrack(1, "drone", [FrameLabel(0, Box(64, 36, 64, 36)), FrameLabel(1, None, A), FrameLabel(2, Box(600, 340, 80, 40)), FrameLabel(3, None)])
    out = tmp_path / "yolo"
    export_tracks([t], info_for(4), "yolo", out)
    assert (out / "labels" / "frame_000000.txt").read_text() == "0 0.15 0.15 0.1 0.1\n"
    assert (out / "labels" / "frame_000001.txt").read_text() == "", "absent: an empty file (a negative)"
    # Clipped to the frame (Ultralytics drops labels outside 0..1): x 600..640, y 340..360.
    assert (out / "labels" / "frame_000002.txt").read_text() == "0 0.96875 0.97222222 0.0625 0.05555556\n"
    assert not (out / "labels" / "frame_000003.txt").exists(), "unknown: no file"
    assert "names:\n  0: drone\n" in (out / "data.yaml").read_text()


def test_coco_fields(tmp_path: Path) -> None:
    t = LabelTrack(3, "drone", [FrameLabel(0, Box(1.5, 2.5, 10, 20), O, BoxSource.CORRECTED), FrameLabel(1, None, A), FrameLabel(2, None)])
    out = tmp_path / "c.json"
    export_tracks([t], info_for(3), "coco", out)
    doc = json.loads(out.read_text())
    assert doc["categories"] == [{"id": 1, "name": "drone", "supercategory": ""}]
    assert [im["file_name"] for im in doc["images"]] == ["frame_000000.jpg", "frame_000001.jpg"]
    (a,) = doc["annotations"]
    assert a["bbox"] == [1.5, 2.5, 10, 20] and a["area"] == 200 and a["iscrowd"] == 0
    assert a["track_id"] == 3 and a["attributes"] == {"occluded": True, "track_id": 3, "keyframe": True}


def test_only_reviewed(tmp_path: Path) -> None:
    t = mixed_track(n=6)  # sources: corrected, proposal, accepted, corrected, imported, interpolated
    s = export_tracks([t], info_for(6), "mot", tmp_path / "m", reviewed_only=True)
    assert s.unreviewed == ((1, 2),) and s.unreviewed_total == 2 and s.left_out == 2
    rows = (tmp_path / "m" / "gt" / "gt.txt").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [1, 3], "proposal (2) and interpolated (6) rows left out"
    s = export_tracks([t], info_for(6), "uav123", tmp_path / "u.txt", reviewed_only=True)
    assert (tmp_path / "u.txt").read_text().splitlines()[1] == "NaN,NaN,NaN,NaN"


# -- hand-written samples, as each tool writes them ----------------------------------------
def _xs(t: LabelTrack) -> list[float | None]:
    return [lab.box.x if kind(lab) in (P, O) and lab.box else None for lab in t.labels]


def _states(t: LabelTrack) -> list[FrameState | None]:
    return [kind(lab) for lab in t.labels]


def test_sample_uav123() -> None:
    (t,) = read_tracks(None, DATA / "uav123" / "drone2.txt", INFO8).tracks
    assert t.labels[0].box == Box(100, 50, 40, 30)
    assert _states(t) == [P, P, P, A, A, P, P, P]


def test_sample_otb_tabs_and_two_targets() -> None:
    (t,) = read_tracks("otb", DATA / "otb" / "Car4", INFO8).tracks
    assert t.labels[0].box == Box(100, 50, 40, 30) and t.labels[7].box == Box(114, 57, 42, 31)
    a, b = read_tracks(None, DATA / "otb" / "Jogging", INFO8).tracks
    assert (a.track_id, b.track_id) == (1, 2) and b.labels[0].box == Box(300, 150, 20, 50)


def test_sample_got10k() -> None:
    r = read_tracks(None, DATA / "got10k" / "GOT-10k_Val_000001", INFO8)
    (t,) = r.tracks
    assert t.label == "drone" and t.labels[0].box == Box(100, 50, 40, 30)
    assert _states(t) == [P, P, O, O, A, A, O, P]
    assert r.info is not None and (r.info.width, r.info.height, r.info.fps) == (640, 360, 10.0)


def test_sample_lasot() -> None:
    (t,) = read_tracks(None, DATA / "lasot" / "drone-2", INFO8).tracks
    assert t.label == "drone" and t.labels[5].box == Box(110, 55, 42, 31)
    assert _states(t) == [P, P, P, A, A, P, V, V]


def test_sample_mot() -> None:
    r = read_tracks(None, DATA / "mot" / "DRONE-01", INFO8)
    a, b, c = r.tracks
    assert (a.label, c.label) == ("pedestrian", "car"), "MOT17 class names without labels.txt"
    # MOT17 annotates fully hidden people with visibility 0: a box, occluded (not absent).
    assert _states(a) == [P, O, O, A, P, O, A, A], "visibility 0.8/0.45/0 occluded, no row absent"
    assert a.labels[5].box == Box(110, 55, 40, 30)
    assert a.labels[4].box == Box(108, 54, 40, 30)
    assert _xs(b)[:2] == [300, 301] and c.labels[0].box == Box(500, 10, 60, 40)
    assert r.info is not None and r.info.frame_count == 8


def test_sample_cvat_video() -> None:
    drone, bird = read_tracks(None, DATA / "cvat" / "annotations.xml", INFO8).tracks  # polygon track skipped
    assert (drone.track_id, drone.label, bird.label) == (0, "drone", "bird")
    assert drone.labels[0].box == Box(100, 50, 40, 30)
    assert _states(drone) == [P, P, P, O, A, A, P, P]
    assert drone.labels[3].box == Box(106.5, 53.25, 40, 30)
    assert _xs(bird) == [None, None, 300, 302, 304, 306, 306, 306], "interpolated, then held"
    assert _states(bird)[:2] == [A, A]


def test_sample_coco_from_cvat() -> None:
    drone, bird = read_tracks(None, DATA / "coco" / "instances_default.json", INFO8).tracks
    assert drone.label == "drone" and drone.labels[0].box == Box(100, 50, 40, 30)
    assert _states(drone) == [P, P, O, A, A, P, A, A]
    assert drone.labels[5].box == Box(110.5, 55.25, 40, 30)
    assert _xs(bird)[:3] == [None, 300, 301]


def test_sample_yolo_ultralytics_and_cvat_yolo() -> None:
    drone, bird = read_tracks("yolo", DATA / "yolo_ultralytics", INFO8).tracks
    assert (drone.label, bird.label) == ("drone", "bird")
    b0 = drone.labels[0].box
    assert b0 is not None and max(abs(p - q) for p, q in zip(b0.as_tuple(), (100, 50, 40, 30))) < 0.01
    assert _states(drone) == [P, P, A, A, P, P, P, P], "1-based file names mapped by order"
    d2, b2 = read_tracks(None, DATA / "yolo_cvat", INFO8).tracks
    assert _states(d2) == [P, None, A, None, None, A, None, None], "missing file: unknown; empty: absent"
    assert kind(b2.labels[5]) is P


# -- bad files: path:line: problem ---------------------------------------------------------
def _copy(tmp: Path, rel: str) -> Path:
    src = DATA / rel
    dst = tmp / Path(rel).name
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        shutil.copy(src, dst)
    return dst


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


BAD = [
    ("uav123", "uav123/drone2.txt", "", "103,52,40,30", "103,52,forty,30", r"drone2.txt:2: not a number"),
    ("uav123", "uav123/drone2.txt", "", "105,53,41,30", "105,53,41", r"drone2.txt:3: expected 4 values"),
    ("got10k", "got10k/GOT-10k_Val_000001", "cover.label", "5\n", "9\n", r"cover.label:3: value 9 outside 0..8"),
    ("got10k", "got10k/GOT-10k_Val_000001", "absence.label", "1\n1\n", "1\n", r"absence.label: 7 lines but groundtruth.txt has 8"),
    ("lasot", "lasot/drone-2", "out_of_view.txt", "0,0,0,0,0,0,1,1", "0,0,0,0,0,2,1,1", r"out_of_view.txt:1: value 6 is '2'"),
    ("mot", "mot/DRONE-01", "gt/gt.txt", "3,1,105", "30,1,105", r"gt.txt:3: frame 30 outside 1..8"),
    ("mot", "mot/DRONE-01", "gt/gt.txt", "2,1,103,52,40,30,1,1,0.8", "1,1,103,52,40,30,1,1,0.8", r"gt.txt:2: track 1 has a second box on frame 1"),
    ("mot", "mot/DRONE-01", "gt/gt.txt", "5,1,109", "5,1,nan", r"gt.txt:4: x is nan, expected a finite number"),
    ("coco", "coco/instances_default.json", "", '"bbox": [104.0, 52.0, 40.0, 30.0]', '"bbox": [104.0, NaN, 40.0, 30.0]', r"instances_default.json:1: bbox must be"),
    ("mot", "mot/DRONE-01", "seqinfo.ini", "imWidth=640", "imWidth=1280", r"seqinfo.ini: made for 1280x360 frames"),
    ("cvat", "cvat/annotations.xml", "", 'frame="6" keyframe="1"', 'frame="8" keyframe="1"', r"annotations.xml:64: frame 8 outside 0..7"),
    ("cvat", "cvat/annotations.xml", "", 'xbr="140.00"', 'xbr="140.00" xbr="1"', r"annotations.xml:54: not well-formed XML"),
    ("cvat", "cvat/annotations.xml", "", '<box frame="2" keyframe="1" outside="0" occluded="0" xtl="300.00"', '<box frame="2" keyframe="1" outside="0" occluded="yes" xtl="300.00"', r"annotations.xml:70: occluded='yes'"),
    ("coco", "coco/instances_default.json", "", '"bbox": [102.0, 51.0, 40.0, 30.0]', '"bbox": [102.0, 51.0, 40.0]', r"instances_default.json:1: bbox must be"),
    ("coco", "coco/instances_default.json", "", '"images": [', '"images": [}', r"instances_default.json:1: not valid JSON"),
    ("yolo", "yolo_ultralytics", "labels/00002.txt", "0.190625 0.183333", "1.190625 0.183333", r"00002.txt:1: coordinates must be normalised"),
]  # fmt: skip


@pytest.mark.parametrize("fmt,rel,file,old,new,match", BAD, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD)])
def test_bad_files_get_line_numbered_errors(tmp_path: Path, fmt: str, rel: str, file: str, old: str, new: str, match: str) -> None:
    root = _copy(tmp_path, rel)
    _edit(root / file if file else root, old, new)
    with pytest.raises(InputError, match=match):
        read_tracks(fmt, root, INFO8)


def test_coco_errors_name_the_line_of_the_object(tmp_path: Path) -> None:
    t = mixed_track(n=4)
    out = tmp_path / "c.json"
    export_tracks([t], info_for(4), "coco", out)
    lines = out.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if '"image_id": 3' in ln)
    lines[k] = lines[k].replace('"category_id": 1', '"category_id": 9')
    out.write_text("\n".join(lines))
    with pytest.raises(InputError, match=rf"c.json:{k + 1}: category_id 9 is not in 'categories'"):
        read_tracks("coco", out, info_for(4))


def test_missing_and_mismatched_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_tracks("uav123", tmp_path / "nope.txt")
    with pytest.raises(InputError, match="8 lines but the sequence has 9 frames"):
        read_tracks("uav123", DATA / "uav123" / "drone2.txt", SequenceInfo(640, 360, 30, 9))
    with pytest.raises(InputError, match="made for 640x360 frames but the sequence is 1280x720"):
        read_tracks("cvat", DATA / "cvat" / "annotations.xml", SequenceInfo(1280, 720, 30, 8))
    with pytest.raises(InputError, match="frame size is needed"):
        read_tracks("yolo", DATA / "yolo_ultralytics")
    with pytest.raises(InputError, match="unknown format 'pascal'"):
        read_tracks("pascal", DATA / "cvat" / "annotations.xml")
    with pytest.raises(InputError, match="--with-frames: the uav123 format has no frames folder"):
        export_tracks([mixed_track(n=2)], info_for(2), "uav123", tmp_path / "x.txt", frames=lambda i: b"")
    with pytest.raises(InputError, match="--with-frames: the cvat export is then a folder"):
        export_tracks([mixed_track(n=2)], info_for(2), "cvat", tmp_path / "x.xml", frames=lambda i: b"")
    s = export_tracks([mixed_track(n=2)], info_for(2), "cvat", tmp_path)
    assert s.path == tmp_path / "annotations.xml" and s.path.exists(), "-o FOLDER: the tool's file name"
    with pytest.raises(InputError, match="parent folder .* does not exist"):
        export_tracks([mixed_track(n=2)], info_for(2), "uav123", tmp_path / "no" / "x.txt")


def test_real_dtb70_gull2_reads_as_uav123_and_otb(shared_data: Path, tmp_path: Path) -> None:
    gt = shared_data / "Gull2" / "Gull2.txt"
    info = SequenceInfo(1280, 720, 30.0, 237, str(gt), "Gull2")
    (t,) = read_tracks("uav123", gt, info).tracks
    first = [float(v) for v in gt.read_text().splitlines()[0].replace("\t", ",").split(",") if v]
    assert t.labels[0].box is not None and t.labels[0].box.x == first[0] - 1
    out = tmp_path / "Gull2"
    export_tracks([t], info, "otb", out, decimals=4)
    (back,) = read_tracks("otb", out, info).tracks
    assert [lab.box for lab in back.labels] == [lab.box for lab in t.labels]


def test_interrupted_folder_export_leaves_nothing_half_written(tmp_path: Path) -> None:
    t = mixed_track(n=4)

    def failing_jpeg(i: int) -> bytes:
        if i == 2:
            raise OSError(28, "No space left on device")
        return b"jpeg"

    out = tmp_path / "Seq"
    with pytest.raises(OSError, match="No space left"):
        export_tracks([t], info_for(4), "otb", out, frames=failing_jpeg)
    assert list(tmp_path.iterdir()) == [], "neither the output nor a temporary folder is left"
    export_tracks([t], info_for(4), "otb", out)
    before = (out / "groundtruth_rect.txt").read_text()
    with pytest.raises(OSError, match="No space left"):
        export_tracks([mixed_track(n=4, x0=5.0)], info_for(4), "otb", out, force=True, frames=failing_jpeg)
    assert (out / "groundtruth_rect.txt").read_text() == before, "the previous export is intact"
    assert sorted(p.name for p in out.iterdir()) == ["groundtruth_rect.txt"]


def test_folder_export_never_replaces_a_folder_by_a_file(tmp_path: Path) -> None:
    out = tmp_path / "Seq"
    (out / "groundtruth_rect.txt").mkdir(parents=True)
    (out / "groundtruth_rect.txt" / "precious").write_text("x")
    with pytest.raises(InputError, match=r"groundtruth_rect.txt: is a folder"):
        export_tracks([mixed_track(n=2)], info_for(2), "otb", out, force=True)
    assert (out / "groundtruth_rect.txt" / "precious").exists()


_LABEL = st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1, max_size=12).map(str.strip).filter(bool)


@pytest.mark.parametrize("fmt", ["mot", "cvat", "cvat_images", "coco", "yolo", "got10k", "datumaro", "voc"])
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(names=st.lists(_LABEL, min_size=1, max_size=3, unique=True))
def test_property_label_names_survive(fmt: str, names: list[str], tmp_path_factory: pytest.TempPathFactory) -> None:
    if fmt == "got10k":
        names = names[:1]
    tracks = [LabelTrack(i + 1, name, [FrameLabel(0, Box(10.0 * i, 5, 8, 8))]) for i, name in enumerate(names)]
    info = SequenceInfo(640, 360, 30.0, 1, "p", "p")
    out = out_path(tmp_path_factory.mktemp(fmt), fmt)
    export_tracks(tracks, info, fmt, out, **with_classes(fmt, names))
    want = sorted(names) if fmt in ("cvat_images", "voc") else names
    assert [t.label for t in read_tracks(fmt, out, info).tracks] == want


def test_yolo_names_as_pyyaml_would_need_them(tmp_path: Path) -> None:
    t = [LabelTrack(1, "yes", [FrameLabel(0, Box(1, 1, 5, 5))]), LabelTrack(2, 'say "hi" #1', [FrameLabel(0, Box(9, 1, 5, 5))])]
    export_tracks(t, info_for(1), "yolo", tmp_path / "y")
    text = (tmp_path / "y" / "data.yaml").read_text()
    assert '  1: "yes"\n' in text and '  0: "say \\"hi\\" #1"\n' in text, "sorted: 'say...' < 'yes'"


def test_several_tracks_chosen_for_multi_object_formats() -> None:
    tracks = [mixed_track(1, "a"), mixed_track(2, "b"), mixed_track(3, "c")]
    assert [t.track_id for t in select_tracks(tracks, spec("mot"), [3, 1])] == [3, 1]
    with pytest.raises(InputError, match="no track 5, 6"):
        select_tracks(tracks, spec("mot"), [1, 5, 6])
    with pytest.raises(InputError, match="holds one object"):
        select_tracks(tracks, spec("otb"), [1, 2])


SAMPLES = [("uav123", "uav123/drone2.txt"), ("otb", "otb/Car4"), ("otb", "otb/Jogging"),
           ("got10k", "got10k/GOT-10k_Val_000001"), ("lasot", "lasot/drone-2"), ("mot", "mot/DRONE-01"),
           ("cvat", "cvat/annotations.xml"), ("coco", "coco/instances_default.json"),
           ("yolo", "yolo_ultralytics"), ("yolo", "yolo_cvat")]  # fmt: skip


@pytest.mark.parametrize("fmt,rel", SAMPLES)
def test_samples_saved_on_windows_read_the_same(tmp_path: Path, fmt: str, rel: str) -> None:
    """CRLF line ends and a UTF-8 byte-order mark (what Windows editors write)."""
    root = _copy(tmp_path, rel)
    for p in [root] if root.is_file() else [p for p in root.rglob("*") if p.is_file()]:
        p.write_bytes(b"\xef\xbb\xbf" + p.read_text().replace("\n", "\r\n").encode())
    assert read_tracks(fmt, root, INFO8).tracks == read_tracks(fmt, DATA / rel, INFO8).tracks


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_documented_losses_match_what_reads_back(fmt: str) -> None:
    """``export --help`` lists each format's losses from FormatSpec.lost: keep it honest."""
    f = FORMATS[fmt]
    assert ("occluded" in f.lost) == (f.keeps[O] is not O)
    assert ("out-of-view" in f.lost) == (f.keeps[V] is not V)
    assert f.keeps[P] is P and f.keeps[A] is A


def _coco_doc(names: list[str]) -> dict:
    """A COCO file with one image per name (ids in list order) and a box at x = the number in
    the name on each (so the frame each box landed on can be read back)."""
    import re

    images = [{"id": k + 1, "file_name": nm, "width": 640, "height": 360} for k, nm in enumerate(names)]
    anns = [
        {"id": k + 1, "image_id": k + 1, "category_id": 1, "bbox": [float(re.search(r"\d+", nm).group()), 5.0, 10.0, 10.0], "iscrowd": 0}
        for k, nm in enumerate(names)
    ]
    return {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "drone"}]}


def test_coco_without_frame_numbers_orders_images_naturally(tmp_path: Path) -> None:
    """Images named img0.jpg .. img11.jpg (no frame_index, not frame_NNNNNN): img2 is frame 2,
    not img10 as a string sort has it."""
    import random

    names = [f"img{i}.jpg" for i in range(12)]
    random.Random(1).shuffle(names)
    p = tmp_path / "c.json"
    p.write_text(json.dumps(_coco_doc(names)))
    (t,) = read_tracks("coco", p, info_for(12)).tracks
    assert [lab.box.x for lab in t.labels] == [float(i) for i in range(12)]


def test_coco_with_fewer_unnumbered_images_than_frames_is_an_error(tmp_path: Path) -> None:
    """Two images named a5.jpg, a9.jpg for a 12-frame sequence: nothing says which frames they
    are; taking them as frames 0 and 1 would shift every box. Refused, saying why."""
    p = tmp_path / "c.json"
    p.write_text(json.dumps(_coco_doc(["a5.jpg", "a9.jpg"])))
    with pytest.raises(InputError, match="2 images for 12 frames"):
        read_tracks("coco", p, info_for(12))
