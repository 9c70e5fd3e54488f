"""YOLO (Ultralytics / darknet) labels: ``labels/<frame>.txt`` with ``cls cx cy w h`` lines.

Coordinates are the box centre and size divided by the frame width / height (0..1, so the
box is clipped to the frame first: Ultralytics drops labels outside ``[0, 1]``); classes are
0-based ids named in ``data.yaml`` (Ultralytics) -- ``obj.names`` / ``classes.txt`` (darknet,
CVAT's YOLO 1.1) are read too. Label files are named like CVAT's frames,
``frame_000000.txt`` (0-based), and ``--with-frames`` writes ``images/frame_000000.jpg``
beside them, the layout Ultralytics expects (it finds a label by replacing ``/images/``
with ``/labels/`` in the image's path).

``data.yaml`` has no ``path:`` (Ultralytics then resolves everything against the yaml's
own folder; ``path: .`` would be resolved against its datasets folder) and names the
split as image lists: ``train.txt`` and ``val.txt``. Frames of one clip are near
duplicates, so the held-out frames are one contiguous block, the last ``val_fraction``
of the labelled frames; ``val_fraction`` 0 writes one split, used for both, and says so.
Class ids are the label map's, else 0.. in sorted label order; ``names`` is complete
from 0 to the largest id (Ultralytics counts classes by it).

Written: one file per frame, an EMPTY file where no track is visible (a negative image);
a frame where nothing is known (``--only-reviewed``) gets no file (and no image, so it is
not trained as a negative). Lost: occluded (reads back as present), out-of-view vs absent,
track identity: a YOLO file has no track ids, so on import each class is one track, and
boxes of one class are linked into tracks by IoU (:func:`link_boxes`) when a frame holds
two of them.
"""

from __future__ import annotations

import re
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    class_ids,
    fmt_num,
    frame_count_of,
    imported,
    known_frames,
    integer,
    kind,
    split_by_iou,
    number,
    read_text,
    unknown,
    visible_box,
    write_folder,
)
from drotrack_annotate.types import Box, FrameLabel, FrameState, SequenceInfo

#: Normalised coordinates with 8 decimals: under 1e-4 px even on an 8K frame.
DECIMALS = 8
_NAME = re.compile(r"frame_(\d+)$")


def label_name(i: int) -> str:
    return f"labels/frame_{i:06d}.txt"


def image_name(i: int) -> str:
    return f"images/frame_{i:06d}.jpg"


def _line(cls: int, box: Box, info: SequenceInfo) -> str:
    b = box.clipped(info.width, info.height)
    vals = (b.cx / info.width, b.cy / info.height, b.w / info.width, b.h / info.height)
    return f"{cls} " + " ".join(fmt_num(v, DECIMALS) for v in vals)


def split(known: Sequence[int], val_fraction: float) -> tuple[list[int], list[int]]:
    """(train, val) frames: the last ``val_fraction`` of ``known`` as one block held out."""
    if not 0.0 <= val_fraction < 1.0:
        raise InputError(f"--val-fraction must be in [0, 1), got {val_fraction:g}")
    k = math.ceil(len(known) * val_fraction) if val_fraction else 0
    if k == 0 or k >= len(known):
        return list(known), []
    return list(known[:-k]), list(known[-k:])


def render_yolo(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    label_map: Mapping[str, int] | None = None,
    val_fraction: float = 0.2,
) -> dict[str, str]:
    classes = class_ids(tracks, 0, label_map)
    files: dict[str, str] = {}
    known = known_frames(tracks, info.frame_count)
    for i in known:
        lines = []
        for t in tracks:
            box = visible_box(t.labels[i])
            if box is not None and not box.clipped(info.width, info.height).is_empty():
                lines.append(_line(classes[t.label], box, info) + "\n")
        files[label_name(i)] = "".join(lines)
    by_id = {cid: name for name, cid in classes.items()}
    top = max(by_id, default=-1)
    names = "".join(f"  {cid}: {_yaml_str(by_id.get(cid, f'class{cid}'))}\n" for cid in range(top + 1))
    train, val = split(known, val_fraction)
    files["train.txt"] = "".join(f"./{image_name(i)}\n" for i in train)
    if val:
        files["val.txt"] = "".join(f"./{image_name(i)}\n" for i in val)
        how = (f"# val: the last {len(val)} of {len(known)} labelled frames, one block (frames "
               f"{val[0]}-{val[-1]}): neighbouring frames are near duplicates\nval: val.txt\n")
    else:
        how = "# one split: no frames held out, val is the training set\nval: train.txt\n"
    files["data.yaml"] = (
        f"# {info.name or 'sequence'}: {info.width}x{info.height}, {info.frame_count} frames\n"
        "# no path: key, so Ultralytics resolves these against this file's folder\n"
        f"train: train.txt\n{how}nc: {top + 1}\nnames:\n{names}"
    )
    return files


