"""The bad-input matrix: every command, fed every kind of bad input, ends in ONE error line and a
non-zero exit, never a traceback, and changes no file.

Each row builds its bad input inside a fresh copy of a small real world (an image folder, a
video, a ground-truth file and a session that has been tracked), snapshots every file of that
world (size, mtime, SHA-1), runs the command through click's CliRunner, and compares the
snapshot. A few rows run the real console script in a subprocess, which proves the installed
entry point prints no traceback either.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate.cli import main
from drotrack_annotate.session import Session
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.annotations import ANNOTATIONS_KIND
from drotrack_annotate.store.frames import FRAMES_KIND, IMAGE_TOPIC, frame_time_ns
from tests.sessionkit import bomb_jpeg, lying_frames_mcap, moving_square

REPO = Path(__file__).resolve().parent.parent
CONSOLE = Path(sys.executable).with_name("drotrack-annotate")
N = 12  # frames of the world's sequence (160x120)


# --------------------------------------------------------------------------------------------
# The world every row starts from
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def world_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """img/ (12 JPEGs), clip.avi, gt.txt (1-based), s.session (ingested with gt, tracked)."""
    w = tmp_path_factory.mktemp("world")
    frames, boxes = moving_square(N)
    (w / "img").mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(w / "img" / f"{i + 1:04d}.jpg"), f)
    vw = cv2.VideoWriter(str(w / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    for f in frames:
        vw.write(f)
    vw.release()
    (w / "gt.txt").write_text("".join(f"{b.x + 1:g},{b.y + 1:g},{b.w:g},{b.h:g}\n" for b in boxes))
    r = CliRunner().invoke(main, ["ingest", str(w / "img"), "-o", str(w / "s.session"), "--gt", str(w / "gt.txt")])
    assert r.exit_code == 0, r.output
    with Session.open(w / "s.session", autosave_s=None) as s:  # writes annotations.mcap + a run
        s.retrack(s.tracks()[0].track_id, 0, preset="angular")
    (w / "out.txt").write_text("previous output\n")  # an existing output a command must not replace
    return w


@pytest.fixture()
def world(world_template: Path, tmp_path: Path) -> Path:
    w = tmp_path / "w"
    shutil.copytree(world_template, w)
    return w


def snapshot(root: Path) -> dict[str, tuple[Any, ...]]:
    """Every file and folder under ``root``: (kind, size, mtime_ns, sha1).

    ``.lock`` is left out: a writable open rewrites the holder's pid in it, which is the lock
    working, not data changing.
    """
    out: dict[str, tuple[Any, ...]] = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.name == ".lock" and not p.is_symlink():
            continue
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_dir():
            out[rel] = ("dir",)
        else:
            st = p.stat()
            out[rel] = ("file", st.st_size, st.st_mtime_ns, hashlib.sha1(p.read_bytes()).hexdigest())
    return out


# --------------------------------------------------------------------------------------------
# Bad inputs (each builds its file inside the world and returns nothing, or objects to keep
# alive while the command runs, such as a listening socket)
# --------------------------------------------------------------------------------------------
def zero_byte_video(w: Path) -> None:
    (w / "empty.mp4").write_bytes(b"")


def corrupt_video(w: Path) -> None:
    rng = np.random.default_rng(0)
    (w / "corrupt.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + rng.integers(0, 256, 20000, dtype=np.uint8).tobytes())


def truncated_video(w: Path) -> None:
    # The first 200 bytes of a real AVI: a header that promises frames and then nothing.
    (w / "cut.avi").write_bytes((w / "clip.avi").read_bytes()[:200])


def mixed_sizes(w: Path) -> None:
    shutil.copytree(w / "img", w / "mixed")
    cv2.imwrite(str(w / "mixed" / "0005.jpg"), np.zeros((60, 80, 3), np.uint8))


def corrupt_frame(w: Path) -> None:
    shutil.copytree(w / "img", w / "badframe")
    data = (w / "badframe" / "0003.jpg").read_bytes()
    (w / "badframe" / "0003.jpg").write_bytes(data[:40] + b"\x00" * 64)


def no_images(w: Path) -> None:
    (w / "noimg").mkdir()
    (w / "noimg" / "readme.txt").write_text("not a frame")


def gt_short(w: Path) -> None:
    (w / "gt_short.txt").write_text("".join((w / "gt.txt").read_text().splitlines(True)[:5]))


def gt_three_columns(w: Path) -> None:
    (w / "gt_cols.txt").write_text("".join(",".join(l.split(",")[:3]) + "\n" for l in (w / "gt.txt").read_text().splitlines()))


def gt_words(w: Path) -> None:
    (w / "gt_words.txt").write_text("x,y,w,h\n" * N)


def gt_all_nan(w: Path) -> None:
    (w / "gt_nan.txt").write_text("NaN,NaN,NaN,NaN\n" * N)


def gt_binary(w: Path) -> None:
    (w / "gt_bin.txt").write_bytes(bytes(range(256)) * 4)


def gt_empty(w: Path) -> None:
    (w / "gt_empty.txt").write_text("")


def params_bad(w: Path) -> None:
    (w / "params.json").write_text('{"fcm": {"clusters": -3}}')


def params_not_json(w: Path) -> None:
    (w / "params.json").write_text("{not json")


def newer_frames(w: Path) -> None:
    """A session whose frames.mcap says format_version 99 (written by a newer tool)."""
    d = w / "newer.session"
    d.mkdir()
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    jpg = (w / "img" / "0001.jpg").read_bytes()
    with open(d / "frames.mcap", "wb") as fh:
        wr = mcapio.open_writer(fh)
        c = mcapio.protobuf_channel(wr, IMAGE_TOPIC, CompressedImage)
        for i in range(3):
            t = frame_time_ns(i, 30.0)
            wr.add_message(c, t, CompressedImage(format="jpeg", data=jpg).SerializeToString(), t, i)
        mcapio.add_kind_metadata(wr, FRAMES_KIND, 99, {"fps": 30.0, "width": 160, "height": 120, "frame_count": 3})
        wr.finish()


def newer_annotations(w: Path) -> None:
    """The world session's annotations.mcap replaced by one of format_version 99."""
    with open(w / "s.session" / "annotations.mcap", "wb") as fh:
        wr = mcapio.open_writer(fh)
        mcapio.add_kind_metadata(wr, ANNOTATIONS_KIND, 99, {"last_seq": 0})
        wr.finish()


