"""MOTChallenge ground truth: ``<seq>/gt/gt.txt`` + ``<seq>/seqinfo.ini`` (+ ``img1/``).

``gt.txt`` rows are ``frame,id,x,y,w,h,conf,class,visibility``: 1-based frame numbers and
1-based pixels (MOT's MATLAB devkit convention, converted through :mod:`boxio`), ``conf`` 1
("consider this box"), ``class`` an id and ``visibility`` the visible ratio in ``[0, 1]``.
A frame where an object is not seen simply has no row. ``seqinfo.ini`` holds integers only
(``frameRate`` too: MOTChallenge's files do, and datumaro parses them with ``int()``).

Class ids: TrackEval scores MOT17 class 1 (pedestrian) and treats 2, 7, 8 and 12 as
distractors, so without ``--label-map`` every track is written as class 1 and all of them
are scored; a label map gives each label its own id. Class names go to ``gt/labels.txt``
(one name per line, class id = line number), the file CVAT and Datumaro read for non-MOT
labels; without it the MOT17 class names are assumed.

Written: present -> visibility 1, occluded -> visibility 0.5; absent, out-of-view and
unreviewed frames have no row. Read: visibility 1 -> present, below 1 -> occluded (MOT17
annotates fully hidden people with visibility 0 and datumaro writes occluded boxes as 0.0:
both are boxes, not absences); no row -> absent. Pixels are 1-based unless ``--zero-based``,
or the folder is what datumaro and CVAT write (``gt/labels.txt`` and no ``seqinfo.ini``):
their MOT writer stores its 0-based boxes unchanged. Rows with id -1 (untracked detections)
are linked into tracks by IoU. Lost: out-of-view vs absent, the exact visible ratio.
MOT15-style 10-column rows (world coordinates ``-1,-1,-1``) are read as class 1, fully visible.
"""

from __future__ import annotations

import configparser
from collections.abc import Mapping, Sequence
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    check_size,
    class_ids,
    fmt_num,
    frame_count_of,
    imported,
    integer,
    kind,
    link_boxes,
    number,
    read_text,
    visible_box,
    write_folder,
)
from drotrack_annotate.types import Box, FrameLabel, FrameState, SequenceInfo

OCCLUDED_VISIBILITY = 0.5
#: MOT17/MOT20 class ids (TrackEval's names), used when ``gt/labels.txt`` is missing.
MOT_CLASSES = {
    1: "pedestrian", 2: "person_on_vehicle", 3: "car", 4: "bicycle", 5: "motorbike",
    6: "non_mot_vehicle", 7: "static_person", 8: "distractor", 9: "occluder",
    10: "occluder_on_ground", 11: "occluder_full", 12: "reflection",
}  # fmt: skip


def frame_name(i: int) -> str:
    return f"img1/{i + 1:06d}.jpg"


def mot_classes(tracks: Sequence[LabelTrack], label_map: Mapping[str, int] | None) -> dict[str, int]:
    """Label -> MOT class id: the label map's, else 1 (what TrackEval scores) for all."""
    if label_map is not None:
        return class_ids(tracks, 1, label_map)
    return {t.label: 1 for t in tracks}


def labels_file(classes: Mapping[str, int]) -> str:
    """``gt/labels.txt``: line k names class k (a class no track uses: MOT17's name)."""
    by_id: dict[int, list[str]] = {}
    for name, cid in classes.items():
        by_id.setdefault(cid, []).append(name)
    top = max(by_id, default=0)
    names = []
    for cid in range(1, top + 1):
        got = by_id.get(cid)
        # Several labels merged into class 1 (no label map): one neutral name.
        names.append(got[0] if got and len(got) == 1 else ("object" if got else MOT_CLASSES.get(cid, f"class{cid}")))
    return "".join(n + "\n" for n in names)


def render_mot(
    tracks: Sequence[LabelTrack], info: SequenceInfo, decimals: int, label_map: Mapping[str, int] | None = None
) -> dict[str, str]:
    classes = mot_classes(tracks, label_map)
    rows: list[tuple[int, int, str]] = []
    for t in tracks:
        for lab in t.labels:
            box = visible_box(lab)
            if box is None:
                continue
            vis = OCCLUDED_VISIBILITY if kind(lab) is FrameState.OCCLUDED else 1.0
            xywh = boxio.format_box(box, True, decimals)
            rows.append((lab.frame, t.track_id, f"{xywh},1,{classes[t.label]},{fmt_num(vis, 3)}"))
    rows.sort()
    gt = "".join(f"{f + 1},{tid},{rest}\n" for f, tid, rest in rows)
    seqinfo = (
        "[Sequence]\n"
        f"name={info.name or 'sequence'}\n"
        "imDir=img1\n"
        f"frameRate={max(1, round(info.fps))}\n"
        f"seqLength={info.frame_count}\n"
        f"imWidth={info.width}\n"
        f"imHeight={info.height}\n"
        "imExt=.jpg\n"
    )
    return {"gt/gt.txt": gt, "gt/labels.txt": labels_file(classes), "seqinfo.ini": seqinfo}


def write_mot(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
    label_map: Mapping[str, int] | None = None,
) -> list[Path]:
    """Write the sequence folder ``out`` (every track; ids are the session's track ids)."""
    n = frame_count_of(tracks, info)
    fo = FramesOut(frame_name, range(n), frames) if frames else None
    entries = write_folder(out, render_mot(tracks, info, decimals, label_map), force, fo)
    return [out / e for e in entries]