def _yaml_str(s: str) -> str:
    """A class name as a YAML scalar: bare when plain, else double-quoted with escapes."""
    # YAML 1.1 (PyYAML, which Ultralytics uses) reads these bare words as booleans / null.
    reserved = {"y", "n", "yes", "no", "true", "false", "on", "off", "null"}
    if re.fullmatch(r"[A-Za-z_][\w\-]*( [\w\-]+)*", s) and s.lower() not in reserved:
        return s
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _yaml_scalar(text: str, where: str) -> str:
    """Parse a plain, 'single' or "double" quoted YAML scalar, dropping a trailing comment."""
    text = text.strip()
    if text.startswith('"'):
        m = re.match(r'"((?:[^"\\]|\\.)*)"\s*(#.*)?$', text)
        if not m:
            raise InputError(f"{where}: unterminated quoted name {text!r}")
        return re.sub(r"\\(.)", r"\1", m.group(1))
    if text.startswith("'"):
        m = re.match(r"'((?:[^']|'')*)'\s*(#.*)?$", text)
        if not m:
            raise InputError(f"{where}: unterminated quoted name {text!r}")
        return m.group(1).replace("''", "'")
    return re.split(r"\s+#", text, maxsplit=1)[0].strip()


def write_yolo(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
    label_map: Mapping[str, int] | None = None,
    val_fraction: float = 0.2,
) -> list[Path]:
    """Write the dataset folder ``out`` (``labels/``, ``data.yaml``, ``images/`` with frames)."""
    n = frame_count_of(tracks, info)
    fo = FramesOut(image_name, known_frames(tracks, n), frames) if frames else None
    entries = write_folder(out, render_yolo(tracks, info, label_map, val_fraction), force, fo)
    return [out / e for e in entries]


def _names(folder: Path) -> dict[int, str]:
    """Class id -> name from ``data.yaml`` (the ``names:`` list or map) or a names file."""
    yaml_path = folder / "data.yaml"
    if yaml_path.exists():
        return _yaml_names(yaml_path)
    for fname in ("obj.names", "classes.txt"):
        p = folder / fname
        if p.exists():
            return {i: ln.strip() for i, ln in enumerate(read_text(p).splitlines()) if ln.strip()}
    return {}


def _yaml_names(path: Path) -> dict[int, str]:
    """The ``names`` of an Ultralytics data.yaml: ``names: [a, b]``, a ``- a`` list or ``0: a``."""
    lines = read_text(path).splitlines()
    out: dict[int, str] = {}
    for k, ln in enumerate(lines):
        m = re.match(r"names:\s*(.*)$", ln)
        if not m:
            continue
        rest = m.group(1).strip()
        if rest.startswith("["):
            # Flow list: split on commas outside quotes.
            body = re.match(r"\[(.*)\]\s*(#.*)?$", rest)
            if not body:
                raise InputError(f"{path}:{k + 1}: cannot read the names list {rest!r}")
            items = re.findall(r'\s*("(?:[^"\\]|\\.)*"|\'(?:[^\']|\'\')*\'|[^,]+)\s*(?:,|$)', body.group(1))
            return {i: _yaml_scalar(it, f"{path}:{k + 1}") for i, it in enumerate(items) if it.strip()}
        for j, sub in enumerate(lines[k + 1 :], start=k + 2):
            if not sub.strip() or sub.lstrip().startswith("#"):
                continue
            if not sub.startswith((" ", "\t")):
                break
            item = sub.strip()
            if item.startswith("- "):
                out[len(out)] = _yaml_scalar(item[2:], f"{path}:{j}")
            elif mm := re.match(r"(\d+)\s*:\s*(.+)$", item):
                out[int(mm.group(1))] = _yaml_scalar(mm.group(2), f"{path}:{j}")
            else:
                raise InputError(f"{path}:{j}: cannot read class name {item!r}")
        return out
    return out


