"""Projects: many sessions in one folder, with a manifest, for labelling whole datasets.

A project folder holds::

    PROJECT/project.json          the manifest: name, source, one entry per clip (name, source,
                                  layout, frames, status), rewritten atomically by the job driver
    PROJECT/sessions/<name>/      one ordinary session per clip (``frames.mcap`` ...)
    PROJECT/.lock                 held by the one job that runs on the project

Every job (ingest, track) is a list of per-session tasks. A task writes only its own session,
and atomically (ingest builds the session in a hidden sibling and renames it into place; a
tracking run's proposals are one fsynced journal edit), so a job killed at any point leaves
every session either done or untouched, and ``--resume`` redoes only the unfinished ones. The
tasks are pure functions of their arguments, so running them serially or as Ray tasks on any
number of workers (:mod:`drotrack_annotate.parallel`) gives the same sessions.

This module never imports Ray or Click.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from drotrack_annotate import boxio
from drotrack_annotate.errors import DroTrackError, InputError, SourceError
from drotrack_annotate.fileio import atomic_write_text, fsync_dir
from drotrack_annotate.params import DEFAULT_PRESET
from drotrack_annotate.types import Box

MANIFEST = "project.json"
SESSIONS = "sessions"
LOCK = ".lock"
FORMAT = "drotrack-annotate project"
VERSION = 1

#: A session's status in the manifest.
PENDING, INGESTED, TRACKED, FAILED = "pending", "ingested", "tracked", "failed"

#: Progress callback of a task: ``progress(frames)`` adds that many frames done.
Progress = Callable[[int], None]

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def is_project(path: Path | str) -> bool:
    """True when ``path`` is a project folder (holds ``project.json``)."""
    return (Path(path) / MANIFEST).is_file()


# -- clips: what a source folder holds ------------------------------------------------------
@dataclass(frozen=True)
class Clip:
    """One clip to ingest: its frames (image files, a video or a frame folder) and ground truth.

    ``gt[i]`` is frame ``i``'s 0-based box or ``None`` (absent); ``gt`` is None without ground
    truth. Exactly one of ``frame_paths``, ``video``, ``folder`` is set.
    """

    name: str
    layout: str
    source: str
    gt: tuple[Box | None, ...] | None = None
    gt_source: str = ""
    frame_paths: tuple[Path, ...] | None = None
    video: Path | None = None
    folder: Path | None = None

    @property
    def frames_hint(self) -> int | None:
        """The frame count when known without decoding (image lists, ground-truth length)."""
        if self.frame_paths is not None:
            return len(self.frame_paths)
        return len(self.gt) if self.gt is not None else None


def safe_name(name: str) -> str:
    """A clip name usable as a folder name everywhere (``/``, spaces ... become ``_``)."""
    s = _SAFE.sub("_", name).strip("._")
    return s or "clip"


def _unique(names: Iterable[str]) -> list[str]:
    """Names made unique in order: a second ``car1`` becomes ``car1-2``."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n.lower(), 0) + 1
        seen[n.lower()] = k
        out.append(n if k == 1 else f"{n}-{k}")
    return out