def _seqinfo(path: Path, info: SequenceInfo | None) -> SequenceInfo | None:
    if not path.exists():
        return None
    cp = configparser.ConfigParser()
    try:
        cp.read_string(read_text(path), source=str(path))
    except configparser.Error as e:
        line = getattr(e, "lineno", None)
        raise InputError(f"{path}:{line}: {e.message.splitlines()[0]}" if line else f"{path}: {e}") from None
    if not cp.has_section("Sequence"):
        raise InputError(f"{path}: no [Sequence] section")
    sec = cp["Sequence"]

    def get(key: str) -> int:
        if key not in sec:
            raise InputError(f"{path}: [Sequence] has no {key}")
        return integer(sec[key], str(path), key)

    width, height, length = get("imWidth"), get("imHeight"), get("seqLength")
    fps = number(sec.get("frameRate", "0"), str(path), "frameRate")
    check_size(path, width, height, info)
    if info is not None and length != info.frame_count:
        raise InputError(f"{path}: seqLength={length} but the sequence has {info.frame_count} frames")
    return SequenceInfo(width, height, fps, length, str(path.parent), sec.get("name", path.parent.name))


def _class_names(path: Path) -> dict[int, str]:
    if not path.exists():
        return dict(MOT_CLASSES)
    names = [ln.strip() for ln in read_text(path).splitlines() if ln.strip()]
    return {i: name for i, name in enumerate(names, start=1)}


def read_mot(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a MOT sequence folder (or its ``gt/gt.txt``)."""
    gt_path = path / "gt" / "gt.txt" if path.is_dir() else path
    folder = gt_path.parent.parent if gt_path.parent.name == "gt" else gt_path.parent
    seq = _seqinfo(folder / "seqinfo.ini", info)
    names = _class_names(gt_path.parent / "labels.txt")
    zero_based = opts.zero_based
    if zero_based is None:  # datumaro / CVAT: labels.txt and no seqinfo.ini, 0-based boxes
        zero_based = (gt_path.parent / "labels.txt").exists() and seq is None
    off = 0.0 if zero_based else boxio.ONE_BASED_OFFSET
    n = info.frame_count if info is not None else (seq.frame_count if seq else None)
    boxes: dict[int, dict[int, tuple[Box | None, FrameState]]] = {}
    untracked: dict[int, dict[int, list[tuple[Box, FrameState]]]] = {}  # class -> frame -> boxes
    track_class: dict[int, tuple[int, int]] = {}  # id -> (class, first line)
    for lineno, line in enumerate(read_text(gt_path).splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{gt_path}:{lineno}"
        f = [v.strip() for v in line.split(",")]
        if len(f) < 6:
            raise InputError(f"{where}: expected frame,id,x,y,w,h,conf,class,visibility, got {len(f)} values")
        frame, tid = integer(f[0], where, "frame"), integer(f[1], where, "id")
        if frame < 1 or (n is not None and frame > n):
            raise InputError(f"{where}: frame {frame} outside 1..{n if n is not None else '?'} (MOT frames are 1-based)")
        x, y, w, h = (number(v, where, k) for v, k in zip(f[2:6], "xywh"))
        mot15 = len(f) >= 10  # frame,id,x,y,w,h,conf,wx,wy,wz
        cls = 1 if mot15 or len(f) < 8 else integer(f[7], where, "class")
        vis = 1.0 if mot15 or len(f) < 9 else number(f[8], where, "visibility")
        if not 0.0 <= vis <= 1.0:
            raise InputError(f"{where}: visibility {vis:g} outside [0, 1]")
        if cls not in names:
            raise InputError(f"{where}: class {cls} is not in {gt_path.parent / 'labels.txt'}")
        if w <= 0 or h <= 0:
            entry: tuple[Box | None, FrameState] = (None, FrameState.ABSENT)
        else:
            entry = (Box(x - off, y - off, w, h), FrameState.PRESENT if vis >= 1.0 else FrameState.OCCLUDED)
        if tid < 0:  # an untracked detection: linked into tracks below
            if entry[0] is not None:
                untracked.setdefault(cls, {}).setdefault(frame - 1, []).append(entry)  # type: ignore[arg-type]
            continue
        first = track_class.setdefault(tid, (cls, lineno))
        if first[0] != cls:
            raise InputError(f"{where}: track {tid} is class {cls} here but class {first[0]} on line {first[1]}")
        per = boxes.setdefault(tid, {})
        if frame - 1 in per:
            raise InputError(f"{where}: track {tid} has a second box on frame {frame}")
        per[frame - 1] = entry
    next_id = max(boxes, default=0) + 1
    for cls in sorted(untracked):
        for linked in link_boxes(untracked[cls], opts.link_iou):
            boxes[next_id] = dict(linked)
            track_class[next_id] = (cls, 0)
            next_id += 1
    if not boxes:
        raise InputError(f"{gt_path}: no boxes in file")
    if n is None:
        n = max(f for per in boxes.values() for f in per) + 1
    tracks = []
    for tid in sorted(boxes):
        per = boxes[tid]
        labels: list[FrameLabel] = [
            imported(i, *per[i]) if i in per else imported(i, None, FrameState.ABSENT) for i in range(n)
        ]
        tracks.append(LabelTrack(tid, names[track_class[tid][0]], tuple(labels)))
    return ReadResult(tuple(tracks), seq)
