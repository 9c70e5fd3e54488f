"""Frame sources by exact index: video files, image folders and sessions behind one interface.

``open_source(path)`` picks the kind:
- a session folder (holding ``frames.mcap``) or a ``.mcap`` file -> :class:`SessionSource`
  (wraps :class:`~drotrack_annotate.store.frames.FrameStore`),
- a folder of images -> :class:`FolderSource`: OTB/DTB70 ``<seq>/img/*.jpg`` (the sequence
  folder or its ``img/``), the UAV123 flat layout, GOT-10k, any folder of jpg/png/bmp/tif;
  natural sort so ``2.jpg`` comes before ``10.jpg``,
- any other file -> :class:`VideoSource` (mp4/avi/mov/mkv... through OpenCV's FFmpeg).

Every source gives frames as BGR uint8 ``(H, W, 3)`` arrays. Video containers often lie about
their frame count, so a video's ``len()`` is counted by decoding it (once, on first use);
:meth:`FrameSource.length_hint` is the cheap estimate. Unreadable input raises
:class:`~drotrack_annotate.errors.SourceError` naming the file.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from drotrack_annotate.errors import InputError, SourceError
from drotrack_annotate.limits import FPS_MAX, FPS_MIN, check_fps, check_frame_size, header_size, jpeg_header, max_pixels
from drotrack_annotate.store.frames import (
    DECODE_FULL,
    FRAMES_FILE,
    FrameOutOfRange,
    FrameStore,
    read_ahead,
)
from drotrack_annotate.types import SequenceInfo

T = TypeVar("T")

#: Frame rate assumed for image folders (UAV123, DTB70 and OTB are 30 fps) unless given.
DEFAULT_FOLDER_FPS = 30.0
#: Frame rate assumed when a video container reports none (some AVI/MKV files).
DEFAULT_VIDEO_FPS = 30.0
#: Frame folders whose dataset layout states their rate: UAV123's 10 fps release keeps frames
#: under ``data_seq/UAV123_10fps/<sequence>/`` (UAV123's frames 1, 4, 7, ...).
LAYOUT_FPS = {"uav123_10fps": 10.0}


def layout_fps(folder: Path) -> float | None:
    """The frame rate a dataset layout states for frame folder ``folder`` (``data_seq/<version>/<seq>``), or None."""
    f = Path(os.path.abspath(folder))  # the path as given (a link into the layout counts), normalised
    if f.parent.parent.name.lower() != "data_seq":
        return None
    return LAYOUT_FPS.get(f.parent.name.lower())

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"})
JPEG_EXTENSIONS = frozenset({".jpg", ".jpeg"})

_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> list[int | str]:
    """Sort key that orders ``2.jpg`` before ``10.jpg`` (numbers compare as numbers).

    ``re.split`` with a capture group alternates text and digits starting with text, so
    positions always hold the same type and the keys compare safely.
    """
    return [int(t) if i % 2 else t.lower() for i, t in enumerate(_DIGITS.split(name))]


def encode_jpeg(img: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of a BGR uint8 ``(H, W, 3)`` image (or grey ``(H, W)``)."""
    if not 1 <= quality <= 100:
        raise InputError(f"JPEG quality must be 1..100, got {quality}")
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"cannot encode a {img.shape} {img.dtype} image as JPEG")
    return buf.tobytes()