def discover(source: Path | str) -> list[Clip]:
    """Every clip under ``source``, in a stable (natural) order.

    ``source`` is a folder of videos (``<name>_gt.txt`` or ``<name>.txt`` beside a video is
    its ground truth), a dataset root in any layout :mod:`drotrack_annotate.datasets` reads
    (UAV123, OTB/DTB70, GOT-10k, LaSOT, ``<seq>/img`` + ``<seq>/<seq>.txt``), whose frame
    folders without ground truth become clips too, or a folder of frame folders.
    """
    from drotrack_annotate import datasets
    from drotrack_annotate.video import list_frame_files, natural_key

    root = Path(source)
    if not root.is_dir():
        raise SourceError(f"{root}: not a folder (a project is made from a folder of videos or a dataset root)")
    entries = sorted((p for p in root.iterdir() if not p.name.startswith(".")), key=lambda p: natural_key(p.name))
    videos = [p for p in entries if p.is_file() and p.suffix.lower() in datasets.VIDEO_EXTS]
    clips: list[Clip] = []
    if videos:
        for v in videos:
            gt_path = next((c for c in (v.with_name(f"{v.stem}_gt.txt"), v.with_suffix(".txt")) if c.is_file()), None)
            gt = tuple(boxio.read_boxes(gt_path)) if gt_path is not None else None
            clips.append(Clip(v.stem, "video", str(v.resolve()), gt, str(gt_path or ""), video=v))
    else:
        try:
            seqs = datasets.load_dataset(root)
        except SourceError as e:
            # Only "nothing annotated here" (frame folders only, below); a missing frame or an
            # unreadable file of a real sequence must not make a clip silently disappear.
            if (root / "anno").is_dir() or not str(e).startswith(f"{root}: no sequences found"):
                raise
            seqs = []
        covered: set[Path] = set()
        for s in seqs:
            if s.frame_paths is not None:
                folder = s.frame_paths[0].parent
                covered |= {folder.resolve(), folder.parent.resolve()}
                clips.append(Clip(s.name, s.layout, str(folder.resolve()), s.gt, s.layout, frame_paths=s.frame_paths))
            elif s.video is not None:
                covered.add(s.video.parent.resolve())
                clips.append(Clip(s.name, s.layout, str(s.video.resolve()), s.gt, s.layout, video=s.video))
            else:
                raise InputError(f"{s.session}: is a session; a project is made from videos or frame folders")
        if not (root / "anno").is_dir():
            # Frame folders without ground truth: clips to label from scratch.
            for d in entries:
                if d.is_dir() and d.resolve() not in covered and d.name != SESSIONS:
                    with contextlib.suppress(SourceError):
                        if list_frame_files(d):
                            clips.append(Clip(d.name, "frames", str(d.resolve()), folder=d))
    if not clips:
        raise SourceError(
            f"{root}: no clips found (expected videos, frame folders, or a dataset root: UAV123, OTB/DTB70, "
            "GOT-10k, LaSOT, <seq>/img + <seq>/<seq>.txt)"
        )
    names = _unique(safe_name(c.name) for c in clips)
    return [replace(c, name=n) for c, n in zip(clips, names)]


# -- the manifest ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Entry:
    """One session of the project as the manifest records it."""

    name: str
    source: str
    layout: str
    frames: int | None
    gt: bool
    status: str = PENDING
    error: str = ""


@dataclass(frozen=True)
class Manifest:
    name: str
    source: str
    created: str
    sessions: tuple[Entry, ...] = field(default_factory=tuple)

    def entry(self, name: str) -> Entry:
        for e in self.sessions:
            if e.name == name:
                return e
        raise InputError(f"no session {name!r} in the project (have: {', '.join(e.name for e in self.sessions)})")

    def with_entry(self, new: Entry) -> "Manifest":
        return replace(self, sessions=tuple(new if e.name == new.name else e for e in self.sessions))


def read_manifest(project: Path | str) -> Manifest:
    path = Path(project) / MANIFEST
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        if d.get("format") != FORMAT:
            raise InputError(f"{path}: not a drotrack-annotate project manifest")
        if int(d.get("version", 0)) > VERSION:
            raise InputError(f"{path}: project version {d['version']} is newer than this tool ({VERSION}); upgrade")
        return Manifest(str(d["name"]), str(d["source"]), str(d["created"]),
                        tuple(Entry(**{k: e[k] for k in Entry.__dataclass_fields__ if k in e}) for e in d["sessions"]))
    except FileNotFoundError:
        raise SourceError(f"{project}: not a project (no {MANIFEST})") from None
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: damaged project manifest ({e})") from None


