"""Limits before allocation: crafted frames.mcap, JPEG/PNG/BMP bombs, absurd frame rates.

Each hostile file is built from a real one (a real JPEG, a real frames.mcap written by the
ingest writer) with a few bytes changed, as an attacker would. The refusals are checked
through the CLI in a subprocess (one ``Error:`` line, exit 1, no traceback), and for the
memory claims the subprocess reports its own peak RSS.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from drotrack_annotate.cli import main
from drotrack_annotate.errors import InputError, StoreError
from drotrack_annotate.ingest import ingest
from drotrack_annotate.limits import DEFAULT_MAX_PIXELS, FPS_MAX, FPS_MIN, check_fps, header_size
from drotrack_annotate.session import Session
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.frames import FRAMES_KIND, IMAGE_TOPIC, FrameStore, frame_time_ns
from drotrack_annotate.video import image_size
from tests.sessionkit import bomb_jpeg, lying_frames_mcap, make_session, small_jpeg

W, H = 160, 120


def _patch_chunk_index(path: Path, field: str, value: int) -> None:
    """Overwrite one field of the first ChunkIndex record in the summary section."""
    data = bytearray(path.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    pos = summary_start
    while data[pos] != 0x08:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    p = pos + 9 + 8 + 8  # past opcode, length, message start and end times
    offsets = {"chunk_start_offset": p, "chunk_length": p + 8}
    p += 16
    map_len = struct.unpack_from("<I", data, p)[0]
    p += 4 + map_len
    offsets["message_index_length"] = p
    p += 8
    p += 4 + struct.unpack_from("<I", data, p)[0]  # compression string
    offsets["compressed_size"] = p
    offsets["uncompressed_size"] = p + 8
    struct.pack_into("<Q", data, offsets[field], value)
    path.write_bytes(bytes(data))


def _cli_in_subprocess(args: list[str], env: dict | None = None) -> tuple[int, str, int]:
    """Run the CLI in a fresh interpreter; returns (exit code, output, its own peak RSS in MiB
    (VmHWM of its own address space))."""
    code = (
        "import resource, sys\n"
        "from click.testing import CliRunner\n"
        "from drotrack_annotate.cli import main\n"
        f"r = CliRunner().invoke(main, {args!r})\n"
        "sys.stdout.write(r.output)\n"
        "if r.exception is not None and not isinstance(r.exception, SystemExit):\n"
        "    import traceback; traceback.print_exception(r.exception)\n"
        # VmHWM, not ru_maxrss: Linux carries the parent's high-water mark across fork+exec
        # into ru_maxrss, so a child of a 1 GB pytest would report 1 GB whatever it did.
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]\n"
        "print('RSS', int(hwm) // 1024)\n"
        "sys.exit(r.exit_code)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, **(env or {})})
    out = p.stdout + p.stderr
    rss = int(out.rsplit("RSS ", 1)[1].split()[0]) if "RSS " in out else -1
    return p.returncode, out.rsplit("RSS ", 1)[0], rss


def _one_error(out: str, match: str) -> str:
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1, out
    assert match in errors[0], errors[0]
    return errors[0]


# --------------------------------------------------------------------------------------------
# Crafted frames.mcap
# --------------------------------------------------------------------------------------------
def test_a_small_file_declaring_200_million_frames_is_refused_in_bounded_memory(tmp_path: Path) -> None:
    root = tmp_path / "big.session"
    lying_frames_mcap(root / "frames.mcap", 20, {"frame_count": 200_000_000})
    assert (root / "frames.mcap").stat().st_size < 200_000
    code, out, rss = _cli_in_subprocess(["info", str(root)])
    assert code == 1
    _one_error(out, "declares 200000000 frames")
    # Before the fix: 2.6 GB and a MemoryError. The interpreter with the CLI loaded is far below 1 GiB.
    assert 0 < rss < 1024, f"peak RSS {rss} MiB"
    with pytest.raises(StoreError, match="cannot hold"):
        FrameStore.open(root)


@pytest.mark.parametrize("field", ["message_index_length", "compressed_size", "uncompressed_size", "chunk_length"])
def test_a_chunk_index_declaring_2_to_the_40_bytes_is_refused_before_reading(tmp_path: Path, field: str) -> None:
    root, _ = make_session(tmp_path / "s.session", n=12)
    _patch_chunk_index(root / "frames.mcap", field, 1 << 40)
    with pytest.raises(StoreError, match="chunk") as e:
        with FrameStore.open(root) as fs:
            fs.frame(0)
    assert "frames.mcap" in str(e.value)
    code, out, rss = _cli_in_subprocess(["info", str(root)])
    assert code == 1 and 0 < rss < 1024
    _one_error(out, "frames.mcap")


def test_a_compressed_chunk_cannot_decompress_beyond_what_its_index_declares(tmp_path: Path) -> None:
    """A zstd chunk whose index understates its size (a bomb) is refused, reading at most one
    byte more than declared."""
    from mcap.writer import CompressionType

    root = tmp_path / "z.session"
    root.mkdir()
    with open(root / "frames.mcap", "wb") as fh:
        w = mcapio.open_writer(fh, compression=CompressionType.ZSTD)
        c = mcapio.protobuf_channel(w, IMAGE_TOPIC, CompressedImage)
        for i in range(4):
            t = frame_time_ns(i, 30.0)
            w.add_message(c, t, CompressedImage(format="jpeg", data=small_jpeg() + b"\0" * 50_000).SerializeToString(), t, i)
        mcapio.add_kind_metadata(w, FRAMES_KIND, 1, {"fps": 30.0, "width": W, "height": H, "frame_count": 4})
        w.finish()
    with FrameStore.open(root) as fs:
        assert fs.frame(3).shape == (H, W, 3)  # the honest file reads
    _patch_chunk_index(root / "frames.mcap", "uncompressed_size", 1000)
    with pytest.raises(StoreError, match="not the 1000 its index declares"):
        with FrameStore.open(root) as fs:
            fs.frame(0)


@pytest.mark.parametrize(("meta", "match"), [
    ({"fps": 2e9}, "outside 0.1..1000 fps"),
    ({"fps": 1e-7}, "outside 0.1..1000 fps"),
    ({"fps": float("inf")}, "must be a number"),
    ({"width": 30000, "height": 30000}, "above the limit"),
    ({"width": 0}, "bad frame size"),
    ({"frame_count": -5}, "declares -5 frames"),
])
def test_absurd_frames_metadata_is_refused_on_open(tmp_path: Path, meta: dict, match: str) -> None:
    root = tmp_path / "s.session"
    lying_frames_mcap(root / "frames.mcap", 3, meta)
    with pytest.raises(StoreError, match=match):
        FrameStore.open(root)
    code, out, _rss = _cli_in_subprocess(["info", str(root)])
    assert code == 1
    _one_error(out, match)


# --------------------------------------------------------------------------------------------
# JPEG bombs
# --------------------------------------------------------------------------------------------
def test_the_bomb_is_what_the_issue_describes() -> None:
    data = bomb_jpeg()
    assert len(data) < 1000 and header_size(data) == (30000, 30000)


def test_ingest_refuses_a_jpeg_bomb_from_its_header(tmp_path: Path) -> None:
    d = tmp_path / "img"
    d.mkdir()
    for i in range(3):
        (d / f"{i + 1:04d}.jpg").write_bytes(bomb_jpeg())
    code, out, rss = _cli_in_subprocess(["ingest", str(d), "-o", str(tmp_path / "s.session")])
    assert code == 1 and 0 < rss < 1024
    err = _one_error(out, "0001.jpg: frames are 30000x30000")
    assert "--max-pixels" in err and f"{DEFAULT_MAX_PIXELS:,}" in err
    assert not (tmp_path / "s.session").exists()


@pytest.mark.parametrize("ext", ["png", "bmp"])
def test_image_sizes_come_from_headers_for_other_formats_too(tmp_path: Path, ext: str) -> None:
    p = tmp_path / f"f.{ext}"
    cv2.imwrite(str(p), np.zeros((8, 8, 3), np.uint8))
    data = bytearray(p.read_bytes())
    if ext == "png":
        struct.pack_into(">II", data, 16, 30000, 30000)
    else:
        struct.pack_into("<ii", data, 18, 30000, 30000)
    p.write_bytes(bytes(data))
    assert image_size(p) == (30000, 30000)
    with pytest.raises(InputError, match="above the limit"):
        ingest(tmp_path, tmp_path / "s.session")


def test_max_pixels_lowers_and_raises_the_limit(tmp_path: Path) -> None:
    d = tmp_path / "img"
    d.mkdir()
    cv2.imwrite(str(d / "0001.jpg"), np.zeros((H, W, 3), np.uint8))
    r = CliRunner().invoke(main, ["ingest", str(d), "-o", str(tmp_path / "a"), "--max-pixels", str(W * H - 1)])
    assert r.exit_code == 1 and "above the limit of 19,199 pixels" in r.output
    r = CliRunner().invoke(main, ["ingest", str(d), "-o", str(tmp_path / "a"), "--max-pixels", str(W * H)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["ingest", "--help"])
    assert "--max-pixels" in r.output and "40,000,000" in r.output


def test_a_session_above_the_limit_is_refused_by_track_and_review_unless_raised(tmp_path: Path, monkeypatch) -> None:
    root, _ = make_session(tmp_path / "s.session", n=5)
    monkeypatch.setenv("DROTRACK_MAX_PIXELS", str(W * H - 1))
    for args in (["track", str(root), "--box", "9,58,28,28"], ["review", str(root), "--port", "0"]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 1 and "above the limit of 19,199 pixels" in r.output, r.output
    monkeypatch.setenv("DROTRACK_MAX_PIXELS", str(W * H))
    with Session.open(root, autosave_s=None) as s:
        assert s.frames.frame(0).shape == (H, W, 3)


def test_a_frame_inside_frames_mcap_declaring_more_pixels_than_the_session_is_not_decoded(tmp_path: Path) -> None:
    root = tmp_path / "s.session"
    lying_frames_mcap(root / "frames.mcap", 4, {}, jpg=bomb_jpeg())  # metadata says 160x120
    with FrameStore.open(root) as fs:
        with pytest.raises(StoreError, match="frame 2 is 30000x30000 but the session is 160x120"):
            fs.frame(2)
    code, out, rss = _cli_in_subprocess(["track", str(root), "--box", "9,58,28,28"])
    assert code == 1 and 0 < rss < 1024
    _one_error(out, "30000x30000")


# --------------------------------------------------------------------------------------------
# Frame rates
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fps", ["1e-7", "2e9", "0", "nan", "inf"])
def test_ingest_refuses_an_absurd_fps_with_one_line(tmp_path: Path, fps: str) -> None:
    d = tmp_path / "img"
    d.mkdir()
    cv2.imwrite(str(d / "0001.jpg"), np.zeros((H, W, 3), np.uint8))
    code, out, _rss = _cli_in_subprocess(["ingest", str(d), "-o", str(tmp_path / "s"), "--fps", fps])
    assert code in (1, 2)  # 2: click's range check; 1: NaN, which compares inside every range
    _one_error(out, "--fps")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("fps", [1e-7, 2e9, 0.0, float("nan")])
def test_the_library_refuses_an_absurd_fps_too(tmp_path: Path, fps: float) -> None:
    with pytest.raises(InputError, match="frame rate"):
        make_session(tmp_path / "s", n=3, fps=fps)
    d = tmp_path / "img"
    d.mkdir(exist_ok=True)
    cv2.imwrite(str(d / "0001.jpg"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(InputError, match="frame rate"):
        ingest(d, tmp_path / "t", fps=fps)


def test_the_stated_fps_range_holds_at_its_ends(tmp_path: Path) -> None:
    assert check_fps(FPS_MIN) == 0.1 and check_fps(FPS_MAX) == 1000.0
    for fps in (FPS_MIN, FPS_MAX):
        root, _ = make_session(tmp_path / f"s{fps}", n=3, fps=fps)
        with FrameStore.open(root) as fs:
            assert fs.info.fps == fps and fs.frame(2).shape == (H, W, 3)
    assert json.dumps(FPS_MIN)  # the range is plain numbers, stated in --help
    assert f"{FPS_MIN:g}..{FPS_MAX:g}" in CliRunner().invoke(main, ["ingest", "--help"]).output
