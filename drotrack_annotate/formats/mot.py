"""MOTChallenge ground truth: ``<seq>/gt/gt.txt`` + ``<seq>/seqinfo.ini`` (+ ``img1/``).

``gt.txt`` rows are ``frame,id,x,y,w,h,conf,class,visibility``: 1-based frame numbers and
1-based pixels (MOT's MATLAB devkit convention, converted through :mod:`boxio`), ``conf`` 1
("consider this box"), ``class`` an id and ``visibility`` the visible ratio in ``[0, 1]``.
A frame where an object is not seen simply has no row. Class names go to ``gt/labels.txt``
(one name per line, class id = line number), the file CVAT and Datumaro read for
non-MOT labels; without it the MOT17 class names are assumed.

Written: present -> visibility 1, occluded -> visibility 0.5; absent, out-of-view and
unreviewed frames have no row. Read: visibility 1 -> present, (0, 1) -> occluded, 0 ->
absent; no row -> absent. Lost: out-of-view vs absent, the exact visible ratio. MOT15-style
10-column rows (world coordinates ``-1,-1,-1``) are read as class 1, fully visible.
"""

from __future__ import annotations

import configparser
from collections.abc import Sequence
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadResult,
    check_size,
    class_ids,
    fmt_num,
    frame_count_of,
    imported,
    integer,
    kind,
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


def render_mot(tracks: Sequence[LabelTrack], info: SequenceInfo, decimals: int) -> dict[str, str]:
    classes = class_ids(tracks, first=1)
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
        f"frameRate={fmt_num(info.fps, 3)}\n"
        f"seqLength={info.frame_count}\n"
        f"imWidth={info.width}\n"
        f"imHeight={info.height}\n"
        "imExt=.jpg\n"
    )
    labels = "".join(name + "\n" for name in classes)
    return {"gt/gt.txt": gt, "gt/labels.txt": labels, "seqinfo.ini": seqinfo}


def write_mot(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write the sequence folder ``out`` (every track; ids are the session's track ids)."""
    n = frame_count_of(tracks, info)
    fo = FramesOut(frame_name, range(n), frames) if frames else None
    entries = write_folder(out, render_mot(tracks, info, decimals), force, fo)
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


def read_mot(path: Path, info: SequenceInfo | None = None) -> ReadResult:
    """Read a MOT sequence folder (or its ``gt/gt.txt``)."""
    gt_path = path / "gt" / "gt.txt" if path.is_dir() else path
    folder = gt_path.parent.parent if gt_path.parent.name == "gt" else gt_path.parent
    seq = _seqinfo(folder / "seqinfo.ini", info)
    names = _class_names(gt_path.parent / "labels.txt")
    n = info.frame_count if info is not None else (seq.frame_count if seq else None)
    boxes: dict[int, dict[int, tuple[Box | None, FrameState]]] = {}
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
        first = track_class.setdefault(tid, (cls, lineno))
        if first[0] != cls:
            raise InputError(f"{where}: track {tid} is class {cls} here but class {first[0]} on line {first[1]}")
        per = boxes.setdefault(tid, {})
        if frame - 1 in per:
            raise InputError(f"{where}: track {tid} has a second box on frame {frame}")
        if w <= 0 or h <= 0 or vis <= 0.0:
            per[frame - 1] = (None, FrameState.ABSENT)
        else:
            off = boxio.ONE_BASED_OFFSET
            state = FrameState.PRESENT if vis >= 1.0 else FrameState.OCCLUDED
            per[frame - 1] = (Box(x - off, y - off, w, h), state)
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