def decode_image(data: bytes, where: str) -> np.ndarray:
    """Decode image bytes to BGR uint8 ``(H, W, 3)``; SourceError naming ``where`` if it fails."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), DECODE_FULL)
    if img is None:
        raise SourceError(f"{where}: cannot decode image (corrupt or unsupported)")
    return _as_bgr8(img)


def _as_bgr8(img: np.ndarray) -> np.ndarray:
    # IMREAD_COLOR already gives 8-bit BGR; keep the guarantee explicit for every caller.
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / 65535.0)
    return img


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def decode_workers() -> int:
    """Threads that decode frames ahead of the tracker: the cores this process may use, less
    the one the tracker runs on, at most 4 (beyond that the one-core engine is the limit)."""
    return max(1, min(4, usable_cores() - 1))


def spare_core() -> bool:
    """Whether the machine has a core nobody uses (1-minute load average below cores - 1)."""
    try:
        return os.getloadavg()[0] + 1.0 < usable_cores()
    except OSError:
        return False


def decode_ahead(jobs: Iterable[Callable[[], T]], workers: int | None = None, depth: int = 8) -> Iterator[T]:
    """The results of ``jobs`` in order, computed ahead on ``workers`` threads.

    For frames that decode independently (image files, stored JPEGs): a 1280x720 JPEG takes
    longer to decode than DroTrack takes to track it, so decoding is the limit. When the next
    result is not ready, the consumer's thread does not sit idle: it runs a job no worker has
    started yet (that one, or a later one) itself, so on 2 cores one worker plus the tracker's
    thread keep both cores busy without a third thread competing with the tracker.

    At most ``depth`` results are in flight or waiting (bounded memory). A job's exception is
    raised when its turn comes, after every earlier result was yielded. When the consumer
    stops (the end, ``close()``, Ctrl-C, garbage collection) the jobs not started are
    cancelled and the threads joined before this returns.
    """
    ex = ThreadPoolExecutor(max_workers=workers or decode_workers(), thread_name_prefix="frame-decode")
    window: deque[tuple[Callable[[], T], Future[T]]] = deque()
    todo = iter(jobs)
    try:
        while True:
            while len(window) < max(1, depth):
                job = next(todo, None)
                if job is None:
                    break
                window.append((job, ex.submit(job)))
            if not window:
                return
            job, fut = window.popleft()
            if fut.cancel():  # no worker has started it: run it here rather than wait for one
                yield job()
                continue
            while not fut.done() and _run_one_here(window):
                pass
            yield fut.result()
    finally:
        ex.shutdown(wait=True, cancel_futures=True)  # the queued jobs never start; running ones end


def decode_frames_ahead(frame: Callable[[int], np.ndarray], indices: Iterable[int], depth: int = 8) -> Iterator[tuple[int, np.ndarray]]:
    """``(i, frame(i))`` for ``indices`` in order, decoded ahead; ``frame`` must be safe to
    call from several threads (files, a FrameStore).

    With cores to spare, :func:`decode_ahead` (workers, and the tracker's thread helping).
    On a 2-core machine that is already busy, one read-ahead thread: there the helping
    measured 0.7 ms more CPU per frame (two decodes competing for the caches) and no faster
    (benchmarks/bench_track.py), so the plain thread is kept.
    """
    if _ONE_CORE:
        return (_indexed(frame, i) for i in indices)
    jobs = (partial(_indexed, frame, i) for i in indices)
    if decode_workers() == 1 and not spare_core():
        return read_ahead((job() for job in jobs), depth)
    return decode_ahead(jobs, depth=depth)


#: Inside :func:`one_core`: frames are decoded in the consumer's thread (see there).
_ONE_CORE = False


@contextlib.contextmanager
def one_core() -> Iterator[None]:
    """Decode in the caller's thread while inside: a lane of a parallel job is one core
    (``--workers N`` runs N lanes on N cores), and a decode thread would take CPU from the
    other lanes and from Ray's start instead of from an idle core. Same frames either way."""
    global _ONE_CORE
    was, _ONE_CORE = _ONE_CORE, True
    try:
        yield
    finally:
        _ONE_CORE = was


def in_one_core() -> bool:
    """Whether the caller runs inside :func:`one_core` (a lane of a parallel job)."""
    return _ONE_CORE


def _indexed(frame: Callable[[int], np.ndarray], i: int) -> tuple[int, np.ndarray]:
    return i, frame(i)


def _run_one_here(window: deque[tuple[Callable[[], T], Future[T]]]) -> bool:
    """Run the first job of ``window`` that no worker has started, in this thread, keeping its
    result (or error) in its place; False when every one has started."""
    for k, (job, fut) in enumerate(window):
        if fut.cancel():
            done: Future[T] = Future()
            try:
                done.set_result(job())
            except Exception as e:  # noqa: BLE001 - raised in order, when its turn comes
                done.set_exception(e)
            window[k] = (job, done)
            return True
    return False


# --------------------------------------------------------------------------------------------
# Image headers: sizes without decoding (checks thousands of frames in a fraction of a second)
# --------------------------------------------------------------------------------------------
def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of an image file from its header alone (never by decoding it)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(256 * 1024)
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror})") from None
    if not head:
        raise SourceError(f"{path}: empty file")
    size = header_size(head)
    if size is not None:
        return size
    # BMP/TIFF/WebP: Pillow reads the size from the header alone (never decode to learn a size:
    # a tiny file can declare a gigapixel image).
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return (int(im.size[0]), int(im.size[1]))
    except Image.DecompressionBombError:
        raise InputError(
            f"{path}: declares an image of hundreds of millions of pixels, above the limit of {max_pixels():,} "
            "pixels (a decompression bomb?)"
        ) from None
    except (UnidentifiedImageError, OSError, ValueError):
        raise SourceError(f"{path}: cannot decode image (corrupt or unsupported)") from None


