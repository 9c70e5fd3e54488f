"""Datumaro's own format: ``annotations/default.json`` (+ ``images/default/<id>.jpg``).

What ``datumaro`` 1.x writes and reads (``dm_format_version`` "1.0"): ``categories.label``
lists the label names (an annotation's ``label_id`` is an index into it), and ``items`` one
entry per frame something is known on: ``id`` (CVAT's ``frame_000000``), ``attr.frame``
(0-based), ``image.path`` and ``image.size`` (``[height, width]``), and ``bbox``
annotations ``[x, y, w, h]`` in 0-based continuous pixels with the attributes datumaro's
CVAT plugin uses: ``occluded``, ``track_id``, ``keyframe``. Labels are in sorted name order.

Written: present / occluded boxes; an item without a track's box is a negative (absent)
for it; a frame nothing is known on has no item. Read: ``attr.frame`` (else the number in
``frame_NNNNNN``) gives the frame; ``track_id`` links boxes (without it boxes of one label
are linked by IoU); ``outside`` boxes (datumaro's reading of CVAT tracks) are absent and
``keyframe: false`` boxes are CVAT's interpolation (imported as proposals). Every
``annotations/*.json`` subset is read. Lost: out-of-view vs absent.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    check_size,
    frame_count_of,
    imported,
    kind,
    read_text,
    split_by_iou,
    unknown,
    visible_box,
    write_folder,
)
from drotrack_annotate.formats.cvat import _keyframe, image_name
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

ANNOTATIONS = "annotations/default.json"
FORMAT_VERSION = "1.0"
_IMAGE_MEDIA = 2  # datumaro's MediaElement type id of Image


def item_id(i: int) -> str:
    return image_name(i).rsplit(".", 1)[0]


def render_datumaro(tracks: Sequence[LabelTrack], info: SequenceInfo) -> dict[str, Any]:
    labels = sorted({t.label for t in tracks})
    index = {name: k for k, name in enumerate(labels)}
    items = []
    ann_id = 0
    for i in range(info.frame_count):
        labs = [(t, t.labels[i]) for t in tracks]
        if all(kind(lab) is None for _, lab in labs):
            continue
        anns = []
        for t, lab in labs:
            box = visible_box(lab)
            if box is None:
                continue
            ann_id += 1
            anns.append(
                {"id": ann_id, "type": "bbox",
                 "attributes": {"occluded": kind(lab) is FrameState.OCCLUDED, "track_id": t.track_id,
                                "keyframe": _keyframe(lab)},
                 "group": 0, "label_id": index[t.label], "z_order": 0, "bbox": list(box.as_tuple())}
            )  # fmt: skip
        items.append({"id": item_id(i), "annotations": anns, "attr": {"frame": i},
                      "image": {"path": image_name(i), "size": [info.height, info.width]}})  # fmt: skip
    return {
        "dm_format_version": FORMAT_VERSION,
        "media_type": _IMAGE_MEDIA,
        "infos": {"name": info.name},
        "categories": {"label": {"labels": [{"name": n, "parent": "", "attributes": []} for n in labels],
                                 "label_groups": [], "attributes": ["occluded", "track_id", "keyframe"]}},
        "items": items,
    }  # fmt: skip


def write_datumaro(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write the dataset folder ``out``; floats exactly (``decimals`` is unused)."""
    frame_count_of(tracks, info)
    doc = render_datumaro(tracks, info)
    text = json.dumps(doc, allow_nan=False, indent=1) + "\n"
    fo = None
    if frames is not None:
        fo = FramesOut(lambda i: "images/default/" + image_name(i), [it["attr"]["frame"] for it in doc["items"]], frames)
    entries = write_folder(out, {ANNOTATIONS: text}, force, fo)
    return [out / e for e in entries]


def is_datumaro(path: Path) -> bool:
    """A datumaro JSON (or a folder with one): it names its ``dm_format_version``."""
    files = sorted((path / "annotations").glob("*.json")) if path.is_dir() else [path]
    for p in files[:1]:
        try:
            with open(p, encoding="utf-8", errors="replace") as fh:
                return '"dm_format_version"' in fh.read(4096)
        except OSError:
            return False
    return False


def _load(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise InputError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("items"), list):
        raise InputError(f"{path}: no 'items' list (is this a datumaro file?)")
    return doc