def write_manifest(project: Path | str, m: Manifest) -> None:
    d = {"format": FORMAT, "version": VERSION, "name": m.name, "source": m.source, "created": m.created,
         "sessions": [asdict(e) for e in m.sessions]}
    atomic_write_text(Path(project) / MANIFEST, json.dumps(d, indent=1) + "\n")


def session_path(project: Path | str, name: str) -> Path:
    return Path(project) / SESSIONS / name


@contextlib.contextmanager
def locked(project: Path) -> Iterator[None]:
    """Hold the project's job lock: two jobs on one project would redo each other's work."""
    fd = os.open(project / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"{project}: another job is running on this project") from None
        yield
    finally:
        os.close(fd)


def new_project(project: Path, source: Path, clips: Sequence[Clip], resume: bool) -> Manifest:
    """Create ``project`` for ``clips`` (``resume``: continue the one there, same source)."""
    if is_project(project):
        if not resume:
            raise InputError(f"{project}: already a project (add --resume to finish an interrupted ingest)")
        m = read_manifest(project)
        known = {e.name for e in m.sessions}
        extra = [c for c in clips if c.name not in known]
        if extra:
            m = replace(m, sessions=m.sessions + tuple(_entry(c) for c in extra))
        return m
    if project.exists() and (not project.is_dir() or any(project.iterdir())):
        raise InputError(f"{project}: exists and is not an empty folder")
    if not project.parent.is_dir():
        raise InputError(f"{project}: parent folder {project.parent} does not exist")
    with contextlib.suppress(OSError):
        if source.resolve() == project.resolve() or project.resolve().is_relative_to(source.resolve()):
            raise InputError(f"{project}: is inside the source {source}; write the project elsewhere")
    (project / SESSIONS).mkdir(parents=True, exist_ok=True)
    return Manifest(project.name, str(source.resolve()), time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    tuple(_entry(c) for c in clips))


def _entry(c: Clip) -> Entry:
    return Entry(c.name, c.source, c.layout, c.frames_hint, c.gt is not None)


def clean_stale(project: Path) -> None:
    """Remove the hidden half-built sessions a killed ingest left (only under the job lock)."""
    for p in (project / SESSIONS).glob(".*.ingest-*"):
        shutil.rmtree(p, ignore_errors=True)
    for p in (project / SESSIONS).glob(".*.old-*"):
        shutil.rmtree(p, ignore_errors=True)


# -- task outcomes --------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """What one task did to one session: ``ok`` or an ``error`` line (the job goes on)."""

    name: str
    ok: bool
    frames: int = 0
    skipped: bool = False  # already done (--resume)
    error: str = ""
    detail: dict[str, Any] = field(default_factory=dict, compare=False)


# -- ingest ---------------------------------------------------------------------------------
def _open_clip(clip: Clip, fps: float | None) -> Any:
    from drotrack_annotate.video import FolderSource, open_source

    if clip.frame_paths is None:
        return open_source(clip.video if clip.video is not None else clip.folder, fps)  # type: ignore[arg-type]
    # A dataset's frame list (a UAV123 split, OTB's cut ranges): a FolderSource over those files.
    return FolderSource(clip.frame_paths[0].parent, fps, files=clip.frame_paths)


