"""COCO object-detection JSON, one image per frame, boxes linked into tracks.

``bbox`` is ``[x, y, w, h]`` in 0-based continuous pixels (COCO's own convention, the same
as the library's), with ``area = w * h``, ``iscrowd = 0`` and an empty ``segmentation``.
``categories`` take the label map's ids, else 1.. in sorted label order (stable across
clips). Video fields that COCO
tools ignore and video-COCO tools (TAO, CVAT) read: ``images[].frame_index`` (0-based),
``annotations[].track_id``, and CVAT's ``attributes`` ``{"occluded", "track_id",
"keyframe"}``. ``file_name`` is CVAT's ``frame_000000.jpg``.

Written: present / occluded boxes (``attributes.occluded``); absent and out-of-view frames
have no annotation on their image; a frame no track has anything known on
(``--only-reviewed``) has no image at all. Lost: out-of-view vs absent.
Read: ``frame_index`` (else the ``frame_NNNNNN`` number, else file-name order) gives the
frame; ``track_id`` (top level or in ``attributes``) links boxes; a file without track ids
is read one track per category when no image holds two boxes of one category, else its
boxes are linked into tracks by IoU (``--link-iou``). ``info.url`` is the sequence's name,
never a local path (the file is shared; the path is private and means nothing elsewhere).
With frames the output is a folder: ``annotations/instances_default.json`` and
``images/frame_000000.jpg`` (the layout datumaro and CVAT read).
"""

from __future__ import annotations

import bisect
import datetime as _dt
import json
import math
import json.decoder
import json.scanner
import re
from collections.abc import Mapping, Sequence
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
    class_ids,
    frame_count_of,
    imported,
    kind,
    read_text,
    split_by_iou,
    unknown,
    visible_box,
    write_file,
    write_folder,
)
from drotrack_annotate.formats.cvat import _keyframe
from drotrack_annotate.types import Box, FrameLabel, FrameState, SequenceInfo


def image_name(i: int) -> str:
    return f"frame_{i:06d}.jpg"


#: Where ``--with-frames`` puts the JSON inside the output folder (datumaro's COCO layout).
ANNOTATIONS = "annotations/instances_default.json"


def render_coco(tracks: Sequence[LabelTrack], info: SequenceInfo, label_map: Mapping[str, int] | None = None) -> dict[str, Any]:
    cats = class_ids(tracks, 1, label_map)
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
        "info": {"description": info.name, "url": "", "version": "1.0",
                 "year": _dt.date.today().year, "contributor": "drotrack-annotate",
                 "date_created": _dt.date.today().isoformat()},
        "licenses": [{"id": 0, "name": "", "url": ""}],
        "categories": [{"id": cid, "name": name, "supercategory": ""} for name, cid in cats.items()],
        "images": images,
        "annotations": anns,
    }  # fmt: skip


def coco_text(doc: dict[str, Any]) -> str:
    """One annotation / image per line: diff-able, and a reader's errors point at a line."""
    parts = []
    for key, val in doc.items():
        if isinstance(val, list) and val:
            body = ",\n".join("    " + json.dumps(v, allow_nan=False) for v in val)
            parts.append(f'  "{key}": [\n{body}\n  ]')
        else:
            parts.append(f'  "{key}": {json.dumps(val, allow_nan=False)}')
    return "{\n" + ",\n".join(parts) + "\n}\n"


def write_coco(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
    label_map: Mapping[str, int] | None = None,
) -> list[Path]:
    """Write ``out`` (a ``.json``; with ``frames`` a folder with ``images/`` beside it).
    Floats are written exactly (``decimals`` is unused)."""
    frame_count_of(tracks, info)
    doc = render_coco(tracks, info, label_map)
    text = coco_text(doc)
    if frames is None:
        write_file(out, text, force)
        return [out]
    named = [im["frame_index"] for im in doc["images"]]
    fo = FramesOut(lambda i: "images/" + image_name(i), named, frames)
    entries = write_folder(out, {ANNOTATIONS: text}, force, fo)
    return [out / e for e in entries]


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


def _track_order(tid: Any) -> tuple[int, int, int, str]:
    """Numeric ids in numeric order, other ids by name, linked tracks by (category, k)."""
    if isinstance(tid, tuple):
        return (2, tid[1], tid[2], "")
    if isinstance(tid, int):
        return (0, tid, 0, "")
    return (1, 0, 0, str(tid))


def read_coco(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a COCO JSON of one video's frames (or a folder with ``annotations/*.json``)."""
    if path.is_dir():
        found = sorted((path / "annotations").glob("*.json")) if (path / "annotations").is_dir() else []
        if len(found) != 1:
            raise InputError(f"{path}: expected one annotations/*.json, found {len(found)}")
        path = found[0]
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
    untracked: dict[int, dict[int, list[tuple[Box, FrameState]]]] = {}  # category -> frame -> boxes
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
        frame = frame_of[a["image_id"]]
        state = FrameState.OCCLUDED if attrs.get("occluded") in (True, 1, "true") else FrameState.PRESENT
        entry = (Box(*(float(v) for v in bbox)), state)
        if not has_ids:
            untracked.setdefault(a["category_id"], {}).setdefault(frame, []).append(entry)
            continue
        tid = a.get("track_id", attrs.get("track_id"))
        if tid is None:
            raise InputError(f"{where}: annotation without track_id (the others have one)")
        per = boxes.setdefault(tid, {})
        if frame in per:
            raise InputError(f"{where}: track {tid} has a second box on frame {frame}")
        if track_cat.setdefault(tid, a["category_id"]) != a["category_id"]:
            raise InputError(f"{where}: track {tid} changes category")
        per[frame] = entry
    for cat in sorted(untracked):
        for k, linked in enumerate(split_by_iou(untracked[cat], opts.link_iou)):
            boxes[("cat", cat, k)] = linked
            track_cat[("cat", cat, k)] = cat
    if not boxes:
        raise InputError(f"{path}: no annotations in file")
    with_image = set(frame_of.values())
    tracks = []
    for k, tid in enumerate(sorted(boxes, key=_track_order), start=1):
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
