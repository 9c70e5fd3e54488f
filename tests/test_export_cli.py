"""``export`` / ``import`` on real sessions (real frames.mcap, journal, annotations.mcap)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from drotrack_annotate.cli import main
from drotrack_annotate.export import FORMATS
from drotrack_annotate.formats import kind
from drotrack_annotate.session import Session
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState
from tests.sessionkit import make_session

N = 30
P, O, A, V = FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.OUT_OF_VIEW


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Box]]:
    """A closed session: track 1 "drone" (proposals everywhere, some reviewed, absent and
    occluded stretches) and track 2 "bird" (reviewed boxes on the first 10 frames)."""
    root, boxes = make_session(tmp_path_factory.mktemp("sess") / "s", n=N)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("drone", reviewer="ann")
        s.set_proposals(t, [FrameLabel(i, Box(b.x + 0.5, b.y, b.w, b.h), source=BoxSource.PROPOSAL) for i, b in enumerate(boxes)])
        for i in (0, 5, 10, 20):
            s.set_box(t, i, boxes[i], reviewer="ann")
        for i in (1, 2, 3):
            s.accept(t, i, reviewer="bob")
        for i in (12, 13):
            s.set_state(t, i, FrameState.ABSENT, reviewer="ann")
        s.set_state(t, 14, FrameState.OUT_OF_VIEW, reviewer="ann")
        s.set_state(t, 15, FrameState.OCCLUDED, reviewer="ann")
        t2 = s.add_track("bird", reviewer="ann")
        for i in range(10):
            s.set_box(t2, i, Box(100.0 - i, 10.0 + i / 4, 12.0, 9.0), reviewer="ann")
    return root, boxes


def run(*args: str) -> tuple[int, str, str]:
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    return r.exit_code, r.stdout, r.stderr


def out_for(tmp: Path, fmt: str) -> Path:
    return tmp / ("drone-1" if fmt == "lasot" else f"out{FORMATS[fmt].suffix}")


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_export_then_import_into_a_fresh_session(fmt: str, labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    root, _ = labelled
    out = out_for(tmp_path, fmt)
    track = [] if FORMATS[fmt].multi_track else ["--track", "1"]
    # MOT: without a label map every track is class 1 (what TrackEval scores) and the
    # names merge; with one, each label keeps its class and its name.
    classes = ["--label-map", "drone=1,bird=3"] if fmt == "mot" else []
    code, stdout, stderr = run("export", root, "--format", fmt, "-o", out, *track, *classes)
    assert code == 0, stderr
    assert "boxes" in stdout
    assert "unreviewed tracker proposals" in stderr  # proposals on the frames nobody reviewed
    fresh, _ = make_session(tmp_path / "fresh", n=N)
    code, stdout, stderr = run("import", fresh, out, "--format", fmt)
    assert code == 0, stderr
    with Session.open(root, read_only=True) as s, Session.open(fresh, read_only=True) as f:
        sent = {t.track_id: s.labels(t.track_id) for t in s.tracks()}
        got = f.tracks()
        expect_tracks = [1, 2] if FORMATS[fmt].multi_track else [1]
        if fmt in ("yolo", "cvat_images", "voc"):  # no track ids: one track per class, in class order (bird, drone)
            expect_tracks = [2, 1]
        assert len(got) == len(expect_tracks)
        for src_id, g in zip(expect_tracks, got):
            assert g.label == ("object" if fmt in ("uav123", "otb", "dtb70") else s.track(src_id).label)
            for a, b in zip(sent[src_id], f.labels(g.track_id)):
                want = FORMATS[fmt].keeps[kind(a)]
                if want is None:  # unknown frames are not imported: the fresh track has nothing
                    if fmt == "cvat":
                        continue  # CVAT shows the held/interpolated box there (tested in test_formats)
                    # COCO / YOLO / CVAT for images: a frame with another track's box has an
                    # image / label file, so there this track reads as absent.
                    assert b.source is BoxSource.NONE or (fmt in ("coco", "yolo", "cvat_images", "datumaro", "voc") and kind(b) is A)
                    continue
                assert kind(b) == want, (fmt, a.frame, a, b)
                if fmt in ("cvat", "datumaro") and a.source is BoxSource.PROPOSAL:
                    # Written keyframe="0": CVAT's own proposals come back as proposals to review.
                    assert b.source in (BoxSource.PROPOSAL, BoxSource.INTERPOLATED), (a, b)
                    continue
                assert b.source is BoxSource.IMPORTED
                if want in (P, O):
                    assert a.box is not None and b.box is not None
                    assert max(abs(p - q) for p, q in zip(a.box.as_tuple(), b.box.as_tuple())) < 1e-4


def test_one_object_format_needs_track_and_lists_ids(labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    code, _, stderr = run("export", labelled[0], "--format", "uav123", "-o", tmp_path / "x.txt")
    assert code != 0
    assert "Error: the uav123 format holds one object: choose one with --track ID (tracks: 1 (drone), 2 (bird))" in stderr
    assert "Traceback" not in stderr and not (tmp_path / "x.txt").exists()


def test_force_only_reviewed_and_counts(labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    root, boxes = labelled
    out = tmp_path / "g.txt"
    code, _, stderr = run("export", root, "-f", "uav123", "--track", "1", "-o", out)
    assert code == 0
    # 30 frames: 7 set_box/accept keyframes, 4 set_state keyframes -> 19 proposals left.
    assert "warning: 19 of 30 frames are unreviewed tracker proposals (track 1: 19); --only-reviewed leaves them out" in stderr
    code, _, stderr = run("export", root, "-f", "uav123", "--track", "1", "-o", out)
    assert code != 0 and "g.txt: already exists (use --force to overwrite)" in stderr
    code, _, stderr = run("export", root, "-f", "uav123", "--track", "1", "-o", out, "--only-reviewed", "--force")
    assert code == 0 and "note: 19 unreviewed frames written as absent (--only-reviewed)" in stderr
    rows = out.read_text().splitlines()
    assert rows[0] == f"{boxes[0].x + 1:g},{boxes[0].y + 1:g},{boxes[0].w:g},{boxes[0].h:g}"
    assert rows[4] == "NaN,NaN,NaN,NaN", "frame 4 was only proposed"
    assert rows[1] != "NaN,NaN,NaN,NaN", "frame 1 was accepted"
    code, _, stderr = run("export", root, "-f", "cvat", "-o", tmp_path / "c.xml", "--only-reviewed")
    assert code == 0 and "left out (--only-reviewed)" in stderr


def test_with_frames_writes_the_stored_jpegs_unchanged(labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    root, _ = labelled
    out = tmp_path / "Seq"
    code, _, stderr = run("export", root, "-f", "otb", "--track", "2", "-o", out, "--with-frames")
    assert code == 0, stderr
    with Session.open(root, read_only=True) as s:
        for i in (0, 17, N - 1):
            assert (out / "img" / f"{i + 1:04d}.jpg").read_bytes() == s.frames.jpeg(i)
    assert len(list((out / "img").iterdir())) == N
    code, _, stderr = run("export", root, "-f", "uav123", "--track", "1", "-o", tmp_path / "c.txt", "--with-frames")
    assert code != 0 and "--with-frames: the uav123 format has no frames folder" in stderr


def test_import_errors_are_one_line(labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    fresh, _ = make_session(tmp_path / "fresh", n=N)
    bad = tmp_path / "bad.txt"
    bad.write_text("1,1,10,10\n" * 3 + "1,1,ten,10\n" + "1,1,10,10\n" * (N - 4))
    code, _, stderr = run("import", fresh, bad, "--format", "uav123")
    assert code != 0 and stderr.strip() == f"Error: {bad}:4: not a number in '1,1,ten,10'"
    code, _, stderr = run("import", fresh, tmp_path / "missing.xml")
    assert code != 0 and "missing.xml: no such file or folder" in stderr
    short = tmp_path / "short.txt"
    short.write_text("1,1,10,10\n" * 5)
    code, _, stderr = run("import", fresh, short)
    assert code != 0 and "short.txt: 5 lines but the sequence has 30 frames" in stderr


def test_import_refuses_boxes_outside_the_frame_and_changes_nothing(tmp_path: Path) -> None:
    """A box entirely outside the frame (a file for another resolution) is an error naming
    the row; the session gets no track. A box partly outside is imported."""
    fresh, _ = make_session(tmp_path / "fresh", n=N)
    with Session.open(fresh, autosave_s=None) as s:
        w, h = s.info.width, s.info.height
    bad = tmp_path / "bad.txt"
    bad.write_text("1,1,10,10\n" * 7 + f"{w + 5},{h + 5},10,10\n" + "1,1,10,10\n" * (N - 8))
    code, _, stderr = run("import", fresh, bad, "--format", "uav123")
    assert code != 0 and f"row 8 (frame 7): box {w + 5},{h + 5},10,10 (1-based) lies outside the {w}x{h} frame" in stderr, stderr
    with Session.open(fresh, autosave_s=None) as s:
        assert s.tracks() == []
    partly = tmp_path / "partly.txt"
    partly.write_text("1,1,10,10\n" * 7 + f"{w - 4},{h - 4},10,10\n" + "1,1,10,10\n" * (N - 8))
    code, _, stderr = run("import", fresh, partly, "--format", "uav123")
    assert code == 0, stderr


def test_import_into_existing_track_and_from_track(labelled: tuple[Path, list[Box]], tmp_path: Path) -> None:
    root, _ = labelled
    xml = tmp_path / "all.xml"
    assert run("export", root, "-f", "cvat", "-o", xml)[0] == 0
    work = tmp_path / "work"
    shutil.copytree(root, work)
    code, _, stderr = run("import", work, xml, "--track", "1")
    assert code != 0 and "holds 2 tracks (1 (drone), 2 (bird)); pick one with --from-track ID" in stderr
    code, stdout, stderr = run("import", work, xml, "--track", "1", "--from-track", "2", "--reviewer", "carol")
    assert code == 0, stderr
    assert "track 1 (drone)" in stdout or "track 1 (bird)" in stdout
    with Session.open(work, read_only=True) as s:
        # Imported boxes are proposals under the reviewer's keyframes: frame 0 keeps the
        # reviewer's drone box; frame 4 (only proposed) now shows the imported bird box.
        assert s.label(1, 4).source is BoxSource.IMPORTED and s.label(1, 4).box == Box(96.0, 11.0, 12.0, 9.0)
        assert s.label(1, 0).source is BoxSource.CORRECTED
        assert any(e.reviewer == "carol" for e in s.history(1))


def test_real_gull2_ingest_gt_import_and_export_byte_identical(shared_data: Path, tmp_path: Path) -> None:
    """DTB70 Gull2 (237 real frames): `ingest --gt`, then export OTB with frames straight
    away (read-only), and `import` the same file as a second track: the ground truth and
    every JPEG come out as the dataset has them."""
    from drotrack_annotate.ingest import ingest

    seq = shared_data / "Gull2"
    sess = tmp_path / "gull2.session"
    ingest(seq / "img", sess, gt=seq / "Gull2.txt")
    gt = [ln.replace("\t", ",") for ln in (seq / "Gull2.txt").read_text().splitlines() if ln.strip()]
    out = tmp_path / "Gull2"
    code, stdout, stderr = run("export", sess, "-f", "dtb70", "-o", out, "--with-frames")
    assert code == 0, stderr
    assert "unreviewed" not in stderr, "imported ground truth is not a tracker proposal"
    assert (out / "groundtruth_rect.txt").read_text().splitlines() == gt
    imgs = sorted((seq / "img").iterdir())
    assert len(list((out / "img").iterdir())) == len(imgs) == 237
    for src in imgs[::59]:
        assert (out / "img" / src.name).read_bytes() == src.read_bytes()
    code, stdout, stderr = run("import", sess, seq / "Gull2.txt", "-f", "uav123", "--label", "gull")
    assert code == 0 and "track 2 (gull): 237 boxes imported" in stdout, stderr
    code, _, stderr = run("export", sess, "-f", "uav123", "--track", "2", "-o", tmp_path / "Gull2.txt")
    assert code == 0, stderr
    assert (tmp_path / "Gull2.txt").read_text().splitlines() == gt