def newer_journal(w: Path) -> None:
    rec = {"v": 99, "seq": 10**6, "id": "x", "op": "set_box", "rev": "future", "time": 0, "changes": []}
    with open(w / "s.session" / "journal.jsonl", "a") as fh:
        fh.write(json.dumps(rec) + "\n" + json.dumps(rec) + "\n")


def corrupt_journal(w: Path) -> None:
    # A bad line in the middle is not a torn write: refused, never silently skipped.
    with open(w / "s.session" / "journal.jsonl", "a") as fh:
        fh.write('{"seq": 10\n{"v":1,"seq":11,"id":"y","op":"set_box","rev":"r","time":0,"changes":[]}\n')


def truncated_frames(w: Path) -> None:
    p = w / "s.session" / "frames.mcap"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def zero_byte_frames(w: Path) -> None:
    (w / "s.session" / "frames.mcap").write_bytes(b"")


def not_a_session(w: Path) -> None:
    (w / "plain").mkdir()
    (w / "plain" / "notes.txt").write_text("hello")


def busy_port(w: Path) -> socket.socket:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    (w / "port").write_text(str(s.getsockname()[1]))
    return s


def session_in_use(w: Path) -> Session:
    """The world session held open for writing (as by a running review server)."""
    return Session.open(w / "s.session", autosave_s=None)


def zero_byte_frame(w: Path) -> None:
    shutil.copytree(w / "img", w / "zeroframe")
    (w / "zeroframe" / "0007.jpg").write_bytes(b"")


def mot_bad_row(w: Path) -> None:
    (w / "mot").mkdir()
    (w / "mot" / "gt").mkdir()
    (w / "mot" / "gt" / "gt.txt").write_text("1,1,10,10,20,20,1,1,1\n2,1,10,abc,20,20,1,1,1\n")