def ingest_clip(clip: Clip, project: Path | str, *, quality: int = 90, fps: float | None = None,
                resume: bool = False, progress: Progress | None = None) -> Outcome:
    """Ingest one clip into ``PROJECT/sessions/<name>`` (built aside, renamed in when complete)."""
    from drotrack_annotate.ingest import place_session
    from drotrack_annotate.store.frames import FRAMES_FILE, write_frames

    out = session_path(project, clip.name)
    if (out / FRAMES_FILE).is_file():
        if resume:
            from drotrack_annotate.store.frames import FrameStore

            with FrameStore.open(out) as fs:
                return Outcome(clip.name, True, fs.info.frame_count, skipped=True)
        return Outcome(clip.name, False, error=f"{out}: already exists")
    seen = [0]

    def step(done: int, _total: int) -> None:
        if progress is not None and done > seen[0]:
            progress(done - seen[0])
        seen[0] = max(seen[0], done)

    try:
        with _open_clip(clip, fps) as src:
            gt = list(clip.gt) if clip.gt is not None else None
            if gt is not None:
                boxio.check_in_frame(gt, src.width, src.height, f"{clip.name} ground truth")
            tmp = Path(tempfile.mkdtemp(prefix=f".{clip.name}.ingest-", dir=out.parent))
            try:
                info = write_frames(tmp / FRAMES_FILE, src.iter_jpeg(quality), fps=src.fps, width=src.width,
                                    height=src.height, source=clip.source, name=clip.name, gt=gt,
                                    gt_source=clip.gt_source, total=src.length_hint(), progress=step)
                fsync_dir(tmp)
                place_session(tmp, out)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
    except DroTrackError as e:
        return Outcome(clip.name, False, seen[0], error=str(e))
    return Outcome(clip.name, True, info.frame_count)