def _frame(item: dict[str, Any], where: str) -> int:
    attr = item.get("attr") or {}
    if isinstance(attr.get("frame"), int):
        return int(attr["frame"])
    m = re.search(r"(\d+)$", str(item.get("id", "")))
    if m:
        return int(m.group(1))
    raise InputError(f"{where}: item {item.get('id')!r} has no attr.frame and no frame number in its id")


def read_datumaro(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a datumaro dataset folder (every ``annotations/*.json``) or one of its JSON files."""
    files = sorted((path / "annotations").glob("*.json")) if path.is_dir() else [path]
    if not files:
        raise InputError(f"{path}: no annotations/*.json")
    n = info.frame_count if info is not None else None
    by_id: dict[Any, dict[int, tuple[Box | None, FrameState, bool]]] = {}
    id_label: dict[Any, str] = {}
    untracked: dict[str, dict[int, list[tuple[Box, FrameState]]]] = {}
    seen: set[int] = set()
    for f in files:
        doc = _load(f)
        names = [str(lab.get("name")) for lab in ((doc.get("categories") or {}).get("label") or {}).get("labels", [])]
        for k, item in enumerate(doc["items"]):
            where = f"{f}: item {k}"
            if not isinstance(item, dict):
                raise InputError(f"{where}: not an object")
            frame = _frame(item, where)
            if frame < 0 or (n is not None and frame >= n):
                raise InputError(f"{where}: frame {frame} outside 0..{n - 1 if n else '?'}")
            seen.add(frame)
            size = (item.get("image") or {}).get("size")
            if isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) for v in size):
                check_size(Path(where), size[1], size[0], info)
            for a in item.get("annotations") or []:
                if not isinstance(a, dict) or a.get("type") != "bbox":
                    continue  # polygons, masks, labels: no box to import
                bbox = a.get("bbox")
                if not (isinstance(bbox, list) and len(bbox) == 4
                        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in bbox)):
                    raise InputError(f"{where}: bbox must be [x, y, w, h] numbers, got {bbox!r}")
                lid = a.get("label_id")
                if not isinstance(lid, int) or not 0 <= lid < len(names):
                    raise InputError(f"{where}: label_id {lid!r} is not one of the {len(names)} labels")
                attrs = a.get("attributes") or {}
                if attrs.get("outside") is True:
                    entry: tuple[Box | None, FrameState, bool] = (None, FrameState.ABSENT, True)
                elif bbox[2] <= 0 or bbox[3] <= 0:
                    raise InputError(f"{where}: bbox has zero or negative size {bbox[2]}x{bbox[3]}")
                else:
                    occ = FrameState.OCCLUDED if attrs.get("occluded") is True else FrameState.PRESENT
                    entry = (Box(*(float(v) for v in bbox)), occ, attrs.get("keyframe") is not False)
                tid = attrs.get("track_id")
                if tid is None:
                    if entry[0] is not None:
                        untracked.setdefault(names[lid], {}).setdefault(frame, []).append((entry[0], entry[1]))
                    continue
                if id_label.setdefault(tid, names[lid]) != names[lid]:
                    raise InputError(f"{where}: track_id {tid} changes label")
                if frame in by_id.setdefault(tid, {}):
                    raise InputError(f"{where}: track_id {tid} has a second box on frame {frame}")
                by_id[tid][frame] = entry
    if not by_id and not untracked:
        raise InputError(f"{path}: no boxes in file")
    if n is None:
        n = max(seen) + 1
    found: list[tuple[int | None, str, dict[int, tuple[Box | None, FrameState, bool]]]] = [
        (tid if isinstance(tid, int) else None, id_label[tid], per) for tid, per in by_id.items()
    ]
    for label in sorted(untracked):
        for per in split_by_iou(untracked[label], opts.link_iou):
            found.append((None, label, {f: (b, s, True) for f, (b, s) in per.items()}))
    tracks = []
    used = {tid for tid, _, _ in found if tid is not None}
    next_id = max(used, default=0) + 1
    for tid, label, per in found:
        if tid is None:
            tid, next_id = next_id, next_id + 1
        labels: list[FrameLabel] = []
        for i in range(n):
            if i in per:
                box, state, key = per[i]
                lab = imported(i, box, state)
                labels.append(lab if key else FrameLabel(i, lab.box, lab.state, BoxSource.INTERPOLATED))
            else:
                labels.append(imported(i, None, FrameState.ABSENT) if i in seen else unknown(i))
        tracks.append(LabelTrack(tid, label, tuple(labels)))
    return ReadResult(tuple(sorted(tracks, key=lambda t: t.track_id)), None)