def coco_bad(w: Path) -> None:
    (w / "bad.json").write_text('{"images": [{"id": 1}], "annotations": [{"image_id": 1, "bbox": [1, 2]}]}')


def cvat_bad(w: Path) -> None:
    (w / "bad.xml").write_text("<annotations><track id='0' label='x'><box frame='zero' xtl='1'/></track>")


def _link(w: Path, name: str, target: str) -> None:
    """Plant ``s.session/name`` as a link to ``w/target`` (a received session may hold any)."""
    (w / "victim.txt").write_text("a file outside the session\n")
    (w / "outdir").mkdir(exist_ok=True)
    p = w / "s.session" / name
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif os.path.lexists(p):
        p.unlink()
    p.symlink_to(w / target)


def lock_link(w: Path) -> None:
    _link(w, ".lock", "victim.txt")


def journal_link(w: Path) -> None:
    _link(w, "journal.jsonl", "victim.txt")


def journal_dangling(w: Path) -> None:
    _link(w, "journal.jsonl", "created-outside.txt")


def runs_link(w: Path) -> None:
    _link(w, "runs", "outdir")


def annotations_link(w: Path) -> None:
    _link(w, "annotations.mcap", "victim.txt")


def jpeg_bomb(w: Path) -> None:
    (w / "bomb").mkdir()
    for i in range(3):
        (w / "bomb" / f"{i + 1:04d}.jpg").write_bytes(bomb_jpeg())


def crafted_frame_count(w: Path) -> None:
    lying_frames_mcap(w / "crafted.session" / "frames.mcap", 5, {"frame_count": 200_000_000})


def gt_absurd(w: Path) -> None:
    rows = (w / "gt.txt").read_text().splitlines(True)
    rows[3] = "1,1,1e200,1e200\n"
    (w / "gt_absurd.txt").write_text("".join(rows))


def _journal_lines(w: Path, *recs: dict) -> None:
    with open(w / "s.session" / "journal.jsonl", "a") as fh:
        for r in recs:
            fh.write(json.dumps(r) + "\n")


def _edit(seq: int, frame: int = 2, layer: str = "key", time: object = 0.0) -> dict:
    lab = {"f": frame, "box": [10.0, 10.0, 20.0, 20.0], "src": "corrected", "rev": "x", "time": 0.0}
    return {"v": 1, "seq": seq, "id": f"e{seq}", "op": "set_box", "rev": "x", "time": time,
            "changes": [{"t": 1, "f": frame, "l": layer, "b": None, "a": lab}]}


def journal_repeated_seq(w: Path) -> None:
    _journal_lines(w, _edit(1000), _edit(1000, frame=3))


def journal_backwards_seq(w: Path) -> None:
    _journal_lines(w, _edit(1001), _edit(1000, frame=3))


def journal_frame_range(w: Path) -> None:
    _journal_lines(w, _edit(1000, frame=99999), _edit(1001))


def journal_negative_frame(w: Path) -> None:
    _journal_lines(w, _edit(1000, frame=-5), _edit(1001))


def journal_unknown_layer(w: Path) -> None:
    _journal_lines(w, _edit(1000, layer="k y"), _edit(1001))


def journal_infinite_time(w: Path) -> None:
    with open(w / "s.session" / "journal.jsonl", "a") as fh:
        fh.write(json.dumps(_edit(1000)).replace('"time": 0.0', '"time": 1e309', 1) + "\n" + json.dumps(_edit(1001)) + "\n")


@dataclass(frozen=True)
class Row:
    id: str
    args: list[str]  # "{w}" is the world folder, "{port}" the busy port
    match: str  # a piece of the error line (names the file / the problem)
    setup: Callable[[Path], Any] | None = None
    exit_code: int | None = None  # None: any non-zero
    tags: tuple[str, ...] = field(default=())


