"""video.py: frame sources by exact index (video files, image folders, sessions) and bad input."""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate.errors import SourceError
from drotrack_annotate.store.frames import FrameOutOfRange, write_frames
from drotrack_annotate.synth import index_frames, read_frame_index, write_folder, write_video
from drotrack_annotate.video import (
    FolderSource,
    SessionSource,
    VideoSource,
    encode_jpeg,
    image_size,
    jpeg_header,
    list_frame_files,
    natural_key,
    open_source,
)

N, W, H = 30, 320, 240


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    return list(index_frames(N, W, H, seed=5))


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory, frames: list[np.ndarray]) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("videos")
    out = {}
    for ext, fourcc in ((".mp4", "mp4v"), (".avi", "MJPG"), (".mkv", "FFV1"), (".mov", "mp4v")):
        p = d / f"clip{ext}"
        assert write_video(frames, p, 25.0, fourcc) == N
        out[ext] = p
    return out


def test_natural_sort() -> None:
    names = ["10.jpg", "2.jpg", "1.jpg", "img10.png", "img9.png", "a.jpg", "0001.jpg"]
    assert sorted(names, key=natural_key) == ["1.jpg", "0001.jpg", "2.jpg", "10.jpg", "a.jpg", "img9.png", "img10.png"]


@pytest.mark.parametrize("ext", [".mp4", ".avi", ".mkv", ".mov"])
def test_video_random_access_and_count(videos: dict[str, Path], ext: str) -> None:
    with open_source(videos[ext]) as src:
        assert isinstance(src, VideoSource)
        assert (src.width, src.height, src.fps) == (W, H, 25.0)
        assert len(src) == N and src.info.frame_count == N
        for i in random.Random(0).sample(range(N), 8):  # backwards and forwards
            assert read_frame_index(src.frame(i)) == i
        assert [read_frame_index(f) for _, f in src.iter_frames(20, 25)] == list(range(20, 25))
        with pytest.raises(FrameOutOfRange):
            src.frame(N)


def test_lossless_video_pixels(videos: dict[str, Path], frames: list[np.ndarray]) -> None:
    # FFV1 is lossless up to the BGR<->YUV conversion FFmpeg does.
    with open_source(videos[".mkv"]) as src:
        for i, f in src.iter_frames():
            assert np.abs(f.astype(int) - frames[i].astype(int)).mean() < 2.0


def test_video_count_is_decoded_not_trusted(tmp_path: Path, videos: dict[str, Path]) -> None:
    """A truncated AVI still says 30 frames in its header; only 60 % of them decode."""
    data = videos[".avi"].read_bytes()
    p = tmp_path / "truncated.avi"
    p.write_bytes(data[: int(len(data) * 0.6)])
    with open_source(p) as src:
        assert src.length_hint() == N  # what the container claims
        n = len(src)
        assert 0 < n < N
        assert read_frame_index(src.frame(n - 1)) == n - 1
        assert [i for i, _ in src.iter_frames()] == list(range(n))


def test_video_fps_override(videos: dict[str, Path]) -> None:
    with open_source(videos[".mp4"], fps=10) as src:
        assert src.fps == 10.0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d: d / "missing.mp4", "no such file or folder"),
        (lambda d: _write(d / "zero.mp4", b""), "empty file"),
        (lambda d: _write(d / "noise.mp4", random.Random(0).randbytes(20000)), "cannot open as a video"),
        (lambda d: _write(d / "text.avi", b"this is not a video\n" * 100), "cannot open as a video|no decodable"),
        (lambda d: _png(d / "one.png"), "single image"),
    ],
)
def test_bad_video_input(tmp_path: Path, make, match: str) -> None:  # type: ignore[no-untyped-def]
    p = make(tmp_path)
    with pytest.raises(SourceError, match=match) as e:
        open_source(p)
    assert str(p) in str(e.value)


