"""Pascal VOC detection: ``Annotations/<frame>.xml`` + ``ImageSets/Main/default.txt``
(+ ``JPEGImages/<frame>.jpg``).

One XML per frame something is known on (an XML without objects is a negative), named like
CVAT's frames (``frame_000000``) and listed in ``ImageSets/Main/default.txt``, the layout
CVAT and datumaro write and read. ``<bndbox>`` holds ``xmin ymin xmax ymax`` as CVAT and
datumaro write them: 0-based continuous corners, ``xmax = x + w`` (the VOC devkit's own
files are 1-based integer pixels: a devkit reading puts boxes 1 px to the right). Each
``<object>`` has ``<name>``, ``<difficult>0``, ``<truncated>`` (the box crosses the frame's
border) and ``<occluded>`` (datumaro's VOC attribute). ``labelmap.txt`` lists the labels.

Lost: out-of-view vs absent, track ids (on import boxes of one label are linked by IoU).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import escape

from drotrack_annotate.errors import InputError
from drotrack_annotate.formats._common import (
    FrameBytes,
    FramesOut,
    LabelTrack,
    ReadOptions,
    ReadResult,
    check_size,
    fmt_num,
    frame_count_of,
    imported,
    known_frames,
    integer,
    kind,
    number,
    split_by_iou,
    unknown,
    visible_box,
    write_folder,
)
from drotrack_annotate.formats.cvat import _parse_xml, image_name
from drotrack_annotate.types import Box, FrameLabel, FrameState, SequenceInfo

SUBSET = "ImageSets/Main/default.txt"
_NAME = re.compile(r"frame_(\d+)$")


def _stem(i: int) -> str:
    return image_name(i).rsplit(".", 1)[0]


def render_frame(tracks: Sequence[LabelTrack], info: SequenceInfo, i: int, decimals: int) -> str:
    objs = []
    for t in tracks:
        box = visible_box(t.labels[i])
        if box is None:
            continue
        c = [fmt_num(v, decimals) for v in box.as_xyxy()]
        cut = box.x < 0 or box.y < 0 or box.x2 > info.width or box.y2 > info.height
        occ = int(kind(t.labels[i]) is FrameState.OCCLUDED)
        objs.append(
            f"  <object>\n    <name>{escape(t.label)}</name>\n    <pose>Unspecified</pose>\n"
            f"    <truncated>{int(cut)}</truncated>\n    <difficult>0</difficult>\n"
            f"    <occluded>{occ}</occluded>\n    <bndbox>\n      <xmin>{c[0]}</xmin>\n"
            f"      <ymin>{c[1]}</ymin>\n      <xmax>{c[2]}</xmax>\n      <ymax>{c[3]}</ymax>\n"
            "    </bndbox>\n  </object>\n"
        )
    return (
        f"<annotation>\n  <folder>{escape(info.name or 'sequence')}</folder>\n"
        f"  <filename>{image_name(i)}</filename>\n  <source>\n    <database>drotrack-annotate</database>\n"
        f"  </source>\n  <size>\n    <width>{info.width}</width>\n    <height>{info.height}</height>\n"
        f"    <depth>3</depth>\n  </size>\n  <segmented>0</segmented>\n{''.join(objs)}</annotation>\n"
    )


def write_voc(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write the VOC folder ``out`` (``Annotations/``, ``ImageSets/Main/``, ``JPEGImages/``)."""
    n = frame_count_of(tracks, info)
    known = known_frames(tracks, n)
    files = {f"Annotations/{_stem(i)}.xml": render_frame(tracks, info, i, decimals) for i in known}
    files[SUBSET] = "".join(_stem(i) + "\n" for i in known)
    labels = sorted({t.label for t in tracks})
    # datumaro's labelmap.txt: name:color:parts:actions (colour and the rest left empty).
    files["labelmap.txt"] = "# label:color_rgb:parts:actions\n" + "".join(f"{name}:::\n" for name in labels)
    fo = FramesOut(lambda i: "JPEGImages/" + image_name(i), known, frames) if frames else None
    entries = write_folder(out, files, force, fo)
    return [out / e for e in entries]


def read_voc(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a VOC folder's ``Annotations/*.xml`` named ``frame_NNNNNN`` (0-based frames)."""
    ann_dir = path / "Annotations" if (path / "Annotations").is_dir() else path
    files = sorted(ann_dir.glob("*.xml"))
    if not files:
        raise InputError(f"{ann_dir}: no Annotations/*.xml")
    n = info.frame_count if info is not None else None
    per_label: dict[str, dict[int, list[tuple[Box, FrameState]]]] = {}
    seen: set[int] = set()
    for f in files:
        m = _NAME.match(f.stem)
        if not m:
            raise InputError(f"{f}: not named frame_NNNNNN.xml: cannot tell which frame it is")
        frame = int(m.group(1))
        if frame < 0 or (n is not None and frame >= n):
            raise InputError(f"{f}: frame {frame} outside 0..{n - 1 if n else '?'}")
        seen.add(frame)
        root = _parse_xml(f)
        size = root.find("size")
        if size is not None and size.find("width") is not None and size.find("height") is not None:
            w_el, h_el = size.find("width"), size.find("height")
            assert w_el is not None and h_el is not None
            check_size(f, integer(w_el.text, f"{f}:{w_el.line}", "width"), integer(h_el.text, f"{f}:{h_el.line}", "height"), info)
        for obj in (c for c in root.children if c.tag == "object"):
            where = f"{f}:{obj.line}"
            name_el, bb = obj.find("name"), obj.find("bndbox")
            if name_el is None or bb is None or not name_el.text.strip():
                raise InputError(f"{where}: <object> needs a <name> and a <bndbox>")
            vals = []
            for k in ("xmin", "ymin", "xmax", "ymax"):
                el = bb.find(k)
                if el is None:
                    raise InputError(f"{where}: <bndbox> has no <{k}>")
                vals.append(number(el.text, f"{f}:{el.line}", k))
            if vals[2] <= vals[0] or vals[3] <= vals[1]:
                raise InputError(f"{where}: empty or swapped box {vals}")
            occ_el = obj.find("occluded")
            occluded = occ_el is not None and occ_el.text.strip() == "1"
            entry = (Box.from_xyxy(*vals), FrameState.OCCLUDED if occluded else FrameState.PRESENT)
            per_label.setdefault(name_el.text.strip(), {}).setdefault(frame, []).append(entry)
    if not per_label:
        raise InputError(f"{ann_dir}: no objects in the annotations")
    if n is None:
        n = max(seen) + 1
    tracks = []
    for label in sorted(per_label):
        for per in split_by_iou(per_label[label], opts.link_iou):
            labels: list[FrameLabel] = [
                imported(i, *per[i]) if i in per else (imported(i, None, FrameState.ABSENT) if i in seen else unknown(i))
                for i in range(n)
            ]
            tracks.append(LabelTrack(len(tracks) + 1, label, tuple(labels)))
    return ReadResult(tuple(tracks), None)