ROWS = [
    # ingest ----------------------------------------------------------------------------------
    Row("ingest-missing", ["ingest", "{w}/nope.mp4", "-o", "{w}/new"], "nope.mp4: no such file"),
    Row("ingest-zero-byte-video", ["ingest", "{w}/empty.mp4", "-o", "{w}/new"], "empty.mp4: empty file", zero_byte_video),
    Row("ingest-corrupt-video", ["ingest", "{w}/corrupt.mp4", "-o", "{w}/new"], "corrupt.mp4", corrupt_video),
    Row("ingest-truncated-video", ["ingest", "{w}/cut.avi", "-o", "{w}/new"], "cut.avi", truncated_video),
    Row("ingest-mixed-sizes", ["ingest", "{w}/mixed", "-o", "{w}/new"], "0005.jpg: frame is 80x60", mixed_sizes),
    Row("ingest-corrupt-frame", ["ingest", "{w}/badframe", "-o", "{w}/new"], "0003.jpg", corrupt_frame),
    Row("ingest-zero-byte-frame", ["ingest", "{w}/zeroframe", "-o", "{w}/new"], "0007.jpg", zero_byte_frame),
    Row("ingest-no-images", ["ingest", "{w}/noimg", "-o", "{w}/new"], "noimg: no image frames", no_images),
    Row("ingest-single-image", ["ingest", "{w}/img/0001.jpg", "-o", "{w}/new"], "is a single image"),
    Row("ingest-gt-short", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/gt_short.txt"], "gt_short.txt: 5 lines but the sequence has 12", gt_short),
    Row("ingest-video-gt-short", ["ingest", "{w}/clip.avi", "-o", "{w}/new", "--gt", "{w}/gt_short.txt"], "gt_short.txt: 5 lines", gt_short),
    Row("ingest-gt-columns", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/gt_cols.txt"], "gt_cols.txt:1: expected 4 values", gt_three_columns),
    Row("ingest-gt-words", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/gt_words.txt"], "gt_words.txt:1: not a number", gt_words),
    Row("ingest-gt-binary", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/gt_bin.txt"], "gt_bin.txt", gt_binary),
    Row("ingest-gt-is-dir", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/img"], "img: is a folder"),
    Row("ingest-gt-missing", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/nope.txt"], "nope.txt: no such file"),
    Row("ingest-output-exists", ["ingest", "{w}/img", "-o", "{w}/s.session"], "s.session: already exists"),
    Row("ingest-force-not-a-session", ["ingest", "{w}/img", "-o", "{w}/plain", "--force"], "is not a session", not_a_session),
    Row("ingest-output-is-file", ["ingest", "{w}/img", "-o", "{w}/gt.txt", "--force"], "gt.txt: exists and is not a folder"),
    Row("ingest-parent-missing", ["ingest", "{w}/img", "-o", "{w}/a/b/new"], "parent folder"),
    Row("ingest-into-itself", ["ingest", "{w}/s.session", "-o", "{w}/s.session", "--force", "--discard-labels"], "is inside the output"),
    Row("ingest-force-labelled-session", ["ingest", "{w}/img", "-o", "{w}/s.session", "--force"], "holds labels"),
    Row("ingest-bad-quality", ["ingest", "{w}/img", "-o", "{w}/new", "--quality", "0"], "--quality", exit_code=2),
    Row("ingest-bad-fps", ["ingest", "{w}/img", "-o", "{w}/new", "--fps", "-1"], "--fps", exit_code=2),
    Row("ingest-fps-tiny", ["ingest", "{w}/img", "-o", "{w}/new", "--fps", "1e-7"], "--fps", exit_code=2),
    Row("ingest-fps-huge", ["ingest", "{w}/img", "-o", "{w}/new", "--fps", "2e9"], "--fps", exit_code=2),
    Row("ingest-jpeg-bomb", ["ingest", "{w}/bomb", "-o", "{w}/new"], "0001.jpg: frames are 30000x30000", jpeg_bomb),
    Row("ingest-bad-max-pixels", ["ingest", "{w}/img", "-o", "{w}/new", "--max-pixels", "0"], "--max-pixels", exit_code=2),
    Row("ingest-gt-absurd-box", ["ingest", "{w}/img", "-o", "{w}/new", "--gt", "{w}/gt_absurd.txt"], "gt_absurd.txt: row 4 (frame 3)", gt_absurd),
    Row("info-crafted-frame-count", ["info", "{w}/crafted.session"], "declares 200000000 frames", crafted_frame_count),
    Row("track-crafted-frame-count", ["track", "{w}/crafted.session", "--box", "9,58,28,28"], "declares 200000000 frames", crafted_frame_count),
    # track -----------------------------------------------------------------------------------
    Row("track-box-outside", ["track", "{w}/img", "--box", "500,500,10,10", "-o", "{w}/t.txt"], "outside"),
    Row("track-box-zero", ["track", "{w}/img", "--box", "10,10,0,10", "-o", "{w}/t.txt"], "must be positive"),
    Row("track-box-absurd", ["track", "{w}/img", "--box", "1,1,1e200,1e200", "-o", "{w}/t.txt"], "far larger than"),
    Row("track-box-negative", ["track", "{w}/img", "--box", "10,10,-5,10", "-o", "{w}/t.txt"], "must be positive"),
    Row("track-box-nan", ["track", "{w}/img", "--box", "nan,1,2,3", "-o", "{w}/t.txt"], "NaN"),
    Row("track-box-inf", ["track", "{w}/img", "--box", "inf,1,2,3", "-o", "{w}/t.txt"], "infinite"),
    Row("track-box-three", ["track", "{w}/img", "--box", "1,2,3", "-o", "{w}/t.txt"], "expected 4 values"),
    Row("track-box-words", ["track", "{w}/img", "--box", "a,b,c,d", "-o", "{w}/t.txt"], "not a number"),
    Row("track-box-and-gt", ["track", "{w}/img", "--box", "1,2,3,4", "--gt", "{w}/gt.txt", "-o", "{w}/t.txt"], "exactly one of"),
    Row("track-no-box", ["track", "{w}/img", "-o", "{w}/t.txt"], "exactly one of"),
    Row("track-gt-all-nan", ["track", "{w}/img", "--gt", "{w}/gt_nan.txt", "-o", "{w}/t.txt"], "no valid box", gt_all_nan),
    Row("track-gt-columns", ["track", "{w}/img", "--gt", "{w}/gt_cols.txt", "-o", "{w}/t.txt"], "expected 4 values", gt_three_columns),
    Row("track-gt-empty", ["track", "{w}/img", "--gt", "{w}/gt_empty.txt", "-o", "{w}/t.txt"], "no boxes", gt_empty),
    Row("track-output-exists", ["track", "{w}/img", "--box", "9,58,28,28", "-o", "{w}/out.txt"], "out.txt: already exists"),
    Row("track-output-is-dir", ["track", "{w}/img", "--box", "9,58,28,28", "-o", "{w}/img", "--force"], "img", exit_code=2),
    Row("track-output-parent-missing", ["track", "{w}/img", "--box", "9,58,28,28", "-o", "{w}/a/b.txt"], "parent folder"),
    Row("track-source-missing", ["track", "{w}/nope", "--box", "9,58,28,28", "-o", "{w}/t.txt"], "nope", exit_code=2),
    Row("track-corrupt-video", ["track", "{w}/corrupt.mp4", "--box", "9,58,28,28", "-o", "{w}/t.txt"], "corrupt.mp4", corrupt_video),
    Row("track-zero-byte-video", ["track", "{w}/empty.mp4", "--box", "9,58,28,28", "-o", "{w}/t.txt"], "empty.mp4", zero_byte_video),
    Row("track-bad-params", ["track", "{w}/img", "--box", "9,58,28,28", "--params", "{w}/params.json", "-o", "{w}/t.txt"], "clusters", params_bad),
    Row("track-params-not-json", ["track", "{w}/img", "--box", "9,58,28,28", "--params", "{w}/params.json", "-o", "{w}/t.txt"], "params.json", params_not_json),
    Row("track-bad-preset", ["track", "{w}/img", "--box", "9,58,28,28", "--preset", "nope", "-o", "{w}/t.txt"], "--preset", exit_code=2),
    Row("track-newer-session", ["track", "{w}/newer.session", "--box", "9,58,28,28", "-o", "{w}/t.txt"], "newer drotrack-annotate", newer_frames),
    Row("track-truncated-session", ["track", "{w}/s.session", "--box", "9,58,28,28", "-o", "{w}/t.txt"], "frames.mcap", truncated_frames),
    # track SESSION (session mode: a bad input must not leave a half-made track behind)
    Row("track-session-box-outside", ["track", "{w}/s.session", "--box", "500,500,10,10"], "outside"),
    Row("track-session-box-zero", ["track", "{w}/s.session", "--box", "5,5,0,10"], "must be positive"),
    Row("track-session-from-range", ["track", "{w}/s.session", "--from", "99"], "out of range"),
    Row("track-session-no-track", ["track", "{w}/s.session", "--track", "99"], "no track 99"),
    Row("track-session-gt-short", ["track", "{w}/s.session", "--gt", "{w}/gt_short.txt"], "5 lines", gt_short),
    Row("track-session-gt-all-nan", ["track", "{w}/s.session", "--gt", "{w}/gt_nan.txt"], "no valid box", gt_all_nan),
    Row("track-session-output-exists", ["track", "{w}/s.session", "-o", "{w}/out.txt"], "already exists"),
    Row("track-session-box-and-gt", ["track", "{w}/s.session", "--box", "1,2,3,4", "--gt", "{w}/gt.txt"], "not both"),
    # info ------------------------------------------------------------------------------------
    Row("info-missing", ["info", "{w}/nope.session"], "nope.session: no such session"),
    Row("info-not-a-session", ["info", "{w}/plain"], "not a session", not_a_session),
    Row("info-a-file", ["info", "{w}/gt.txt"], "gt.txt"),
    Row("info-newer-frames", ["info", "{w}/newer.session"], "newer drotrack-annotate", newer_frames),
    Row("info-newer-annotations", ["info", "{w}/s.session"], "annotations.mcap: written with format_version 99", newer_annotations),
    Row("info-newer-journal", ["info", "{w}/s.session"], "journal version 99", newer_journal),
    Row("info-corrupt-journal", ["info", "{w}/s.session"], "journal.jsonl: line", corrupt_journal),
    Row("info-journal-repeated-seq", ["info", "{w}/s.session"], "journal.jsonl: line 2: seq 1000 after seq 1000", journal_repeated_seq),
    Row("track-journal-backwards-seq", ["track", "{w}/s.session", "--box", "9,58,28,28"], "journal.jsonl: line 2: seq 1000 after seq 1001", journal_backwards_seq),
    Row("info-journal-frame-range", ["info", "{w}/s.session"], "journal.jsonl: line 1: frame 99999 out of range", journal_frame_range),
    Row("review-journal-negative-frame", ["review", "{w}/s.session", "--port", "0"], "line 1: frame -5 out of range", journal_negative_frame),
    Row("export-journal-unknown-layer", ["export", "{w}/s.session", "-f", "otb", "-o", "{w}/e"], "line 1: unknown layer 'k y'", journal_unknown_layer),
    Row("import-journal-infinite-time", ["import", "{w}/s.session", "{w}/gt.txt", "-f", "uav123"], "line 1: time inf is not a finite number", journal_infinite_time),
    Row("info-truncated-frames", ["info", "{w}/s.session"], "frames.mcap", truncated_frames),
    Row("info-zero-byte-frames", ["info", "{w}/s.session"], "frames.mcap", zero_byte_frames),
    # queue -----------------------------------------------------------------------------------
    Row("queue-missing", ["queue", "{w}/nope.session"], "nope.session"),
    Row("queue-no-track", ["queue", "{w}/s.session", "--track", "99"], "no track 99"),
    Row("queue-newer-annotations", ["queue", "{w}/s.session"], "format_version 99", newer_annotations),
    # export ----------------------------------------------------------------------------------
    Row("export-missing", ["export", "{w}/nope.session", "-f", "otb", "-o", "{w}/e"], "nope.session"),
    Row("export-bad-format", ["export", "{w}/s.session", "-f", "pascal", "-o", "{w}/e"], "--format", exit_code=2),
    Row("export-output-exists", ["export", "{w}/s.session", "-f", "uav123", "-o", "{w}/out.txt"], "out.txt: already exists"),
    Row("export-no-track", ["export", "{w}/s.session", "-f", "uav123", "--track", "99", "-o", "{w}/e.txt"], "no track 99"),
    Row("export-parent-missing", ["export", "{w}/s.session", "-f", "uav123", "-o", "{w}/a/b/e.txt"], "a/b"),
    Row("export-newer-session", ["export", "{w}/newer.session", "-f", "otb", "-o", "{w}/e"], "newer drotrack-annotate", newer_frames),
    Row("export-newer-annotations", ["export", "{w}/s.session", "-f", "otb", "-o", "{w}/e"], "format_version 99", newer_annotations),
    Row("export-truncated-frames", ["export", "{w}/s.session", "-f", "otb", "-o", "{w}/e"], "frames.mcap", truncated_frames),
    # import ----------------------------------------------------------------------------------
    Row("import-missing", ["import", "{w}/s.session", "{w}/nope.txt", "-f", "uav123"], "nope.txt: no such file"),
    Row("import-short", ["import", "{w}/s.session", "{w}/gt_short.txt", "-f", "uav123"], "gt_short.txt", gt_short),
    Row("import-columns", ["import", "{w}/s.session", "{w}/gt_cols.txt", "-f", "uav123"], "gt_cols.txt:1", gt_three_columns),
    Row("import-binary", ["import", "{w}/s.session", "{w}/gt_bin.txt", "-f", "uav123"], "gt_bin.txt", gt_binary),
    Row("import-dir-for-file", ["import", "{w}/s.session", "{w}/img", "-f", "uav123"], "img"),
    Row("import-unknown-layout", ["import", "{w}/s.session", "{w}/noimg"], "cannot tell the ground-truth format", no_images),
    Row("import-no-track", ["import", "{w}/s.session", "{w}/gt.txt", "-f", "uav123", "--track", "99"], "no track 99"),
    Row("import-mot-bad-row", ["import", "{w}/s.session", "{w}/mot", "-f", "mot"], "gt.txt:2", mot_bad_row),
    Row("import-coco-bad", ["import", "{w}/s.session", "{w}/bad.json", "-f", "coco"], "bad.json", coco_bad),
    Row("import-cvat-bad", ["import", "{w}/s.session", "{w}/bad.xml", "-f", "cvat"], "bad.xml", cvat_bad),
    Row("import-newer-session", ["import", "{w}/newer.session", "{w}/gt.txt", "-f", "uav123"], "newer drotrack-annotate", newer_frames),
    Row("import-newer-journal", ["import", "{w}/s.session", "{w}/gt.txt", "-f", "uav123"], "journal version 99", newer_journal),
    # eval / bench ----------------------------------------------------------------------------
    Row("eval-missing", ["eval", "{w}/nope.txt", "{w}/gt.txt"], "nope.txt: no such file"),
    Row("eval-line-count", ["eval", "{w}/gt_short.txt", "{w}/gt.txt"], "has 5 lines but", gt_short),
    Row("eval-columns", ["eval", "{w}/gt_cols.txt", "{w}/gt.txt"], "gt_cols.txt:1", gt_three_columns),
    Row("eval-gt-is-dir", ["eval", "{w}/gt.txt", "{w}/img"], "img", exit_code=2),
    Row("eval-binary", ["eval", "{w}/gt_bin.txt", "{w}/gt.txt"], "gt_bin.txt", gt_binary),
    Row("bench-missing", ["bench", "{w}/nope", "-t", "drotrack-angular"], "nope"),
    Row("bench-unknown-tracker", ["bench", "{w}", "-t", "goturn9"], "unknown goturn9"),
    Row("bench-no-dataset", ["bench", "{w}/noimg", "-t", "drotrack-angular"], "noimg", no_images),
    Row("bench-output-not-empty", ["bench", "{w}", "-t", "drotrack-angular", "-o", "{w}/img"], "img: already exists"),
    # review / demo ---------------------------------------------------------------------------
    Row("review-missing", ["review", "{w}/nope.session", "--port", "0"], "nope.session"),
    Row("review-not-a-session", ["review", "{w}/plain", "--port", "0"], "not a session", not_a_session),
    Row("review-newer-session", ["review", "{w}/newer.session", "--port", "0"], "newer drotrack-annotate", newer_frames),
    Row("review-busy-port", ["review", "{w}/s.session", "--port", "{port}"], "already in use", busy_port),
    Row("review-session-in-use", ["review", "{w}/s.session", "--port", "0"], "open in another process", session_in_use),
    Row("track-session-in-use", ["track", "{w}/s.session", "--box", "9,58,28,28"], "open in another process", session_in_use),
    Row("import-session-in-use", ["import", "{w}/s.session", "{w}/gt.txt", "-f", "uav123"], "open in another process", session_in_use),
    Row("review-bad-token", ["review", "{w}/s.session", "--port", "0", "--token", "short"], "token"),
    Row("review-bad-reviewer", ["review", "{w}/s.session", "--port", "0", "--reviewer", "<script>"], "reviewer name"),
    # a received session holding links: refused, nothing outside it written -----------------
    Row("track-session-lock-link", ["track", "{w}/s.session", "--box", "9,58,28,28"], ".lock: is a symbolic link", lock_link),
    Row("review-journal-link", ["review", "{w}/s.session", "--port", "0"], "journal.jsonl: is a symbolic link", journal_link),
    Row("track-journal-dangling-link", ["track", "{w}/s.session", "--box", "9,58,28,28"], "journal.jsonl: is a symbolic link", journal_dangling),
    Row("import-runs-link", ["import", "{w}/s.session", "{w}/gt.txt", "-f", "uav123"], "runs: is a symbolic link", runs_link),
    Row("track-annotations-link", ["track", "{w}/s.session", "--box", "9,58,28,28"], "annotations.mcap: is a symbolic link", annotations_link),
    Row("info-journal-link", ["info", "{w}/s.session"], "journal.jsonl: is a symbolic link", journal_link),
    Row("demo-bad-preset", ["demo", "--session", "{w}/demo.session", "--preset", "nope", "--no-serve"], "nope"),
]


def _args(row: Row, w: Path) -> list[str]:
    port = (w / "port").read_text() if (w / "port").exists() else "0"
    return [a.replace("{w}", str(w)).replace("{port}", port) for a in row.args]


def check_one_line_error(output: str, exit_code: int, match: str, expected_code: int | None) -> None:
    """Exit != 0, no traceback, and exactly one ``Error:`` line that names the problem."""
    assert exit_code != 0, output
    if expected_code is not None:
        assert exit_code == expected_code, output
    assert "Traceback" not in output, output
    errors = [line for line in output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, output
    assert match.lower() in errors[0].lower(), f"{match!r} not in {errors[0]!r}"


@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_bad_input_is_one_line_and_changes_nothing(row: Row, world: Path) -> None:
    keep = row.setup(world) if row.setup is not None else None
    try:
        before = snapshot(world)
        res = CliRunner().invoke(main, _args(row, world))
    finally:
        if keep is not None:
            keep.close()  # a listening socket, a session held open
    # An exception other than SystemExit escaped the command: that is a traceback for a user.
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    check_one_line_error(res.output, res.exit_code, row.match, row.exit_code)
    assert snapshot(world) == before, "a failed command changed files"


# A few rows through the real console script: the installed entry point has no traceback either.
SUBPROCESS_ROWS = ["ingest-corrupt-video", "track-box-outside", "info-truncated-frames", "review-busy-port",
                   "ingest-jpeg-bomb", "track-session-lock-link", "info-crafted-frame-count", "ingest-gt-absurd-box",
                   "export-journal-unknown-layer"]


@pytest.mark.parametrize("row_id", SUBPROCESS_ROWS)
def test_console_script_bad_input(row_id: str, world: Path) -> None:
    row = next(r for r in ROWS if r.id == row_id)
    keep = row.setup(world) if row.setup is not None else None
    try:
        before = snapshot(world)
        p = subprocess.run([str(CONSOLE), *_args(row, world)], capture_output=True, text=True, timeout=120,
                           cwd=world, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    finally:
        if keep is not None:
            keep.close()
    assert p.stdout.strip() == "" or "Error" not in p.stdout
    check_one_line_error(p.stderr, p.returncode, row.match, row.exit_code)
    assert p.returncode == 1
    assert snapshot(world) == before
