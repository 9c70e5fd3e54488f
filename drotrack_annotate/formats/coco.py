"""COCO object-detection JSON, one image per frame, boxes linked into tracks.

``bbox`` is ``[x, y, w, h]`` in 0-based continuous pixels (COCO's own convention, the same
as the library's), with ``area = w * h``, ``iscrowd = 0`` and an empty ``segmentation``.
``categories`` are numbered from 1 in order of first appearance. Video fields that COCO
tools ignore and video-COCO tools (TAO, CVAT) read: ``images[].frame_index`` (0-based),
``annotations[].track_id``, and CVAT's ``attributes`` ``{"occluded", "track_id",
"keyframe"}``. ``file_name`` is CVAT's ``frame_000000.jpg``.

Written: present / occluded boxes (``attributes.occluded``); absent and out-of-view frames
have no annotation on their image; a frame no track has anything known on
(``--only-reviewed``) has no image at all. Lost: out-of-view vs absent.
Read: ``frame_index`` (else the ``frame_NNNNNN`` number, else file-name order) gives the
frame; ``track_id`` (top level or in ``attributes``) links boxes; a file without track ids
is read one track per category when no image holds two boxes of one category.
"""

from __future__ import annotations

import bisect
import datetime as _dt
import json
import math
import json.decoder
import json.scanner
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    LabelTrack,
    ReadResult,
    check_size,
    class_ids,
    frame_count_of,
    imported,
    kind,
    read_text,
    unknown,
    visible_box,
    write_file,
)
from drotrack_annotate.formats.cvat import _keyframe
from drotrack_annotate.types import Box, FrameLabel, FrameState, SequenceInfo


def image_name(i: int) -> str:
    return f"frame_{i:06d}.jpg"


def render_coco(tracks: Sequence[LabelTrack], info: SequenceInfo) -> dict[str, Any]:
    cats = class_ids(tracks, first=1)
    images, anns = [], []
    for i in range(info.frame_count):
        labs = [(t, t.labels[i]) for t in tracks]
        if all(kind(lab) is None for _, lab in labs):
            continue  # nothing known on this frame: not a negative image either
        images.append(
            {"id": i + 1, "file_name": image_name(i), "width": info.width, "height": info.height,
             "frame_index": i, "license": 0, "flickr_url": "", "coco_url": "", "date_captured": 0}
        )  # fmt: skip
        for t, lab in labs:
            box = visible_box(lab)
            if box is None:
                continue
            occluded = kind(lab) is FrameState.OCCLUDED
            anns.append(
                {"id": len(anns) + 1, "image_id": i + 1, "category_id": cats[t.label],
                 "bbox": list(box.as_tuple()), "area": box.area, "iscrowd": 0, "segmentation": [],
                 "track_id": t.track_id,
                 "attributes": {"occluded": occluded, "track_id": t.track_id, "keyframe": _keyframe(lab)}}
            )  # fmt: skip
    return {
        "info": {"description": info.name, "url": info.source, "version": "1.0",
                 "year": _dt.date.today().year, "contributor": "drotrack-annotate",
                 "date_created": _dt.date.today().isoformat()},
        "licenses": [{"id": 0, "name": "", "url": ""}],
        "categories": [{"id": cid, "name": name, "supercategory": ""} for name, cid in cats.items()],
        "images": images,
        "annotations": anns,
    }  # fmt: skip


def write_coco(
    tracks: Sequence[LabelTrack], info: SequenceInfo, out: Path, *, force: bool = False, decimals: int = 4
) -> list[Path]:
    """Write ``out`` (a ``.json``). Floats are written exactly (``decimals`` is unused)."""
    frame_count_of(tracks, info)
    # One annotation / image per line: diff-able, and a reader's errors point at a line.
    doc = render_coco(tracks, info)
    parts = []
    for key, val in doc.items():
        if isinstance(val, list) and val:
            body = ",\n".join("    " + json.dumps(v) for v in val)
            parts.append(f'  "{key}": [\n{body}\n  ]')
        else:
            parts.append(f'  "{key}": {json.dumps(val)}')
    write_file(out, "{\n" + ",\n".join(parts) + "\n}\n", force)
    return [out]


# -- reading with line numbers -------------------------------------------------------------
class _Obj(dict):  # type: ignore[type-arg]
    """A JSON object that knows the line it starts on."""

    line: int = 0