# -- pre-labelling --------------------------------------------------------------------------
def read_first_boxes(path: Path | str) -> dict[str, Box]:
    """``--boxes FILE``: clip name -> first-frame box (1-based x,y,w,h, like ``--box``).

    JSON (``{"Gull2": [666, 12, 29, 24]}``) or text, one ``NAME x,y,w,h`` line per clip
    (``#`` starts a comment).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    out: dict[str, Box] = {}
    if path.suffix.lower() == ".json":
        try:
            d = json.loads(text)
        except ValueError as e:
            raise InputError(f"{path}: not JSON ({e})") from None
        if not isinstance(d, dict):
            raise InputError(f"{path}: expected an object mapping clip name to [x, y, w, h]")
        for name, v in d.items():
            if not isinstance(v, (list, tuple)) or len(v) != 4:
                raise InputError(f"{path}: {name}: expected [x, y, w, h], got {v!r}")
            out[str(name)] = _parse(",".join(str(x) for x in v), f"{path}: {name}")
        return out
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = re.split(r"[\s,;]+", line, maxsplit=1)
        if len(parts) != 2:
            raise InputError(f"{path}:{lineno}: expected NAME x,y,w,h, got {line!r}")
        if parts[0] in out:
            raise InputError(f"{path}:{lineno}: {parts[0]} is given twice")
        out[parts[0]] = _parse(parts[1], f"{path}:{lineno}")
    return out


def _parse(text: str, where: str) -> Box:
    try:
        return boxio.parse_box(text)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _set_threads() -> None:
    """One core per task, serial or on Ray: the same arithmetic (torch's reductions depend on
    its thread count) and workers that do not fight over cores.

    torch is not imported for it: only presets with a CNN stage need torch (angular, the
    default, does not), and its import is 1.7 CPU-seconds per process here, a fifth of a
    six-sequence job. torch takes its thread count from ``OMP_NUM_THREADS`` when it is
    imported later (tests/test_parallel.py checks it)."""
    import sys

    import cv2

    cv2.setNumThreads(1)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    else:
        os.environ["OMP_NUM_THREADS"] = "1"


def _done(s: Any, track_id: int, start: int, preset: str) -> bool:
    """A finished project run of ``preset`` from ``start`` whose proposals are in the session."""
    for r in s.runs(track_id):
        if r.from_frame == start and r.preset == preset and r.complete and not r.cancelled and r.frames:
            if start + 1 < len(s):
                p = s.proposal(track_id, start + 1)
                if p is not None and p.run_id == r.run_id:
                    return True
    return False


def track_clip(session_dir: Path | str, *, box: Box | None = None, preset: str = DEFAULT_PRESET, label: str = "object",
               resume: bool = False, reviewer: str | None = None, progress: Progress | None = None) -> Outcome:
    """Pre-label one session: track forward from its first box.

    With ``box`` (``--boxes``): a track labelled ``label`` with that box as frame 0's keyframe
    (reused on resume). Without: the session's imported ground truth (the lowest track with
    imported labels), else the lowest track with a keyframe box; from each of its keyframes,
    or from its first box when it has none.
    """
    from drotrack_annotate.session import NothingToTrack, Session
    from drotrack_annotate.types import BoxSource, TrackStatus

    session_dir = Path(session_dir)
    name = session_dir.name
    _set_threads()
    try:
        with Session.open(session_dir, autosave_s=None) as s:
            n = len(s)
            if box is not None:
                box = box.validate_in_frame(s.info.width, s.info.height)
                tid = next((t.track_id for t in s.tracks() if t.label == label and 0 in s.keyframes(t.track_id)
                            and s.label(t.track_id, 0).box == box), None)
                if tid is None:
                    tid = s.add_track(label, reviewer=reviewer)
                    s.set_box(tid, 0, box, reviewer=reviewer)
                starts = [0]
            else:
                # The imported ground truth, else a track a reviewer (or an earlier --boxes) started.
                tid = next((t.track_id for t in s.tracks()
                            if any(lab.source is BoxSource.IMPORTED for lab in s.labels(t.track_id))), None)
                if tid is None:
                    tid = next((t.track_id for t in s.tracks()
                                if any(s.label(t.track_id, k).box is not None for k in s.keyframes(t.track_id))), None)
                if tid is None:
                    return Outcome(name, False, error="no ground truth or box to start from; give its first box in --boxes FILE")
                keys = [k for k in s.keyframes(tid) if s.label(tid, k).box is not None]
                first = next((lab.frame for lab in s.labels(tid) if lab.box is not None), None)
                if first is None:
                    return Outcome(name, False, error="its ground truth has no box; give its first box in --boxes FILE")
                starts = keys or [first]
            if resume and all(_done(s, tid, k, preset) for k in starts):
                return Outcome(name, True, n, skipped=True, detail={"track": tid})
            seen = [0]

            def step(done: int, _total: int) -> None:
                if progress is not None and done > seen[0]:
                    progress(done - seen[0])
                seen[0] = done

            runs = []
            for k in starts:
                seen[0] = 0
                try:
                    runs.append(s.retrack(tid, k, preset=preset, direction="forward", progress=step, reviewer=reviewer))
                except NothingToTrack:
                    continue
            props = [p for p in (s.proposal(tid, f) for f in range(n)) if p is not None and p.run_id in runs]
            lost = sum(p.status is TrackStatus.LOST for p in props)
    except DroTrackError as e:
        return Outcome(name, False, error=str(e))
    return Outcome(name, True, n, detail={"track": tid, "runs": runs, "proposed": len(props), "lost": lost})


# -- jobs -----------------------------------------------------------------------------------
def ingest_tasks(project: Path, clips: Sequence[Clip], m: Manifest, *, quality: int = 90,
                 fps: float | None = None, resume: bool = False) -> list[Any]:
    """One :class:`~drotrack_annotate.parallel.Task` per clip of the manifest."""
    from drotrack_annotate.parallel import Task

    by_name = {c.name: c for c in clips}
    return [Task(e.name, ingest_clip, (by_name[e.name], project), {"quality": quality, "fps": fps, "resume": resume},
                 weight=e.frames or 0) for e in m.sessions if e.name in by_name]


def track_tasks(project: Path, m: Manifest, *, boxes: dict[str, Box] | None = None, preset: str = DEFAULT_PRESET,
                label: str = "object", resume: bool = False) -> list[Any]:
    """One tracking task per ingested session (``boxes``: first boxes by session name)."""
    from drotrack_annotate.parallel import Task

    boxes = boxes or {}
    unknown = sorted(set(boxes) - {e.name for e in m.sessions})
    if unknown:
        have = ", ".join(sorted(e.name for e in m.sessions)[:10])
        raise InputError(f"--boxes: no session named {', '.join(unknown[:10])} in {project} (have: {have})")
    todo = [e for e in m.sessions if e.status in (INGESTED, TRACKED)]
    if not todo:
        raise InputError(f"{project}: no ingested session to track")
    return [Task(e.name, track_clip, (session_path(project, e.name),),
                 {"box": boxes.get(e.name), "preset": preset, "label": label, "resume": resume},
                 weight=e.frames or 0) for e in todo]


# -- reading a project ----------------------------------------------------------------------
@dataclass(frozen=True)
class SessionRow:
    """One line of ``info PROJECT``: ``proposed`` counts frames with a tracker proposal (also
    under imported ground truth), ``reviewed`` frames a reviewer corrected or accepted,
    ``queue`` the frames the review queue offers."""

    name: str
    status: str
    frames: int | None
    tracks: int | None = None
    proposed: int | None = None
    reviewed: int | None = None
    queue: int | None = None
    error: str = ""


def session_row(name: str, status: str, s: Any, error: str = "") -> SessionRow:
    """The counts of one open session (also a live one: the review UI's list)."""
    summ = s.summary()
    q = len(s.queue(None, n=None)) if summ["tracks"] else 0
    # Proposals under imported ground truth count too: pre-labelling made them.
    proposed = sum(s.proposal(t.track_id, f) is not None for t in s.tracks() for f in range(len(s)))
    return SessionRow(name, status, summ["frames"], len(summ["tracks"]), proposed,
                      sum(t["reviewed"] for t in summ["tracks"]), q, error)


def session_rows(project: Path | str) -> list[SessionRow]:
    """Counts per session (opened read-only: works while jobs or reviewers use them)."""
    from drotrack_annotate.session import Session

    m = read_manifest(project)
    rows = []
    for e in m.sessions:
        d = session_path(project, e.name)
        if e.status == PENDING or not d.is_dir():
            rows.append(SessionRow(e.name, e.status, e.frames, error=e.error))
            continue
        with _named(e.name), Session.open(d, read_only=True, autosave_s=None) as s:
            rows.append(session_row(e.name, e.status, s, e.error))
    return rows


def next_to_review(rows: Sequence[SessionRow]) -> SessionRow:
    """The session a reviewer should open next: the first (manifest order) with frames in its
    queue, else the first without a track (it needs its first box), else the first."""
    ready = [r for r in rows if r.tracks is not None]
    if not ready:
        raise InputError("no ingested session to review")
    return next((r for r in ready if r.queue), next((r for r in ready if not r.tracks), ready[0]))


@dataclass(frozen=True)
class ProjectQueueItem:
    session: str
    track_id: int
    frame: int
    score: float
    reasons: tuple[str, ...]


def project_queue(project: Path | str, n: int | None = 20) -> list[ProjectQueueItem]:
    """The frames most likely wrong across every session, worst first (ties: manifest order)."""
    from drotrack_annotate.session import Session

    m = read_manifest(project)
    items: list[tuple[int, ProjectQueueItem]] = []
    for order, e in enumerate(m.sessions):
        d = session_path(project, e.name)
        if e.status == PENDING or not d.is_dir():
            continue
        with _named(e.name), Session.open(d, read_only=True, autosave_s=None) as s:
            if not s.tracks():
                continue
            for it in s.queue(None, n=None):
                items.append((order, ProjectQueueItem(e.name, it.track_id, it.frame, it.score, it.reasons)))
    items.sort(key=lambda p: (-p[1].score, p[0], p[1].track_id, p[1].frame))
    ranked = [it for _, it in items]
    return ranked if n is None else ranked[:n]


# -- export ---------------------------------------------------------------------------------
def dataset_path(fmt: str, out: Path, name: str, label: str, index: dict[str, int]) -> Path:
    """Where session ``name`` goes in format ``fmt``'s dataset layout under ``out``."""
    if fmt == "uav123":
        return out / "anno" / "UAV123" / f"{name}.txt"
    if fmt == "mot":
        return out / "train" / name
    if fmt == "lasot":
        m = re.fullmatch(r"(.+)-(\d+)", name)
        if m:  # already a LaSOT name: class-N
            return out / m.group(1) / name
        cls = safe_name(label)
        index[cls] = index.get(cls, 0) + 1
        return out / cls / f"{cls}-{index[cls]}"
    if fmt in ("cvat", "coco"):
        return out / f"{name}{'.xml' if fmt == 'cvat' else '.json'}"
    return out / name  # otb, dtb70, got10k, yolo: one sequence folder per session


def export_project(project: Path | str, fmt: str, out: Path | str, *, track_id: int | None = None,
                   reviewed_only: bool = False, force: bool = False, decimals: int = 4,
                   progress: Progress | None = None) -> list[tuple[str, Path, Any]]:
    """Write every ingested session into ``fmt``'s dataset layout, frames included.

    uav123: ``anno/UAV123/<seq>.txt`` + ``data_seq/UAV123/<seq>/000001.jpg``; otb/dtb70:
    ``<seq>/groundtruth_rect.txt`` + ``img/``; got10k: ``<seq>/`` + ``list.txt``; lasot:
    ``<class>/<class>-N/``; mot: ``train/<seq>/``. Returns ``(session, path, summary)``;
    ``summary`` is None for a session without a track (skipped).
    """
    from drotrack_annotate.export import export_session, spec
    from drotrack_annotate.fileio import atomic_write_bytes
    from drotrack_annotate.session import Session

    f = spec(fmt)
    out = Path(out)
    m = read_manifest(project)
    todo = [e for e in m.sessions if e.status in (INGESTED, TRACKED)]
    if not todo:
        raise InputError(f"{project}: no ingested session to export")
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise InputError(f"{out}: already exists and is not empty (use --force to write into it)")
    out.mkdir(parents=True, exist_ok=True)
    index: dict[str, int] = {}
    done: list[tuple[str, Path, Any]] = []
    for e in todo:
        with _named(e.name), Session.open(session_path(project, e.name), read_only=True, autosave_s=None) as s:
            tracks = s.tracks()
            if not tracks:
                done.append((e.name, session_path(project, e.name), None))  # nothing labelled yet
                continue
            tid: int | None = track_id
            if tid is None and not f.multi_track and len(tracks) > 1:
                ids = ", ".join(f"{t.track_id} ({t.label})" for t in tracks)
                raise InputError(f"{e.name}: {len(tracks)} tracks ({ids}); the {f.name} format holds one: pick one with --track")
            label = next((t.label for t in tracks if tid is None or t.track_id == tid), "object")
            dest = dataset_path(f.name, out, e.name, label, index)
            dest.parent.mkdir(parents=True, exist_ok=True)
            summ = export_session(s, f.name, dest, track_id=tid, reviewed_only=reviewed_only, force=force,
                                  with_frames=f.frames, decimals=decimals)
            if f.name == "uav123":
                frames_dir = out / "data_seq" / "UAV123" / e.name
                frames_dir.mkdir(parents=True, exist_ok=True)
                for i in range(len(s)):
                    atomic_write_bytes(frames_dir / f"{i + 1:06d}.jpg", s.frames.jpeg(i))
            done.append((e.name, dest, summ))
            if progress is not None:
                progress(len(s))
    if f.name == "got10k":
        atomic_write_text(out / "list.txt", "".join(f"{name}\n" for name, _, s in done if s is not None))
    return done


@contextlib.contextmanager
def _named(name: str) -> Iterator[None]:
    """Prefix an error with the session it happened in (a project has hundreds)."""
    try:
        yield
    except DroTrackError as e:
        raise type(e)(f"{name}: {e}") from None
