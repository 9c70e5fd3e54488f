"""ingest / info through the real CLI (click's CliRunner) on synthetic and real sequences."""

from __future__ import annotations

import contextlib
import errno
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio
from drotrack_annotate.cli import main
from drotrack_annotate.store import frames as frames_mod
from drotrack_annotate.store.frames import FrameStore, read_imported_gt
from drotrack_annotate.synth import index_frames, read_frame_index, write_folder, write_video

N, W, H = 24, 320, 240
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    return list(index_frames(N, W, H, seed=9))


def run(*args: str | Path) -> "click.testing.Result":  # type: ignore[name-defined]  # noqa: F821
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_one_line_error(res, *fragments: str) -> None:  # type: ignore[no-untyped-def]
    assert res.exit_code != 0
    out = res.output.strip()
    assert len(out.splitlines()) == 1 and out.startswith("Error: "), out
    assert "Traceback" not in out
    for f in fragments:
        assert f in out, out


def no_leftovers(parent: Path) -> None:
    assert not [p.name for p in parent.iterdir() if p.name.startswith(".")], "temporary folders left behind"


def test_png_folder_round_trip(tmp_path: Path, frames: list[np.ndarray]) -> None:
    src = tmp_path / "pngs"
    write_folder(frames, src, ".png")
    res = run("ingest", src, "-o", tmp_path / "s", "--fps", "12", "--quality", "95")
    assert res.exit_code == 0, res.output
    assert res.output.strip() == f"{tmp_path / 's'}: {N} frames {W}x{H} at 12 fps"
    with FrameStore.open(tmp_path / "s") as fs:
        assert (len(fs), fs.info.fps, fs.info.name) == (N, 12.0, "pngs")
        for i, img in fs.iter_frames():
            diff = np.abs(img.astype(int) - frames[i].astype(int))
            assert diff.mean() < 2.5 and cv2.PSNR(img, frames[i]) > 35  # JPEG q95 of lossless input
            assert read_frame_index(img) == i
    no_leftovers(tmp_path)


def test_jpeg_folder_bytes_identical(tmp_path: Path, frames: list[np.ndarray]) -> None:
    src = tmp_path / "seq" / "img"
    write_folder(frames, src, ".jpg", digits=4)
    assert run("ingest", tmp_path / "seq", "-o", tmp_path / "s").exit_code == 0
    files = sorted(src.iterdir())
    with FrameStore.open(tmp_path / "s") as fs:
        assert fs.info.name == "seq"
        assert [fs.jpeg(i) for i in range(len(fs))] == [p.read_bytes() for p in files]


def test_video_round_trip_with_gt(tmp_path: Path, frames: list[np.ndarray]) -> None:
    video = tmp_path / "clip.avi"
    write_video(frames, video, 25.0, "MJPG")
    gt = tmp_path / "gt.txt"
    gt.write_text("".join("NaN,NaN,NaN,NaN\n" if i == 5 else f"{i + 1},{i + 2},30,20\n" for i in range(N)))
    res = run("ingest", video, "--gt", gt, "-o", tmp_path / "s")
    assert res.exit_code == 0, res.output
    with FrameStore.open(tmp_path / "s") as fs:
        assert (len(fs), fs.info.fps, fs.info.width, fs.info.height) == (N, 25.0, W, H)
        assert [read_frame_index(fs.frame(i)) for i in (23, 0, 11)] == [23, 0, 11]
        assert [read_frame_index(f) for _, f in fs.iter_frames()] == list(range(N))  # every frame, in order
    assert read_imported_gt(tmp_path / "s") == boxio.read_boxes(gt)
    assert read_imported_gt(tmp_path / "s")[5] is None

    info = json.loads(run("info", tmp_path / "s", "--json").output)
    assert (info["frames"], info["width"], info["height"], info["fps"]) == (N, W, H, 25.0)
    assert info["topics"] == {"/camera/image/compressed": N, "/groundtruth/annotations": N, "/groundtruth/box": N}
    assert info["source"] == str(video.resolve()) and info["ground_truth"] == str(gt)
    text = run("info", tmp_path / "s").output
    assert "frames:" in text and f"{N}" in text and "/groundtruth/box:" in text and "320" in text