# --------------------------------------------------------------------------------------------
# The interface
# --------------------------------------------------------------------------------------------
class FrameSource:
    """Frames by exact index. Subclasses set ``path``, ``name``, ``width``, ``height``, ``fps``."""

    path: Path
    name: str
    width: int
    height: int
    fps: float

    def __len__(self) -> int:
        raise NotImplementedError

    def length_hint(self) -> int:
        """The frame count without decoding (exact except for videos, whose header may lie)."""
        return len(self)

    @property
    def exact_length_known(self) -> bool:
        return True

    @property
    def info(self) -> SequenceInfo:
        return SequenceInfo(self.width, self.height, float(self.fps), len(self), str(self.path), self.name)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i``: BGR uint8 ``(H, W, 3)``."""
        raise NotImplementedError

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """``(i, frame)`` for ``start <= i < stop`` in order, decoded ahead on a thread."""
        raise NotImplementedError

    def iter_jpeg(self, quality: int = 90) -> Iterator[bytes]:
        """Every frame as JPEG bytes, in order: stored JPEGs as they are, others encoded."""
        for _i, img in self.iter_frames():
            yield encode_jpeg(img, quality)

    def close(self) -> None:
        pass

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_shape(self, img: np.ndarray, where: str) -> np.ndarray:
        if img.shape[1] != self.width or img.shape[0] != self.height:
            raise SourceError(
                f"{where}: frame is {img.shape[1]}x{img.shape[0]} but the sequence is "
                f"{self.width}x{self.height} (mixed frame sizes)"
            )
        return img


def _check_range(src: FrameSource, i: int, n: int) -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
        raise FrameOutOfRange(f"{src.path}: frame index must be an integer, got {i!r}")
    if not 0 <= i < n:
        raise FrameOutOfRange(f"{src.path}: frame {i} out of range 0..{n - 1}")
    return int(i)


# --------------------------------------------------------------------------------------------
# Image folders
# --------------------------------------------------------------------------------------------
def list_frame_files(folder: Path) -> list[Path]:
    """The image files of a frame folder in natural order (hidden files ignored).

    Looks in ``folder`` itself, then in ``folder/img`` (OTB/DTB70 sequence folders).
    """
    def images(d: Path) -> list[Path]:
        try:
            entries = list(d.iterdir())
        except OSError as e:
            raise SourceError(f"{d}: cannot list folder ({e.strerror})") from None
        return sorted(
            (p for p in entries if p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".") and p.is_file()),
            key=lambda p: natural_key(p.name),
        )

    files = images(folder)
    if not files and (folder / "img").is_dir():
        files = images(folder / "img")
    return files


class FolderSource(FrameSource):
    """A folder of numbered images. Sizes are checked for every file at open (headers only)."""

    def __init__(self, folder: Path, fps: float | None = None, max_pixels: int | None = None, *,
                 files: Sequence[Path] | None = None) -> None:
        """``files``: a dataset's own frame list in ``folder`` (a UAV123 split, OTB's cut range)."""
        self.path = folder
        self.files = list(files) if files is not None else list_frame_files(folder)
        if not self.files:
            raise SourceError(f"{folder}: no image frames (jpg/png/bmp/tif) in folder or its img/")
        # The sequence name: the folder, or its parent for OTB/DTB70's <seq>/img/.
        parent = self.files[0].parent
        self.name = parent.parent.name if parent.name == "img" else parent.name
        self.fps = float(fps) if fps is not None else (layout_fps(parent) or DEFAULT_FOLDER_FPS)
        self.width, self.height = image_size(self.files[0])
        check_frame_size(self.width, self.height, str(self.files[0]), max_pixels)  # before any decode
        for p in self.files[1:]:
            w, h = image_size(p)
            if (w, h) != (self.width, self.height):
                raise SourceError(
                    f"{p}: frame is {w}x{h} but {self.files[0].name} is {self.width}x{self.height} (mixed frame sizes)"
                )

    def __len__(self) -> int:
        return len(self.files)

    def _read(self, p: Path) -> bytes:
        try:
            return p.read_bytes()
        except OSError as e:
            raise SourceError(f"{p}: cannot read ({e.strerror})") from None

    def frame(self, i: int) -> np.ndarray:
        p = self.files[_check_range(self, i, len(self))]
        return self._check_shape(decode_image(self._read(p), str(p)), str(p))

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        stop = len(self) if stop is None else min(stop, len(self))
        return decode_frames_ahead(self.frame, range(start, stop))

    def iter_jpeg(self, quality: int = 90) -> Iterator[bytes]:
        def gen() -> Iterator[bytes]:
            for p in self.files:
                data = self._read(p)
                yield self._passthrough(p, data) or encode_jpeg(
                    self._check_shape(decode_image(data, str(p)), str(p)), quality
                )

        # Reading files (and re-encoding PNGs) overlaps with writing the MCAP.
        return read_ahead(gen())

    def _passthrough(self, p: Path, data: bytes) -> bytes | None:
        """``data`` itself when it is a JPEG we can store as is (no re-encode), else None.

        Checked by decoding at 1/8 scale (libjpeg still walks the whole entropy-coded data,
        so truncated or corrupt files are caught, at a fraction of a full decode). CMYK
        JPEGs are re-encoded: browsers do not show them.
        """
        if p.suffix.lower() not in JPEG_EXTENSIONS:
            return None
        jh = jpeg_header(data)
        if jh is None or jh[2] not in (1, 3):
            return None
        if (jh[0], jh[1]) != (self.width, self.height):
            raise SourceError(f"{p}: frame is {jh[0]}x{jh[1]} but the sequence is {self.width}x{self.height} (mixed frame sizes)")
        if cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            raise SourceError(f"{p}: cannot decode image (corrupt or truncated JPEG)")
        return data


# --------------------------------------------------------------------------------------------
# Video files
# --------------------------------------------------------------------------------------------
def _open_capture(path: Path) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise SourceError(f"{path}: cannot open as a video (corrupt or unsupported format)")
    return cap


class VideoSource(FrameSource):
    """A video file read through OpenCV's FFmpeg backend, by exact decoded frame index.

    Random access decodes forward from the nearest earlier position (FFmpeg seeking by frame
    number is not exact for many codecs), so it is meant for occasional use: ingest the video
    into a session for fast random access.
    """

    def __init__(self, path: Path, fps: float | None = None, max_pixels: int | None = None) -> None:
        self.path = path
        self.name = path.stem
        cap = _open_capture(path)
        try:
            # The container's declared size, before the first frame is decoded.
            check_frame_size(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 1), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 1),
                             str(path), max_pixels)
            ok, first = cap.read()
            if not ok or first is None:
                raise SourceError(f"{path}: no decodable video frames (corrupt or unsupported codec)")
            first = _as_bgr8(first)
            self.height, self.width = first.shape[:2]
            check_frame_size(self.width, self.height, str(path), max_pixels)
            container_fps = cap.get(cv2.CAP_PROP_FPS)
            self._hint = int(max(0.0, cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0))
        finally:
            cap.release()
        if fps is not None:
            self.fps = float(fps)
        elif container_fps and math.isfinite(container_fps) and FPS_MIN <= container_fps <= FPS_MAX:
            self.fps = float(container_fps)
        else:
            self.fps = DEFAULT_VIDEO_FPS
        self._count: int | None = None
        self._lock = threading.Lock()
        self._cap: cv2.VideoCapture | None = None
        self._pos = 0  # index of the next frame self._cap will return

    def length_hint(self) -> int:
        return self._count if self._count is not None else max(self._hint, 1)

    @property
    def exact_length_known(self) -> bool:
        return self._count is not None

    def __len__(self) -> int:
        if self._count is None:
            self._count = self._count_frames()
        return self._count

    def _count_frames(self) -> int:
        # grab() demuxes and decodes but skips the colour conversion: the cheapest exact count.
        cap = _open_capture(self.path)
        try:
            n = 0
            while cap.grab():
                n += 1
        finally:
            cap.release()
        return n

    def frame(self, i: int) -> np.ndarray:
        with self._lock:
            i = _check_range(self, i, len(self))
            if self._cap is None or i < self._pos:
                if self._cap is not None:
                    self._cap.release()
                self._cap, self._pos = _open_capture(self.path), 0
            while self._pos < i:
                if not self._cap.grab():
                    raise SourceError(f"{self.path}: video ended at frame {self._pos} while seeking frame {i}")
                self._pos += 1
            ok, img = self._cap.read()
            if not ok or img is None:
                raise SourceError(f"{self.path}: cannot decode frame {i}")
            self._pos += 1
            return self._check_shape(_as_bgr8(img), f"{self.path} frame {i}")

    def _decode_all(self, start: int, stop: int | None) -> Iterator[tuple[int, np.ndarray]]:
        cap = _open_capture(self.path)
        try:
            i = 0
            while stop is None or i < stop:
                if i < start:
                    if not cap.grab():
                        return
                    i += 1
                    continue
                ok, img = cap.read()
                if not ok or img is None:
                    break
                yield i, self._check_shape(_as_bgr8(img), f"{self.path} frame {i}")
                i += 1
            if stop is None and self._count is None:
                self._count = i  # a full pass is an exact count, for free
        finally:
            cap.release()

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Decode sequentially (one pass, own capture) on a read-ahead thread."""
        return read_ahead(self._decode_all(start, stop))

    def close(self) -> None:
        with self._lock:
            if self._cap is not None:
                self._cap.release()
                self._cap = None