def read_yolo(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a YOLO dataset folder (or its ``labels/`` folder). Needs the frame size."""
    if not path.is_dir():
        raise InputError(f"{path}: expected a YOLO folder (with labels/ and data.yaml)")
    labels_dir = path
    for sub in ("labels", "obj_train_data", "obj_valid_data"):
        if (path / sub).is_dir():
            labels_dir = path / sub
            break
    folder = labels_dir.parent if labels_dir != path else path
    if info is None or not info.width:
        raise InputError(f"{path}: YOLO coordinates are relative; the frame size is needed (import into a session)")
    # labels/<split>/ (Ultralytics' layout, what datumaro writes) or labels/ itself.
    found = [*labels_dir.glob("*.txt"), *labels_dir.glob("*/*.txt")] if labels_dir != path else [*path.glob("*.txt")]
    files = sorted(p for p in found if p.name not in ("classes.txt", "train.txt", "valid.txt", "val.txt", "test.txt"))
    if not files:
        raise InputError(f"{labels_dir}: no label files (*.txt)")
    n = info.frame_count
    if all(_NAME.match(p.stem) for p in files):
        frame_of = {p: int(_NAME.match(p.stem).group(1)) for p in files}  # type: ignore[union-attr]
    elif len(files) == n:
        frame_of = {p: i for i, p in enumerate(sorted(files, key=_natural))}
    else:
        raise InputError(
            f"{labels_dir}: {len(files)} label files for {n} frames and names not like "
            "frame_000000.txt: cannot tell which frame each file is for"
        )
    names = _names(folder)
    per_class: dict[int, dict[int, list[tuple[Box, FrameState]]]] = {}
    for p, frame in frame_of.items():
        if not 0 <= frame < n:
            raise InputError(f"{p}: frame {frame} outside 0..{n - 1}")
        for lineno, ln in enumerate(read_text(p).splitlines(), start=1):
            if not ln.strip():
                continue
            where = f"{p}:{lineno}"
            f = ln.split()
            if len(f) not in (5, 6):
                raise InputError(f"{where}: expected 'class cx cy w h', got {len(f)} values (not a box label?)")
            cls = integer(f[0], where, "class")
            cx, cy, w, h = (number(v, where, k) for v, k in zip(f[1:5], ("cx", "cy", "w", "h")))
            if not all(-1e-6 <= v <= 1 + 1e-6 for v in (cx, cy, w, h)):
                raise InputError(f"{where}: coordinates must be normalised to 0..1, got {' '.join(f[1:5])}")
            if w <= 0 or h <= 0:
                raise InputError(f"{where}: zero-size box")
            if names and cls not in names:
                raise InputError(f"{where}: class {cls} is not named in {folder / 'data.yaml'}")
            box = Box.from_center(cx * info.width, cy * info.height, w * info.width, h * info.height)
            per_class.setdefault(cls, {}).setdefault(frame, []).append((box, FrameState.PRESENT))
    if not per_class:
        raise InputError(f"{labels_dir}: no boxes in the label files")
    known = set(frame_of.values())
    tracks = []
    for cls in sorted(per_class):
        for per in split_by_iou(per_class[cls], opts.link_iou):
            labels: list[FrameLabel] = [
                imported(i, *per[i]) if i in per else (imported(i, None, FrameState.ABSENT) if i in known else unknown(i))
                for i in range(n)
            ]
            tracks.append(LabelTrack(len(tracks) + 1, names.get(cls, f"class{cls}"), tuple(labels)))
    return ReadResult(tuple(tracks), None)


def _natural(p: Path) -> list:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]
