"""``track``'s frame path: frames decoded ahead on threads give exactly the boxes of a plain
loop, the threads stop on an error, Ctrl-C or an early stop, and a corrupt frame in the middle
keeps the frames tracked before it.

The reference for "the same boxes" is the tracker fed by a plain loop that decodes each file
with ``cv2.imread`` when its turn comes (no prefetch, no threads): any reordering, dropped or
shared frame buffer in the prefetch would change a box.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from drotrack_annotate import boxio
from drotrack_annotate.synth import make_sequence, write_folder
from drotrack_annotate.tracker.run import LoopClock, track_sequence
from drotrack_annotate.types import TrackStatus
from drotrack_annotate.video import decode_ahead, list_frame_files, open_source
from tests.test_interrupt import Proc

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
GULL2 = SHARED / "Gull2"
CONSOLE = Path(sys.executable).with_name("drotrack-annotate")


class PlainFrames:
    """Each frame read with cv2.imread when the loop asks for it: the reference path."""

    def __init__(self, folder: Path) -> None:
        self.files = list_frame_files(folder)

    def __len__(self) -> int:
        return len(self.files)

    def frame(self, i: int) -> np.ndarray:
        img = cv2.imread(str(self.files[i]), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        assert img is not None
        return img


def results(source, box, start: int = 0, preset: str = "angular") -> list[tuple]:  # noqa: ANN001
    return [(i, r.box.as_tuple() if r.box is not None else None, r.status.value, r.confidence)
            for i, r in track_sequence(source, box, preset, start)]


def decode_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("frame-decode")]


#: How frames are decoded ahead, whatever the machine's load and cores: one read-ahead thread
#: (a busy 2-core machine), one worker with the tracker's thread helping (2 idle cores),
#: three workers (a bigger machine).
DECODE_MODES = {"one-thread": (1, False), "helping": (1, True), "pool": (3, True)}


@pytest.fixture(params=sorted(DECODE_MODES))
def decode_mode(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    import drotrack_annotate.video as video

    workers, spare = DECODE_MODES[request.param]
    monkeypatch.setattr(video, "decode_workers", lambda: workers)
    monkeypatch.setattr(video, "spare_core", lambda: spare)
    return request.param


@pytest.fixture(scope="module")
def synth_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    seq = make_sequence(60, 640, 360, seed=3)
    folder = tmp_path_factory.mktemp("synth") / "img"
    write_folder(iter(seq), folder, ext=".jpg", quality=90)
    return folder, seq.boxes


# --------------------------------------------------------------------------------------------
# The same boxes, bit for bit
# --------------------------------------------------------------------------------------------
@pytest.mark.skipif(not GULL2.is_dir(), reason="needs ../shared/data/Gull2")
def test_real_sequence_same_boxes_as_a_plain_loop(decode_mode: str) -> None:
    box = boxio.read_boxes(GULL2 / "Gull2.txt")[0]
    assert box is not None
    with open_source(GULL2 / "img") as src:
        got = results(src, box)
    ref = results(PlainFrames(GULL2 / "img"), box)
    assert len(got) == 237
    assert got == ref  # boxes, statuses and confidences: exact floats


def test_synthetic_sequence_same_boxes_as_a_plain_loop_from_a_later_frame(synth_folder: tuple[Path, list], decode_mode: str) -> None:
    folder, gt = synth_folder
    with open_source(folder) as src:
        got = results(src, gt[5], start=5)
    ref = results(PlainFrames(folder), gt[5], start=5)
    assert [i for i, *_ in got] == list(range(5, 60))
    assert got == ref
    assert sum(1 for _, b, *_ in got if b is not None) > 40, "the tracker follows the car (not an all-lost run)"


@pytest.mark.skipif(not GULL2.is_dir(), reason="needs ../shared/data/Gull2")
def test_cli_box_file_matches_the_plain_loop(tmp_path: Path) -> None:
    out = tmp_path / "boxes.txt"
    p = subprocess.run([str(CONSOLE), "track", str(GULL2 / "img"), "--gt", str(GULL2 / "Gull2.txt"), "-o", str(out),
                        "--quiet", "--json-stats"], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    box = boxio.read_boxes(GULL2 / "Gull2.txt")[0]
    ref = [r.box if r.status is not TrackStatus.LOST else None for _i, r in track_sequence(PlainFrames(GULL2 / "img"), box, "angular")]
    ref_file = tmp_path / "ref.txt"
    boxio.write_boxes(ref_file, ref)
    assert out.read_bytes() == ref_file.read_bytes()
    split = __import__("json").loads(p.stdout.splitlines()[-1])["split_s"]
    # The split names where the time went; its parts lie within the loop they are part of.
    assert set(split) == {"open_s", "engine_load_s", "frames_wait_s", "engine_s", "update_s", "update_thread_cpu_s", "loop_s", "write_s"}
    assert 0 < split["engine_s"] and split["frames_wait_s"] + split["engine_s"] <= split["loop_s"]
    # One thread's CPU in the update calls: not more than their wall time (DroTrack runs on one
    # OpenCV thread), the 4-decimal rounding allowed for.
    assert 0 < split["update_thread_cpu_s"] <= split["update_s"] + 1e-4 and split["update_s"] <= split["engine_s"]


def test_cli_default_preset_does_not_import_torch(synth_folder: tuple[Path, list], tmp_path: Path) -> None:
    # Start-up is part of `track`'s speed: torch (a second of imports) only for presets that use it.
    folder, gt = synth_folder
    code = (
        "import sys; from drotrack_annotate.cli import main\n"
        "try:\n"
        f"    main(['track', {str(folder)!r}, '--box', {boxio.format_box(gt[0])!r}, '-o', {str(tmp_path / 'b.txt')!r}, '--quiet'])\n"
        "except SystemExit as e:\n"
        "    assert e.code in (0, None), e.code\n"
        "print('torch' in sys.modules, 'cv2' in sys.modules)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", "True"]
    assert len(boxio.read_boxes(tmp_path / "b.txt")) == 60


def test_session_retrack_same_boxes_as_a_plain_loop(synth_folder: tuple[Path, list], tmp_path: Path, decode_mode: str) -> None:
    # `track SESSION`: the stored JPEGs decoded ahead by the session's own loop.
    from drotrack_annotate.ingest import ingest
    from drotrack_annotate.session import Session

    folder, gt = synth_folder
    root = tmp_path / "s.session"
    ingest(folder, root)
    with Session.open(root, autosave_s=None) as s:
        tid = s.add_track("car")
        s.set_box(tid, 0, gt[0])
        rid = s.retrack(tid, 0, preset="angular")
        diags = s.run_data(rid).diagnostics
    got = [(f, tuple(diags[f][0]["box"]) if diags[f][0]["box"] is not None else None, diags[f][0]["score"]) for f in sorted(diags)]
    ref = [(i, b, c) for i, b, _st, c in results(PlainFrames(folder), gt[0])][1:]  # the init frame is a keyframe
    assert [f for f, *_ in got] == list(range(1, 60))
    assert got == ref


def test_loop_clock_accounts_the_waits_and_the_engine(synth_folder: tuple[Path, list]) -> None:
    folder, gt = synth_folder
    clock = LoopClock()
    with open_source(folder) as src:
        n = sum(1 for _ in track_sequence(src, gt[0], "angular", clock=clock))
    assert n == 60
    assert clock.engine_s > 0 and clock.frames_s > 0


# --------------------------------------------------------------------------------------------
# decode_ahead: order, bounded memory, clean stops
# --------------------------------------------------------------------------------------------
class Jobs:
    """Numbered jobs that record how many have started; job ``fail_at`` raises."""

    def __init__(self, n: int, fail_at: int | None = None, exc: BaseException | None = None) -> None:
        self.n, self.fail_at, self.exc = n, fail_at, exc
        self.started = 0
        self.submitted = 0
        self.lock = threading.Lock()

    def job(self, i: int):  # noqa: ANN201
        def run() -> int:
            with self.lock:
                self.started += 1
            if i == self.fail_at:
                raise self.exc or ValueError(f"job {i} failed")
            return i

        return run

    def __iter__(self):  # noqa: ANN204
        for i in range(self.n):
            self.submitted += 1
            yield self.job(i)


def test_decode_ahead_in_order_with_bounded_look_ahead() -> None:
    jobs = Jobs(100)
    seen = []
    for x in decode_ahead(jobs, workers=3, depth=5):
        seen.append(x)
        # Never more than `depth` results decoded or waiting beyond what was consumed.
        assert jobs.submitted - len(seen) <= 5
    assert seen == list(range(100))
    assert decode_threads() == []


def test_decode_ahead_error_comes_after_the_earlier_results_and_stops_the_threads() -> None:
    jobs = Jobs(50, fail_at=20)
    seen = []
    with pytest.raises(ValueError, match="job 20 failed"):
        for x in decode_ahead(jobs, workers=2, depth=4):
            seen.append(x)
    assert seen == list(range(20))
    assert decode_threads() == []
    assert jobs.submitted <= 20 + 4, "no job far beyond the failure was started"


def test_decode_ahead_early_stop_and_interrupt_join_the_threads() -> None:
    jobs = Jobs(1000)
    it = decode_ahead(jobs, workers=2, depth=6)
    assert [next(it) for _ in range(10)] == list(range(10))
    it.close()  # type: ignore[attr-defined]
    assert decode_threads() == []
    assert jobs.started <= 16
    # Ctrl-C inside a decode reaches the consumer as itself, and the threads are gone.
    jobs = Jobs(1000, fail_at=7, exc=KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        for _ in decode_ahead(jobs, workers=2, depth=6):
            pass
    assert decode_threads() == []


def test_decode_ahead_consumer_runs_a_later_job_instead_of_waiting() -> None:
    # Job 0 runs on the one worker until job 1 has run: only the consumer's thread can run
    # job 1 (the worker is busy), so this finishes only if the consumer helps instead of waiting.
    started0, ran1 = threading.Event(), threading.Event()
    where: dict[int, str] = {}

    def job0() -> int:
        where[0] = threading.current_thread().name
        started0.set()
        assert ran1.wait(120), "the consumer never ran job 1 while job 0 waited for it"
        return 0

    def job1() -> int:
        where[1] = threading.current_thread().name
        ran1.set()
        return 1

    def jobs():  # noqa: ANN202
        yield job0
        assert started0.wait(120)  # job 0 is on the worker before job 1 is queued
        yield job1
        yield lambda: 2

    assert list(decode_ahead(jobs(), workers=1, depth=4)) == [0, 1, 2]
    assert where[0].startswith("frame-decode") and where[1] == threading.current_thread().name
    assert decode_threads() == []


# --------------------------------------------------------------------------------------------
# The CLI: a corrupt frame in the middle, Ctrl-C on a frame folder
# --------------------------------------------------------------------------------------------
def corrupt(p: Path) -> None:
    """Keep the header (size checks pass at open) but break the Huffman tables: decoding fails."""
    data = bytearray(p.read_bytes())
    i = data.find(b"\xff\xc4")
    assert i > 0
    data[i + 4:i + 40] = b"\xff" * 36
    p.write_bytes(bytes(data))


def test_corrupt_frame_in_the_middle_keeps_the_frames_done(synth_folder: tuple[Path, list], tmp_path: Path) -> None:
    folder, gt = synth_folder
    bad = tmp_path / "img"
    bad.mkdir()
    files = list_frame_files(folder)
    for f in files:
        (bad / f.name).write_bytes(f.read_bytes())
    corrupt(bad / files[30].name)
    out = tmp_path / "boxes.txt"
    box = boxio.format_box(gt[0])
    p = subprocess.run([str(CONSOLE), "track", str(bad), "--box", box, "-o", str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("Error:")]
    assert errors == [f"Error: {bad / files[30].name}: cannot decode image (corrupt or unsupported); wrote the 30 frames done of 60 to {out}"]
    ref = [r.box if r.status is not TrackStatus.LOST else None for _i, r in track_sequence(PlainFrames(folder), boxio.parse_box(box), "angular", stop=30)]
    assert [boxio.format_box(b) for b in boxio.read_boxes(out)] == [boxio.format_box(b) for b in ref]
    # The first frame itself broken: nothing tracked, nothing written.
    corrupt(bad / files[0].name)
    out.unlink()
    p = subprocess.run([str(CONSOLE), "track", str(bad), "--box", box, "-o", str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert [line for line in p.stderr.splitlines() if line.startswith("Error:")] == [
        f"Error: {bad / files[0].name}: cannot decode image (corrupt or unsupported)"]
    assert not out.exists()


def test_sigint_on_a_frame_folder_writes_the_frames_done(synth_folder: tuple[Path, list], tmp_path: Path) -> None:
    folder, gt = synth_folder
    out = tmp_path / "boxes.txt"
    box = boxio.format_box(gt[0])
    pr = Proc(["track", str(folder), "--box", box, "-o", str(out)], tmp_path, pause_after=25)
    try:
        pr.wait_paused(25)
        rc, _out, err = pr.signal_and_wait(signal.SIGINT)
    finally:
        if pr.p.poll() is None:
            pr.p.kill()
            pr.p.wait(timeout=60)
    assert rc == 130, err
    assert "Traceback" not in err
    assert "interrupted: wrote the 25 frames done of 60" in err
    ref = [r.box if r.status is not TrackStatus.LOST else None for _i, r in track_sequence(PlainFrames(folder), boxio.parse_box(box), "angular", stop=25)]
    assert [boxio.format_box(b) for b in boxio.read_boxes(out)] == [boxio.format_box(b) for b in ref]