def test_sample_clip(tmp_path: Path) -> None:
    """The committed sample: 240 frames, gt imported, exactly what sample_gt.txt says."""
    res = run("ingest", REPO / "sample_data" / "sample.mp4", "--gt", REPO / "sample_data" / "sample_gt.txt",
              "-o", tmp_path / "s", "--quiet")
    assert res.exit_code == 0, res.output
    info = json.loads(run("info", tmp_path / "s", "--json").output)
    assert (info["frames"], info["width"], info["height"], info["fps"]) == (240, 640, 360, 30.0)
    assert read_imported_gt(tmp_path / "s") == boxio.read_boxes(REPO / "sample_data" / "sample_gt.txt")


def test_real_dtb70_sequence(tmp_path: Path, shared_data: Path) -> None:
    seq = shared_data / "Gull2"
    res = run("ingest", seq, "--gt", seq / "Gull2.txt", "-o", tmp_path / "gull2")
    assert res.exit_code == 0, res.output
    with FrameStore.open(tmp_path / "gull2") as fs:
        assert (len(fs), fs.info.width, fs.info.height) == (237, 1280, 720)
        for i in (0, 118, 236):
            assert fs.jpeg(i) == (seq / "img" / f"{i + 1:05d}.jpg").read_bytes()
    assert read_imported_gt(tmp_path / "gull2") == boxio.read_boxes(seq / "Gull2.txt")


def test_real_uav123_flat_folder(tmp_path: Path, shared_data: Path) -> None:
    res = run("ingest", shared_data / "wakeboard10" / "img", "--fps", "10", "-o", tmp_path / "w")
    assert res.exit_code == 0, res.output
    info = json.loads(run("info", tmp_path / "w", "--json").output)
    assert (info["frames"], info["fps"], info["name"]) == (157, 10.0, "wakeboard10")


# -- bad input -------------------------------------------------------------------------------
def test_missing_and_unreadable_sources(tmp_path: Path) -> None:
    assert_one_line_error(run("ingest", tmp_path / "nope.mp4", "-o", tmp_path / "s"), "nope.mp4", "no such file")
    (tmp_path / "zero.mp4").write_bytes(b"")
    assert_one_line_error(run("ingest", tmp_path / "zero.mp4", "-o", tmp_path / "s"), "zero.mp4", "empty file")
    (tmp_path / "junk.mkv").write_bytes(os.urandom(5000))
    assert_one_line_error(run("ingest", tmp_path / "junk.mkv", "-o", tmp_path / "s"), "junk.mkv", "cannot open as a video")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(run("ingest", tmp_path / "empty", "-o", tmp_path / "s"), "empty", "no image frames")
    assert not (tmp_path / "s").exists()
    no_leftovers(tmp_path)


def test_mixed_frame_sizes(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames[:3], tmp_path / "mixed", ".png")
    cv2.imwrite(str(tmp_path / "mixed" / "000004.png"), frames[3][:, :200])
    assert_one_line_error(run("ingest", tmp_path / "mixed", "-o", tmp_path / "s"), "000004.png", "mixed frame sizes")