def _load_json(path: Path) -> Any:
    """``json.loads`` whose objects carry their line number (for ``path:line:`` errors)."""
    text = read_text(path)
    newlines = [m.start() for m in re.finditer("\n", text)]
    decoder = json.JSONDecoder()

    def parse_object(s_and_end, strict, scan_once, object_hook, object_pairs_hook, memo=None):  # type: ignore[no-untyped-def]
        start = s_and_end[1]
        pairs, end = json.decoder.JSONObject(s_and_end, strict, scan_once, None, list, memo)
        obj = _Obj(pairs)
        obj.line = bisect.bisect_left(newlines, start - 1) + 1
        return obj, end

    decoder.parse_object = parse_object  # type: ignore[assignment]
    decoder.scan_once = json.scanner.py_make_scanner(decoder)  # the pure-Python scanner calls it
    try:
        return decoder.decode(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None


def _where(path: Path, obj: Any) -> str:
    return f"{path}:{getattr(obj, 'line', '?')}"


def _list(doc: dict, key: str, path: Path) -> list:
    v = doc.get(key)
    if not isinstance(v, list):
        raise InputError(f"{_where(path, doc)}: no {key!r} list (is this a COCO file?)")
    return v


def _natural(name: str) -> list:
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", name)]


def _frame_of_images(images: list, path: Path, n: int | None) -> dict[int, int]:
    """image id -> frame index (``n``: the sequence's frame count, when known)."""
    for im in images:
        if not isinstance(im, dict) or not isinstance(im.get("id"), int):
            raise InputError(f"{_where(path, im)}: image without an integer id")
    if all(isinstance(im.get("frame_index"), int) for im in images):
        return {im["id"]: im["frame_index"] for im in images}
    nums = [re.search(r"frame_(\d+)", str(im.get("file_name", ""))) for im in images]
    if all(nums):
        return {im["id"]: int(m.group(1)) for im, m in zip(images, nums)}  # type: ignore[union-attr]
    # Nothing names the frame: the images are the frames in file-name order, natural
    # (img2 before img10), and only when there is one image per frame -- else which
    # frames they are is a guess that would shift every box.
    if n is not None and len(images) != n:
        raise InputError(
            f"{path}: {len(images)} images for {n} frames, and neither frame_index nor file names "
            "like frame_000000.jpg say which frame each is"
        )
    order = sorted(images, key=lambda im: (_natural(str(im.get("file_name", ""))), im["id"]))
    return {im["id"]: i for i, im in enumerate(order)}


def read_coco(path: Path, info: SequenceInfo | None = None) -> ReadResult:
    """Read a COCO JSON of one video's frames."""
    doc = _load_json(path)
    if not isinstance(doc, dict):
        raise InputError(f"{path}:1: expected a JSON object")
    images = _list(doc, "images", path)
    anns = _list(doc, "annotations", path)
    cats = {}
    for c in _list(doc, "categories", path):
        if not isinstance(c, dict) or "id" not in c or "name" not in c:
            raise InputError(f"{_where(path, c)}: category needs an id and a name")
        cats[c["id"]] = str(c["name"])
    frame_of = _frame_of_images(images, path, info.frame_count if info is not None else None)
    n = info.frame_count if info is not None else (max(frame_of.values()) + 1 if frame_of else 0)
    for im in images:
        f = frame_of[im["id"]]
        if not 0 <= f < n:
            raise InputError(f"{_where(path, im)}: frame {f} outside 0..{n - 1}")
        if isinstance(im.get("width"), int) and isinstance(im.get("height"), int):
            check_size(Path(_where(path, im)), im["width"], im["height"], info)
    boxes: dict[Any, dict[int, tuple[Box, FrameState]]] = {}
    track_cat: dict[Any, int] = {}
    has_ids = any("track_id" in a or "track_id" in (a.get("attributes") or {}) for a in anns if isinstance(a, dict))
    for a in anns:
        where = _where(path, a)
        if not isinstance(a, dict):
            raise InputError(f"{where}: annotation is not an object")
        if a.get("iscrowd") in (1, True):
            continue  # a crowd region is not one object to track
        if a.get("image_id") not in frame_of:
            raise InputError(f"{where}: image_id {a.get('image_id')!r} is not in 'images'")
        if a.get("category_id") not in cats:
            raise InputError(f"{where}: category_id {a.get('category_id')!r} is not in 'categories'")
        bbox = a.get("bbox")
        if not (isinstance(bbox, list) and len(bbox) == 4
                and all(isinstance(v, (int, float)) and math.isfinite(v) for v in bbox)):
            raise InputError(f"{where}: bbox must be [x, y, w, h] numbers, got {bbox!r}")
        if bbox[2] <= 0 or bbox[3] <= 0:
            raise InputError(f"{where}: bbox has zero or negative size {bbox[2]}x{bbox[3]}")
        attrs = a.get("attributes") or {}
        tid = a.get("track_id", attrs.get("track_id")) if has_ids else ("cat", a["category_id"])
        if tid is None:
            raise InputError(f"{where}: annotation without track_id (the others have one)")
        frame = frame_of[a["image_id"]]
        per = boxes.setdefault(tid, {})
        if frame in per:
            what = f"track {tid}" if has_ids else f"category {cats[a['category_id']]!r} without track ids"
            raise InputError(f"{where}: {what} has a second box on frame {frame}")
        if track_cat.setdefault(tid, a["category_id"]) != a["category_id"]:
            raise InputError(f"{where}: track {tid} changes category")
        state = FrameState.OCCLUDED if attrs.get("occluded") in (True, 1, "true") else FrameState.PRESENT
        per[frame] = (Box(*(float(v) for v in bbox)), state)
    if not boxes:
        raise InputError(f"{path}: no annotations in file")
    with_image = set(frame_of.values())
    tracks = []
    for k, tid in enumerate(sorted(boxes, key=str), start=1):
        per = boxes[tid]
        labels: list[FrameLabel] = []
        for i in range(n):
            if i in per:
                labels.append(imported(i, *per[i]))
            else:  # an image without this track's box is a negative; no image: unknown
                labels.append(imported(i, None, FrameState.ABSENT) if i in with_image else unknown(i))
        track_id = tid if isinstance(tid, int) else k
        tracks.append(LabelTrack(track_id, cats[track_cat[tid]], tuple(labels)))
    return ReadResult(tuple(tracks), None)
