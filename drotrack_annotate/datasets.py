"""Tracking datasets as people have them on disk, read into :class:`Sequence` values.

Layouts (:func:`load_dataset` detects them; a path may be one sequence or a folder of them):

- ``otb`` -- OTB / DTB70: ``<seq>/img/*.jpg`` + ``<seq>/groundtruth_rect.txt``. OTB's
  sequences whose ground truth covers only part of the frames (David 300-770, Football1,
  Freeman3, Freeman4, Diving) are cut to the official ranges.
- ``uav123`` -- UAV123 / UAV123_10fps / UAV20L: ``data_seq/<version>/<folder>/%06d.jpg`` +
  ``anno/<version>/<seq>.txt``. Split sequences (``bird1_1``...) are frame ranges of one folder
  given by the official ``configSeqs.m``: :data:`UAV123_SPLITS` (30 fps table; the 10 fps
  release's ranges are ``(f - 1) / 3 + 1`` of it, which matches its own configSeqs).
- ``got10k`` -- GOT-10k: ``<seq>/*.jpg`` + ``groundtruth.txt`` + ``absence.label`` +
  ``cover.label`` (``absence == 1`` -> absent; ``cover`` 0..8 = visible ratio in eighths).
- ``lasot`` -- LaSOT: ``<class>/<class>-N/img/*.jpg`` + ``groundtruth.txt`` +
  ``full_occlusion.txt`` + ``out_of_view.txt`` (comma-separated 0/1 flags, 1 = absent).
- ``folder`` -- a plain folder + gt file: ``<seq>/img/*.jpg`` + ``<seq>/<seq>.txt`` (the layout
  of ``/work/shared/data/*``).
- ``video`` -- a video file with its gt beside it: ``<name>.mp4`` + ``<name>_gt.txt`` (or
  ``<name>.txt``, or ``<name>_gt.txt`` with another stem in a folder holding one video).
- ``session`` -- a session folder ingested with ``--gt`` (``frames.mcap``): frames and the
  imported ground truth.

All gt files are 1-based ``x,y,w,h`` (read with :func:`drotrack_annotate.boxio.read_boxes`),
converted to 0-based :class:`~drotrack_annotate.types.Box`; ``None`` where absent.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from drotrack_annotate.boxio import read_boxes
from drotrack_annotate.errors import InputError, SourceError
from drotrack_annotate.limits import FPS_MAX, FPS_MIN
from drotrack_annotate.types import Box

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")

#: UAV123 (30 fps) split sequences: name -> (folder, first frame, last frame), 1-based and
#: inclusive, from the official configSeqs.m (cross-checked in the tests against the table
#: shipped with the got10k toolkit). Every other sequence is its folder from frame 1.
UAV123_SPLITS: dict[str, tuple[str, int, int]] = {
    "bird1_1": ("bird1", 1, 253), "bird1_2": ("bird1", 775, 1477), "bird1_3": ("bird1", 1573, 2437),
    "car1_1": ("car1", 1, 751), "car1_2": ("car1", 751, 1627), "car1_3": ("car1", 1627, 2629),
    "car16_1": ("car16", 1, 415), "car16_2": ("car16", 415, 1993),
    "car6_1": ("car6", 1, 487), "car6_2": ("car6", 487, 1807), "car6_3": ("car6", 1807, 2953),
    "car6_4": ("car6", 2953, 3925), "car6_5": ("car6", 3925, 4861),
    "car8_1": ("car8", 1, 1357), "car8_2": ("car8", 1357, 2575),
    "group1_1": ("group1", 1, 1333), "group1_2": ("group1", 1333, 2515),
    "group1_3": ("group1", 2515, 3925), "group1_4": ("group1", 3925, 4873),
    "group2_1": ("group2", 1, 907), "group2_2": ("group2", 907, 1771), "group2_3": ("group2", 1771, 2683),
    "group3_1": ("group3", 1, 1567), "group3_2": ("group3", 1567, 2827),
    "group3_3": ("group3", 2827, 4369), "group3_4": ("group3", 4369, 5527),
    "person12_1": ("person12", 1, 601), "person12_2": ("person12", 601, 1621),
    "person14_1": ("person14", 1, 847), "person14_2": ("person14", 847, 1813),
    "person14_3": ("person14", 1813, 2923),
    "person17_1": ("person17", 1, 1501), "person17_2": ("person17", 1501, 2347),
    "person19_1": ("person19", 1, 1243), "person19_2": ("person19", 1243, 2791),
    "person19_3": ("person19", 2791, 4357),
    "person2_1": ("person2", 1, 1189), "person2_2": ("person2", 1189, 2623),
    "person4_1": ("person4", 1, 1501), "person4_2": ("person4", 1501, 2743),
    "person5_1": ("person5", 1, 877), "person5_2": ("person5", 877, 2101),
    "person7_1": ("person7", 1, 1249), "person7_2": ("person7", 1249, 2065),
    "person8_1": ("person8", 1, 1075), "person8_2": ("person8", 1075, 1525),
    "truck4_1": ("truck4", 1, 577), "truck4_2": ("truck4", 577, 1261),
    "uav1_1": ("uav1", 1, 1555), "uav1_2": ("uav1", 1555, 2377), "uav1_3": ("uav1", 2473, 3469),
}

#: OTB sequences whose ground truth covers a sub-range of the image folder (1-based, inclusive).
OTB_RANGES: dict[str, tuple[int, int]] = {
    "david": (300, 770), "football1": (1, 74), "freeman3": (1, 460), "freeman4": (1, 283), "diving": (1, 215),
}


@dataclass(frozen=True)
class Sequence:
    """One annotated sequence: frames (image files, a video, or a session) and its ground truth.

    ``gt[i]`` is the 0-based box of frame ``i`` or ``None`` when absent; ``absent[i]`` is True
    where the target is not visible (``gt[i] is None`` or the dataset's own flags say so).
    ``cover`` is GOT-10k's visible ratio (0..8) per frame when the dataset has it.
    """

    name: str
    layout: str
    gt: tuple[Box | None, ...]
    absent: tuple[bool, ...]
    frame_paths: tuple[Path, ...] | None = None  # image files, one per frame
    video: Path | None = None  # or a video file (frames decoded in order)
    session: Path | None = None  # or a session folder (frames.mcap)
    cover: tuple[int, ...] | None = None
    meta: dict[str, str] = field(default_factory=dict, compare=False)
    #: The frame rate where the layout states it (UAV123 / UAV123_10fps by version, a video's
    #: container, a session's); None: unknown (the engines' 30 fps default). Engines are told it.
    fps: float | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if len(self.absent) != len(self.gt):
            raise InputError(f"{self.name}: {len(self.absent)} absent flags for {len(self.gt)} boxes")
        if self.frame_paths is not None and len(self.frame_paths) != len(self.gt):
            raise InputError(f"{self.name}: {len(self.frame_paths)} frames but {len(self.gt)} ground-truth lines")
        if sum(x is not None for x in (self.frame_paths, self.video, self.session)) != 1:
            raise InputError(f"{self.name}: a sequence needs exactly one frame source")

    def __len__(self) -> int:
        return len(self.gt)

    def first_box(self) -> Box:
        """The box OPE initialises from: frame 0's ground truth (refused when absent)."""
        if self.gt[0] is None:
            raise InputError(f"{self.name}: no ground-truth box on frame 1 to initialise a tracker from")
        return self.gt[0]

    def truncated(self, n: int) -> "Sequence":
        """The first ``n`` frames (``--max-frames``)."""
        if n >= len(self):
            return self
        return Sequence(
            name=self.name, layout=self.layout, gt=self.gt[:n], absent=self.absent[:n],
            frame_paths=self.frame_paths[:n] if self.frame_paths is not None else None,
            video=self.video, session=self.session,
            cover=self.cover[:n] if self.cover is not None else None, meta=self.meta, fps=self.fps,
        )

    def iter_frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(i, frame)`` for every frame in order; frames are BGR uint8 ``(H, W, 3)``."""
        n = len(self)
        if self.frame_paths is not None:
            for i, p in enumerate(self.frame_paths):
                yield i, read_image(p)
        elif self.video is not None:
            cap = cv2.VideoCapture(str(self.video))
            if not cap.isOpened():
                raise SourceError(f"{self.video}: cannot open video")
            try:
                for i in range(n):
                    ok, frame = cap.read()
                    if not ok:
                        raise SourceError(f"{self.video}: video ends at frame {i + 1}, gt has {n} lines")
                    yield i, frame
            finally:
                cap.release()
        else:
            from drotrack_annotate.store.frames import FrameStore

            with FrameStore.open(self.session) as fs:
                yield from fs.iter_frames(0, n)


def read_image(path: Path) -> np.ndarray:
    """BGR uint8 ``(H, W, 3)`` image; a clear error for a missing or corrupt file."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SourceError(f"{path}: cannot read image (missing or corrupt)")
    return img


_NUM = re.compile(r"(\d+)")


def _natural_key(p: Path) -> tuple:
    # "img10.jpg" after "img9.jpg": compare digit runs as numbers.
    return tuple(int(t) if t.isdigit() else t for t in _NUM.split(p.name))


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder in natural order."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file()), key=_natural_key)


def _flags_file(path: Path, n: int, sep: str | None = None) -> list[int] | None:
    """0/1 (or small int) flags, one per frame, newline or comma separated; None when missing."""
    if not path.exists():
        return None
    toks = [t for t in re.split(r"[,\s]+", path.read_text().strip()) if t]
    try:
        vals = [int(float(t)) for t in toks]
    except ValueError:
        raise InputError(f"{path}: expected integer flags, one per frame") from None
    if len(vals) != n:
        raise InputError(f"{path}: {len(vals)} flags but {n} frames")
    return vals


def _make(name: str, layout: str, frames: list[Path], gt: list[Box | None],
          absent_flags: list[bool] | None = None, cover: list[int] | None = None,
          gt_path: Path | None = None) -> Sequence:
    if not frames:
        raise SourceError(f"{name}: no image files")
    if len(frames) != len(gt):
        where = gt_path or name
        raise InputError(f"{where}: {len(gt)} ground-truth lines but {len(frames)} frames")
    absent = [b is None for b in gt]
    if absent_flags is not None:
        absent = [a or f for a, f in zip(absent, absent_flags)]
    return Sequence(name=name, layout=layout, gt=tuple(gt), absent=tuple(absent), frame_paths=tuple(frames),
                    cover=tuple(cover) if cover is not None else None)


# -- one sequence per layout ---------------------------------------------------------------

def load_otb(seq_dir: Path) -> Sequence:
    """OTB / DTB70: ``img/`` + ``groundtruth_rect.txt``."""
    gt_path = seq_dir / "groundtruth_rect.txt"
    gt = read_boxes(gt_path)
    frames = list_images(seq_dir / "img")
    rng = OTB_RANGES.get(seq_dir.name.lower())
    if rng is not None and len(frames) > len(gt):
        frames = frames[rng[0] - 1: rng[1]]
    return _make(seq_dir.name, "otb", frames, gt, gt_path=gt_path)


def load_folder(seq_dir: Path) -> Sequence:
    """Plain folder: ``img/`` + ``<seq>.txt``."""
    gt_path = seq_dir / f"{seq_dir.name}.txt"
    return _make(seq_dir.name, "folder", list_images(seq_dir / "img"), read_boxes(gt_path), gt_path=gt_path)


def load_got10k(seq_dir: Path) -> Sequence:
    """GOT-10k: frames in the folder + ``groundtruth.txt``, ``absence.label``, ``cover.label``."""
    gt_path = seq_dir / "groundtruth.txt"
    gt = read_boxes(gt_path)
    frames = list_images(seq_dir)
    if len(gt) == 1 and len(frames) > 1:
        raise InputError(f"{gt_path}: only the first frame is annotated (GOT-10k test split: no public ground truth)")
    absence = _flags_file(seq_dir / "absence.label", len(gt))
    cover = _flags_file(seq_dir / "cover.label", len(gt))
    # GOT-10k marks absent frames with absence=1 (their boxes are meaningless); cover 0 is fully hidden.
    flags = [bool(a) for a in absence] if absence is not None else None
    if flags is not None:
        gt = [None if f else b for b, f in zip(gt, flags)]
    return _make(seq_dir.name, "got10k", frames, gt, flags, cover, gt_path=gt_path)


def load_lasot(seq_dir: Path) -> Sequence:
    """LaSOT: ``img/`` + ``groundtruth.txt`` + ``full_occlusion.txt`` + ``out_of_view.txt``."""
    gt_path = seq_dir / "groundtruth.txt"
    gt = read_boxes(gt_path)
    occ = _flags_file(seq_dir / "full_occlusion.txt", len(gt))
    oov = _flags_file(seq_dir / "out_of_view.txt", len(gt))
    flags = None
    if occ is not None or oov is not None:
        flags = [bool(a) or bool(b) for a, b in zip(occ or [0] * len(gt), oov or [0] * len(gt))]
        gt = [None if f else b for b, f in zip(gt, flags)]
    return _make(seq_dir.name, "lasot", list_images(seq_dir / "img"), gt, flags, gt_path=gt_path)


def load_video(video: Path, gt_path: Path) -> Sequence:
    """A video file and its 1-based gt file; the frame count is checked against the video."""
    gt = read_boxes(gt_path)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise SourceError(f"{video}: cannot open video")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    rate = float(cap.get(cv2.CAP_PROP_FPS))
    cap.release()
    if count > 0 and count < len(gt):
        raise InputError(f"{gt_path}: {len(gt)} ground-truth lines but {video.name} has {count} frames")
    fps = rate if FPS_MIN <= rate <= FPS_MAX else None  # NaN or 0: the container does not say
    return Sequence(name=video.stem, layout="video", gt=tuple(gt), absent=tuple(b is None for b in gt), video=video, fps=fps)


def load_session(session_dir: Path) -> Sequence:
    """A session folder ingested with ``--gt``: its frames and the imported ground truth."""
    from drotrack_annotate.store.frames import FrameStore, read_imported_gt

    gt = read_imported_gt(session_dir)
    if gt is None:
        raise InputError(f"{session_dir}: session has no imported ground truth (ingest it with --gt)")
    with FrameStore.open(session_dir) as fs:
        name = fs.info.name or session_dir.name
        fps = fs.info.fps
    return Sequence(name=name, layout="session", gt=tuple(gt), absent=tuple(b is None for b in gt),
                    session=session_dir, fps=fps)


def load_uav123(root: Path, version: str | None = None) -> list[Sequence]:
    """UAV123-style root (``anno/`` + ``data_seq/``); every version found unless one is named."""
    anno_root = root / "anno"
    versions = [version] if version else sorted(p.name for p in anno_root.iterdir() if p.is_dir())
    out: list[Sequence] = []
    for ver in versions:
        step = 3 if "10fps" in ver.lower() else 1
        for gt_path in sorted((anno_root / ver).glob("*.txt"), key=_natural_key):
            name = gt_path.stem
            gt = read_boxes(gt_path)
            if ver.upper() != "UAV20L" and name in UAV123_SPLITS:
                folder, first, _last = UAV123_SPLITS[name]
                first = (first - 1) // step + 1
            else:
                folder, first = name, 1
            # UAV20L's frames are UAV123's folders (data_seq/UAV123/<folder>), as in the release
            data_ver = ver if (root / "data_seq" / ver).is_dir() else "UAV123"
            seq_dir = root / "data_seq" / data_ver / folder
            if not seq_dir.is_dir():
                raise SourceError(f"{seq_dir}: frame folder for {gt_path} not found")
            frames = [seq_dir / f"{k:06d}.jpg" for k in range(first, first + len(gt))]
            missing = [p for p in (frames[0], frames[-1]) if not p.exists()]
            if missing:
                raise SourceError(f"{missing[0]}: missing frame of {name} ({len(gt)} gt lines from frame {first})")
            seq = _make(name, "uav123", frames, gt, gt_path=gt_path)
            seq.meta["version"] = ver
            # UAV123 and UAV20L are 30 fps; the 10 fps release keeps every third frame.
            out.append(dataclasses.replace(seq, fps=30.0 / step))
    return out


def detect_sequence(d: Path) -> Sequence | None:
    """The sequence stored in folder ``d`` under any single-sequence layout, or None."""
    if (d / "frames.mcap").is_file():
        return load_session(d)
    has_img = (d / "img").is_dir()
    if (d / "groundtruth_rect.txt").is_file() and has_img:
        return load_otb(d)
    if (d / "groundtruth.txt").is_file():
        return load_lasot(d) if has_img else load_got10k(d)
    if (d / f"{d.name}.txt").is_file() and has_img:
        return load_folder(d)
    videos = sorted(p for p in d.iterdir() if p.suffix.lower() in VIDEO_EXTS and p.is_file())
    pairs: list[Sequence] = []
    for v in videos:
        for cand in (d / f"{v.stem}_gt.txt", d / f"{v.stem}.txt"):
            if cand.is_file():
                pairs.append(load_video(v, cand))
                break
    if len(videos) == 1 and not pairs:
        gts = sorted(d.glob("*_gt.txt"))
        if len(gts) == 1:
            pairs.append(load_video(videos[0], gts[0]))
    if len(pairs) == 1:
        return pairs[0]
    return None


def load_dataset(path: Path | str, sequences: list[str] | None = None) -> list[Sequence]:
    """Every sequence under ``path`` (one sequence folder, or a dataset root), layout detected.

    ``sequences``: keep only these names (an unknown name is an error naming the known ones).
    """
    root = Path(path)
    if not root.exists():
        raise SourceError(f"{root}: no such folder")
    if root.is_file():
        if root.suffix.lower() in VIDEO_EXTS:
            for cand in (root.with_name(f"{root.stem}_gt.txt"), root.with_suffix(".txt")):
                if cand.is_file():
                    return _select([load_video(root, cand)], sequences, root)
            raise InputError(f"{root}: no ground-truth file {root.stem}_gt.txt beside the video")
        raise SourceError(f"{root}: expected a dataset folder")
    if (root / "anno").is_dir() and (root / "data_seq").is_dir():
        return _select(load_uav123(root), sequences, root)
    one = detect_sequence(root)
    if one is not None:
        return _select([one], sequences, root)
    out: list[Sequence] = []
    for sub in sorted((p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")), key=_natural_key):
        seq = detect_sequence(sub)
        if seq is not None:
            out.append(seq)
            continue
        # LaSOT nests sequences one level deeper: <class>/<class>-N/.
        for sub2 in sorted((p for p in sub.iterdir() if p.is_dir()), key=_natural_key):
            seq = detect_sequence(sub2)
            if seq is not None:
                out.append(seq)
    if not out:
        raise SourceError(
            f"{root}: no sequences found (expected OTB/DTB70, UAV123, GOT-10k, LaSOT, <seq>/img + <seq>/<seq>.txt, "
            "a video with <name>_gt.txt, or a session ingested with --gt)"
        )
    return _select(out, sequences, root)


def _select(seqs: list[Sequence], names: list[str] | None, root: Path) -> list[Sequence]:
    if not names:
        return seqs
    by_name = {s.name: s for s in seqs}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        known = ", ".join(sorted(by_name)[:20])
        raise InputError(f"{root}: no sequence named {', '.join(unknown)} (have: {known})")
    return [by_name[n] for n in names]


def strided(frames: np.ndarray | list, gt: list[Box | None], stride: int) -> tuple[np.ndarray | list, list[Box | None]]:
    """Frames ``0, K, 2K, ...`` with their ground-truth rows: a clip at ``fps`` seen at ``fps / K``.

    UAV123_10fps is UAV123 with frames ``1, 4, 7, ...`` (1-based) kept, i.e. stride 3 from frame
    0 (five of the six shared clips are that cut already: stride 3 shows them at 3.3 fps); the target and the camera move ``K`` times farther between the frames a tracker sees.
    ``frames`` may be a memory-mapped ``(N, H, W, 3)`` array (the slice is a view, nothing is
    read) or a list. Frame ``j`` of the result is input frame ``j * K`` and ``gt`` row ``j`` is
    its box, so the OPE and the corrections are counted over the kept frames only.
    """
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise InputError(f"stride must be a positive integer, got {stride!r}")
    if len(frames) != len(gt):
        raise InputError(f"{len(frames)} frames but {len(gt)} ground-truth rows")
    return frames[::stride], list(gt[::stride])