# --------------------------------------------------------------------------------------------
# Sessions
# --------------------------------------------------------------------------------------------
class SessionSource(FrameSource):
    """The frames of an ingested session (fast random access)."""

    def __init__(self, path: Path) -> None:
        self.store = FrameStore.open(path)
        info = self.store.info
        self.path = path
        self.name = info.name or path.name
        self.width, self.height, self.fps = info.width, info.height, info.fps

    def __len__(self) -> int:
        return len(self.store)

    def frame(self, i: int) -> np.ndarray:
        return self.store.frame(i)

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        stop = len(self) if stop is None else min(stop, len(self))
        if not 0 <= start <= len(self):
            raise FrameOutOfRange(f"{self.path}: start frame {start} out of range 0..{len(self)}")
        return decode_frames_ahead(self.store.frame, range(start, stop))

    def iter_jpeg(self, quality: int = 90) -> Iterator[bytes]:
        return (self.store.jpeg(i) for i in range(len(self.store)))

    def close(self) -> None:
        self.store.close()


def open_source(path: Path | str, fps: float | None = None, max_pixels: int | None = None) -> FrameSource:
    """Open a video file, an image folder or a session as a :class:`FrameSource`.

    ``fps`` overrides the frame rate (image folders have none: 10 under UAV123_10fps's
    ``data_seq/``, :func:`layout_fps`, else 30; videos: the container's); it must be within
    :data:`~drotrack_annotate.limits.FPS_MIN` .. ``FPS_MAX``. Frames larger than ``max_pixels``
    (default: :func:`~drotrack_annotate.limits.max_pixels`) are refused from their header,
    before anything is decoded.
    """
    p = Path(path)
    if fps is not None:
        check_fps(fps, "--fps")
    if not p.exists():
        raise SourceError(f"{p}: no such file or folder")
    if p.is_dir():
        if (p / FRAMES_FILE).is_file():
            return SessionSource(p)
        return FolderSource(p, fps, max_pixels)
    if p.suffix.lower() == ".mcap":
        return SessionSource(p)
    if p.suffix.lower() in IMAGE_EXTENSIONS:
        raise SourceError(f"{p}: is a single image; pass the folder that holds the frames")
    try:
        size = p.stat().st_size
    except OSError as e:
        raise SourceError(f"{p}: cannot read ({e.strerror})") from None
    if size == 0:
        raise SourceError(f"{p}: empty file (0 bytes)")
    try:
        with open(p, "rb"):
            pass
    except OSError as e:
        raise SourceError(f"{p}: cannot read ({e.strerror})") from None
    return VideoSource(p, fps, max_pixels)
