"""Ingest: turn a video / image folder (+ optional ground truth) into a session folder.

The session is built in a hidden sibling folder and renamed into place only once
``frames.mcap`` is complete and fsynced, so an error, Ctrl-C or a full disk never leaves a
half-written session behind, and ``force`` replaces an existing session only at the end.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.fileio import _UMASK, fsync_dir
from drotrack_annotate.limits import check_fps
from drotrack_annotate.store.frames import (
    FRAMES_FILE,
    GT_BOX_TOPIC,
    FrameStore,
    write_frames,
)
from drotrack_annotate.types import ABSURD_BOX_FRAMES, Box, SequenceInfo
from drotrack_annotate.video import open_source


#: The files of a session that hold a reviewer's work (everything but the frames).
LABEL_FILES = ("annotations.mcap", "journal.jsonl", "runs")


def labelling_files(session_dir: Path) -> list[str]:
    """The names of ``session_dir``'s files that hold labels, tracking runs or edits."""
    found = []
    for name in LABEL_FILES:
        p = session_dir / name
        if (p.is_dir() and any(p.iterdir())) or (p.is_file() and p.stat().st_size > 0):
            found.append(name)
    return found


def check_session_output(session_dir: Path, force: bool, discard_labels: bool = False) -> None:
    """Refuse an existing output unless ``force``; even then, only replace a session.

    ``--force`` on a folder that is not a session (say ``-o ~``) would delete someone's files,
    so only an empty folder or one holding ``frames.mcap`` may be replaced. Labelling hours are
    worth more than frames: a session holding labels is replaced only with ``discard_labels``.
    """
    if session_dir.exists() or session_dir.is_symlink():
        if not force:
            raise InputError(f"{session_dir}: already exists (use --force to replace it)")
        if not session_dir.is_dir():
            raise InputError(f"{session_dir}: exists and is not a folder; refusing to replace it")
        if any(session_dir.iterdir()) and not (session_dir / FRAMES_FILE).is_file():
            raise InputError(f"{session_dir}: exists and is not a session (no {FRAMES_FILE}); refusing to replace it")
        labels = labelling_files(session_dir)
        if labels and not discard_labels:
            raise InputError(
                f"{session_dir}: holds labels ({', '.join(labels)}); ingest into a new folder, "
                "or add --discard-labels to delete them"
            )
    parent = session_dir.parent
    if not parent.is_dir():
        raise InputError(f"{session_dir}: parent folder {parent} does not exist")


def ingest(
    source: Path | str,
    session_dir: Path | str,
    *,
    gt: Path | str | None = None,
    quality: int = 90,
    fps: float | None = None,
    force: bool = False,
    discard_labels: bool = False,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
    max_pixels: int | None = None,
) -> SequenceInfo:
    """Create ``session_dir/frames.mcap`` from ``source``; returns the sequence's info.

    ``gt`` is a 1-based x,y,w,h file with one line per frame (NaN rows = absent), stored in
    the frames file. JPEG frames are stored as they are; others are encoded at ``quality``.
    ``progress(done, total)`` is called per frame (``total`` may be an estimate for videos).
    ``fps`` must be within 0.1..1000; frames above ``max_pixels`` (default
    :func:`~drotrack_annotate.limits.max_pixels`) are refused from their headers, before decoding.
    """
    source = Path(source)
    session_dir = Path(session_dir)
    if not 1 <= int(quality) <= 100:
        raise InputError(f"--quality must be 1..100, got {quality}")
    check_session_output(session_dir, force, discard_labels)
    with contextlib.suppress(OSError):
        if session_dir.exists() and source.resolve().is_relative_to(session_dir.resolve()):
            raise InputError(f"{source}: is inside the output {session_dir}; ingest into another folder")

    if fps is not None:
        check_fps(fps, "--fps")
    with open_source(source, fps, max_pixels) as src:
        check_fps(src.fps, str(source))
        boxes: list[Box | None] | None = None
        if gt is not None:
            # Videos: their exact count is known only after decoding, checked then by write_frames.
            boxes = boxio.read_boxes(gt, expected=len(src) if src.exact_length_known else None)
            check_gt_sizes(boxes, src.width, src.height, str(gt))
            boxio.check_in_frame(boxes, src.width, src.height, str(gt))
        tmp = Path(tempfile.mkdtemp(prefix=f".{session_dir.name}.ingest-", dir=session_dir.parent))
        try:
            info = write_frames(
                tmp / FRAMES_FILE,
                src.iter_jpeg(quality),
                fps=src.fps,
                width=src.width,
                height=src.height,
                source=str(source.resolve()),
                name=src.name,
                gt=boxes,
                gt_source=str(gt) if gt is not None else "",
                total=src.length_hint(),
                progress=progress,
                cancel=cancel,
            )
            fsync_dir(tmp)
            place_session(tmp, session_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return info




def check_gt_sizes(boxes: list[Box | None], width: int, height: int, where: str) -> None:
    """Refuse a ground-truth row whose box is absurdly larger than the frame, naming the row."""
    for i, b in enumerate(boxes):
        if b is None:
            continue
        if b.w > ABSURD_BOX_FRAMES * width or b.h > ABSURD_BOX_FRAMES * height or max(abs(b.x), abs(b.y)) > 1e6:
            raise InputError(
                f"{where}: row {i + 1} (frame {i}): box {boxio.format_box(b)} (1-based) is far larger than the "
                f"{width}x{height} frame (more than {ABSURD_BOX_FRAMES:g} frames wide or tall); is the file for "
                "another sequence?"
            )


def place_session(tmp: Path, session_dir: Path) -> None:
    """Move the finished ``tmp`` folder to ``session_dir``, replacing an old one last (also
    used by the project's ingest tasks)."""
    # mkdtemp makes 0700 folders; a session is an ordinary folder the user may share.
    with contextlib.suppress(OSError):
        os.chmod(tmp, 0o777 & ~_UMASK)
    old: Path | None = None
    if session_dir.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{session_dir.name}.old-", dir=session_dir.parent))
        os.replace(session_dir, old / "session")
    try:
        os.replace(tmp, session_dir)
    except BaseException:
        if old is not None:
            os.replace(old / "session", session_dir)  # put the previous session back
            shutil.rmtree(old, ignore_errors=True)
        raise
    fsync_dir(session_dir.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def session_info(session_dir: Path | str) -> dict[str, Any]:
    """What ``info`` prints: a JSON-ready dict. Other modules add their keys to it.

    Always has ``frames``, ``width``, ``height``, ``fps``.
    """
    session_dir = Path(session_dir)
    with FrameStore.open(session_dir) as fs:
        info = fs.info
        topics = fs.topics()
        md = fs.metadata
        size = fs.path.stat().st_size
        has_gt = fs.has_topic(GT_BOX_TOPIC)
    return {
        "session": str(session_dir),
        "name": info.name,
        "frames": info.frame_count,
        "width": info.width,
        "height": info.height,
        "fps": info.fps,
        "duration_s": round(info.frame_count / info.fps, 3),
        "source": info.source,
        "ground_truth": (md.get("gt_source") or "imported") if has_gt else None,
        "topics": topics,
        "frames_mcap_bytes": size,
        "format_version": int(md["format_version"]),
        "tool_version": md.get("tool_version", ""),
    }