def test_truncated_mp4_is_refused(tmp_path: Path, videos: dict[str, Path]) -> None:
    data = videos[".mp4"].read_bytes()
    p = _write(tmp_path / "cut.mp4", data[: len(data) // 2])  # the moov atom is at the end
    with pytest.raises(SourceError, match="cut.mp4"):
        open_source(p)


def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def _png(p: Path) -> Path:
    cv2.imwrite(str(p), np.zeros((8, 8, 3), np.uint8))
    return p


# -- image folders ---------------------------------------------------------------------------
def test_png_folder_exact_pixels(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames, tmp_path, ".png")
    with open_source(tmp_path) as src:
        assert isinstance(src, FolderSource)
        assert (len(src), src.width, src.height, src.fps, src.name) == (N, W, H, 30.0, tmp_path.name)
        for i in random.Random(1).sample(range(N), 10):
            assert np.array_equal(src.frame(i), frames[i])
        assert [i for i, _ in src.iter_frames(3, 7)] == [3, 4, 5, 6]
        # PNG frames are encoded at the requested quality for the store.
        jpgs = list(src.iter_jpeg(quality=95))
        assert len(jpgs) == N and all(j[:2] == b"\xff\xd8" for j in jpgs)


def test_jpeg_folder_passes_bytes_through(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames, tmp_path, ".jpg")
    files = list_frame_files(tmp_path)
    with open_source(tmp_path) as src:
        assert list(src.iter_jpeg(quality=10)) == [p.read_bytes() for p in files]


def test_otb_layout_and_natural_order(tmp_path: Path, frames: list[np.ndarray]) -> None:
    """``<seq>/img/`` (OTB/DTB70) found from the sequence folder; unpadded names in number order."""
    img = tmp_path / "Bird1" / "img"
    img.mkdir(parents=True)
    for i in range(12):
        cv2.imwrite(str(img / f"{i + 1}.png"), frames[i])
    (img / ".hidden.png").write_bytes(b"junk")  # ignored
    (img / "notes.txt").write_text("ignored")
    for path in (tmp_path / "Bird1", img):
        with open_source(path) as src:
            assert src.name == "Bird1"
            assert [read_frame_index(f) for _, f in src.iter_frames()] == list(range(12))


def test_empty_and_mixed_folders(tmp_path: Path, frames: list[np.ndarray]) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no frames here")
    with pytest.raises(SourceError, match="no image frames") as e:
        open_source(empty)
    assert str(empty) in str(e.value)
    mixed = tmp_path / "mixed"
    write_folder(frames[:3], mixed, ".jpg")
    cv2.imwrite(str(mixed / "000004.jpg"), frames[3][:200, :300])
    with pytest.raises(SourceError, match=r"000004\.jpg: frame is 300x200 but 000001\.jpg is 320x240"):
        open_source(mixed)
    mixed_png = tmp_path / "mixed_png"
    write_folder(frames[:2], mixed_png, ".png")
    cv2.imwrite(str(mixed_png / "000003.png"), frames[2][:, :100])
    with pytest.raises(SourceError, match=r"000003\.png: frame is 100x240"):
        open_source(mixed_png)


def test_corrupt_jpeg_in_folder_named(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames[:4], tmp_path, ".jpg")
    bad = tmp_path / "000003.jpg"
    bad.write_bytes(bad.read_bytes()[:300])  # header intact, data cut
    with open_source(tmp_path) as src:
        with pytest.raises(SourceError, match="000003.jpg"):
            list(src.iter_jpeg())
        with pytest.raises(SourceError, match="000003.jpg"):
            src.frame(2)


def test_image_headers(tmp_path: Path, frames: list[np.ndarray]) -> None:
    jpg = encode_jpeg(frames[0])
    assert jpeg_header(jpg) == (W, H, 3)
    assert jpeg_header(encode_jpeg(cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY))) == (W, H, 1)
    assert jpeg_header(b"not a jpeg") is None
    for ext in (".png", ".jpg", ".bmp"):
        p = tmp_path / f"a{ext}"
        cv2.imwrite(str(p), frames[0][:100, :150])
        assert image_size(p) == (150, 100)


# -- sessions ----------------------------------------------------------------------------------
def test_session_source(tmp_path: Path, frames: list[np.ndarray]) -> None:
    jpgs = [encode_jpeg(f) for f in frames]
    write_frames(tmp_path / "frames.mcap", jpgs, fps=12.5, width=W, height=H, name="s")
    for path in (tmp_path, tmp_path / "frames.mcap"):
        with open_source(path) as src:
            assert isinstance(src, SessionSource)
            assert (len(src), src.fps, src.name) == (N, 12.5, "s")
            assert read_frame_index(src.frame(17)) == 17
            assert list(src.iter_jpeg()) == jpgs
            assert [i for i, _ in src.iter_frames(28)] == [28, 29]


def test_real_sequences(shared_data: Path) -> None:
    with open_source(shared_data / "Gull2") as src:  # DTB70: <seq>/img/00001.jpg
        assert (len(src), src.width, src.height, src.name) == (237, 1280, 720, "Gull2")
        assert src.frame(236).shape == (720, 1280, 3)
    with open_source(shared_data / "wakeboard10" / "img") as src:  # UAV123 numbering
        assert (len(src), src.name) == (157, "wakeboard10")
        assert src.files[0].name == "000001.jpg" and src.files[-1].name == "000157.jpg"


def test_unreadable_file_in_folder(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames[:3], tmp_path, ".png")
    shutil.copy(tmp_path / "000001.png", tmp_path / "000004.png")
    (tmp_path / "000005.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")  # a PNG signature, no IHDR
    with pytest.raises(SourceError, match="000005.png"):
        open_source(tmp_path)