@pytest.mark.parametrize(
    "gt_text, fragments",
    [
        ("1,1,5,5\n" * (N - 1), [f"{N - 1} lines but the sequence has {N} frames"]),
        ("1,1,5,5\n" * (N + 3), [f"{N + 3} lines but the sequence has {N} frames"]),
        ("1,1,5\n" * N, ["gt.txt:1", "expected 4 values"]),
        ("1,1,5,5,7\n" * N, ["expected 4 values"]),
        ("a,b,c,d\n" * N, ["not a number"]),
        # Ground truth for another resolution (here: of a 4x larger original).
        ("1,1,5,5\n" * (N - 1) + "400,300,20,20\n", [f"row {N} (frame {N - 1})", "400,300,20,20", f"outside the {W}x{H} frame"]),
    ],
)
@pytest.mark.parametrize("kind", ["folder", "video"])
def test_bad_ground_truth(tmp_path: Path, frames: list[np.ndarray], gt_text: str, fragments: list[str], kind: str) -> None:
    if kind == "folder":
        src = tmp_path / "f"
        write_folder(frames, src, ".jpg")
    else:
        src = tmp_path / "v.avi"
        write_video(frames, src, 25.0, "MJPG")
    (tmp_path / "gt.txt").write_text(gt_text)
    assert_one_line_error(run("ingest", src, "--gt", tmp_path / "gt.txt", "-o", tmp_path / "s"), *fragments)
    assert not (tmp_path / "s").exists()
    no_leftovers(tmp_path)


def test_existing_output_and_force(tmp_path: Path, frames: list[np.ndarray]) -> None:
    write_folder(frames, tmp_path / "a", ".jpg")
    write_folder(frames[:10], tmp_path / "b", ".jpg")
    assert run("ingest", tmp_path / "a", "-o", tmp_path / "s").exit_code == 0
    assert_one_line_error(run("ingest", tmp_path / "b", "-o", tmp_path / "s"), "already exists", "--force")
    with FrameStore.open(tmp_path / "s") as fs:
        assert len(fs) == N  # untouched
    (tmp_path / "s" / "annotations.mcap").write_bytes(b"old")
    # A session holding labels is never replaced by --force alone: labelling hours are dearer.
    assert_one_line_error(run("ingest", tmp_path / "b", "-o", tmp_path / "s", "--force"), "holds labels", "--discard-labels")
    assert (tmp_path / "s" / "annotations.mcap").read_bytes() == b"old"
    # With --discard-labels, a session's other files go too.
    assert run("ingest", tmp_path / "b", "-o", tmp_path / "s", "--force", "--discard-labels").exit_code == 0
    with FrameStore.open(tmp_path / "s") as fs:
        assert len(fs) == 10
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == ["frames.mcap"]
    # --force never deletes a folder that is not a session.
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "thesis.tex").write_text("precious")
    assert_one_line_error(run("ingest", tmp_path / "a", "-o", tmp_path / "docs", "--force"), "not a session")
    assert (tmp_path / "docs" / "thesis.tex").read_text() == "precious"
    (tmp_path / "file").write_text("x")
    assert_one_line_error(run("ingest", tmp_path / "a", "-o", tmp_path / "file", "--force"), "not a folder")
    assert_one_line_error(run("ingest", tmp_path / "a", "-o", tmp_path / "no" / "such" / "s"), "parent folder")
    assert_one_line_error(run("ingest", tmp_path / "s", "-o", tmp_path / "s", "--force"), "is inside the output")
    with FrameStore.open(tmp_path / "s") as fs:
        assert len(fs) == 10
    # A session is a source too: re-ingesting copies its JPEGs unchanged.
    assert run("ingest", tmp_path / "s", "-o", tmp_path / "copy").exit_code == 0
    with FrameStore.open(tmp_path / "s") as a, FrameStore.open(tmp_path / "copy") as b:
        assert [a.jpeg(i) for i in range(10)] == [b.jpeg(i) for i in range(10)]
    no_leftovers(tmp_path)


def test_disk_full_keeps_old_session(tmp_path: Path, frames: list[np.ndarray], monkeypatch: pytest.MonkeyPatch) -> None:
    write_folder(frames, tmp_path / "a", ".jpg")
    assert run("ingest", tmp_path / "a", "-o", tmp_path / "s").exit_code == 0
    before = (tmp_path / "s" / "frames.mcap").read_bytes()
    real_atomic_write = frames_mod.atomic_write

    class FullDisk:
        """A file that accepts 20 KiB, then fails like a full disk."""

        def __init__(self, fh) -> None:  # type: ignore[no-untyped-def]
            self._fh, self._left = fh, 20 * 1024

        def write(self, data) -> int:  # type: ignore[no-untyped-def]
            self._left -= len(data)
            if self._left < 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "s"))
            return self._fh.write(data)

        def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
            return getattr(self._fh, name)

    @contextlib.contextmanager
    def full_disk(path, mode="wb"):  # type: ignore[no-untyped-def]
        with real_atomic_write(path, mode) as fh:
            yield FullDisk(fh)

    monkeypatch.setattr(frames_mod, "atomic_write", full_disk)
    res = run("ingest", tmp_path / "a", "-o", tmp_path / "s", "--force")
    assert_one_line_error(res, "No space left on device")
    assert (tmp_path / "s" / "frames.mcap").read_bytes() == before
    no_leftovers(tmp_path)


def test_cli_validation(tmp_path: Path) -> None:
    res = run("ingest", tmp_path, "-o", tmp_path / "s", "--quality", "0")
    assert res.exit_code == 2 and "--quality" in res.output
    res = run("ingest", tmp_path, "-o", tmp_path / "s", "--fps", "-3")
    assert res.exit_code == 2 and "--fps" in res.output
    assert run("ingest", tmp_path).exit_code == 2  # -o is required
    assert_one_line_error(run("info", tmp_path / "none"), "no such session")
    (tmp_path / "x").mkdir()
    assert_one_line_error(run("info", tmp_path / "x"), "not a session")
    (tmp_path / "x" / "frames.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 100)
    assert_one_line_error(run("info", tmp_path / "x"), "frames.mcap", "not a complete MCAP file")


def test_help_has_examples() -> None:
    for cmd in ("ingest", "info"):
        res = run(cmd, "--help")
        assert res.exit_code == 0 and "drotrack-annotate " + cmd in res.output


def test_progress_callback_and_cancel(tmp_path: Path, frames: list[np.ndarray]) -> None:
    import threading

    from drotrack_annotate.errors import InputError
    from drotrack_annotate.ingest import ingest

    write_folder(frames, tmp_path / "a", ".png")
    calls: list[tuple[int, int]] = []
    info = ingest(tmp_path / "a", tmp_path / "s", progress=lambda d, t: calls.append((d, t)))
    assert info.frame_count == N and calls == [(i, N) for i in range(1, N + 1)]
    cancel = threading.Event()

    def stop_at_5(done: int, total: int) -> None:
        if done == 5:
            cancel.set()

    with pytest.raises(InputError, match="cancelled at frame 5"):
        ingest(tmp_path / "a", tmp_path / "s2", progress=stop_at_5, cancel=cancel)
    assert not (tmp_path / "s2").exists()

    def ctrl_c(done: int, total: int) -> None:
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest(tmp_path / "a", tmp_path / "s", progress=ctrl_c, force=True)
    assert len(list((tmp_path / "s").iterdir())) == 1  # the earlier session is intact
    no_leftovers(tmp_path)
    # The read-ahead thread stopped with the ingest, not at garbage collection.
    assert all(t.name != "frame-read-ahead" for t in threading.enumerate())


def test_progress_bar_only_on_a_terminal() -> None:
    import io

    from drotrack_annotate.cli.cmd_ingest import progress_bar

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    bar, update = progress_bar(0, quiet=False, desc="ingest")
    assert bar.disable  # pytest's stderr is not a terminal
    bar.close()
    tty = Tty()
    bar, update = progress_bar(0, quiet=True, desc="ingest", file=tty)
    assert bar.disable
    bar.close()
    bar, update = progress_bar(0, quiet=False, desc="ingest", file=tty)
    update(3, 10)
    update(12, 10)  # a video's estimated count can be short: the total grows with it
    assert (bar.n, bar.total) == (12, 12)
    bar.refresh()
    assert "frame/s" in tty.getvalue() and "12/12" in tty.getvalue()
    bar.close()
