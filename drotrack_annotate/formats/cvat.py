"""CVAT XML: "CVAT for video 1.1" (one ``<track>`` of ``<box>`` per object) and "CVAT for
images 1.1" (one ``<image>`` per frame with its ``<box>`` shapes, what image tasks and
datumaro write).

Coordinates are 0-based continuous pixels as corners (``xtl ytl xbr ybr``), frames 0-based.
CVAT's track semantics, which both the writer and the reader follow:

- a box with ``keyframe="1"`` is fixed; between keyframes CVAT interpolates. CVAT's importer
  keeps ONLY keyframes (``formats/cvat.py: if shape["keyframe"]``) and re-interpolates the
  rest. Reviewed, corrected and imported frames are written as keyframes, so CVAT never
  re-interpolates them; tracker proposals are written on every frame with ``keyframe="0"``
  (what CVAT replaces by its interpolation). The first box of a track and the first after
  a gap are keyframes too (CVAT needs one to start a segment). ``outside``, ``occluded``
  and ``keyframe`` are always written: CVAT's importer requires all three.
- ``outside="1"`` (a keyframe, at the last box's place) ends a visible stretch; the track
  stays outside until its next box. Frames before a track's first box are not in the track.
- ``occluded="1"`` marks a partly hidden object.

Written: present / occluded boxes on every frame; absent and out-of-view as one
``outside="1"`` box at the start of the stretch; unreviewed frames (``--only-reviewed``) are
left out, and CVAT interpolates across them. Read: only ``keyframe="1"`` boxes (and
``outside`` keyframes, as absent) are what an annotator fixed; ``keyframe="0"`` boxes, the
gaps between keyframes and the last box held to the end of the task are what CVAT derived
(source ``interpolated``: ``import`` stores them as proposals, or skips them).
Lost: out-of-view vs absent (both ``outside``).

CVAT for images: ``<image id="FRAME" name="frame_000000.jpg" width= height=>`` for every
frame something is known on (an image without boxes is a negative), boxes with ``label``
and ``occluded``. It has no track ids: on import boxes of one label are linked by IoU.
With frames either variant is a folder: ``annotations.xml`` and ``images/frame_000000.jpg``
(datumaro's CVAT layout; it pairs each ``<image name>`` with its file and takes the size).
"""

from __future__ import annotations

import datetime as _dt
import xml.parsers.expat
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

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
    read_text,
    split_by_iou,
    unknown,
    visible_box,
    write_file,
    write_folder,
)
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo

#: Distinct label colours in CVAT's UI (any ``#rrggbb`` works).
_COLORS = ("#fa3253", "#33ddff", "#ffcc33", "#3df53d", "#b83df5", "#ff6a4d", "#24b353", "#8c78f0")


def _keyframe(lab: FrameLabel) -> bool:
    return lab.source.is_reviewed or lab.source is BoxSource.IMPORTED


def _box_xml(frame: int, box: Box, outside: bool, occluded: bool, keyframe: bool, decimals: int) -> str:
    c = [fmt_num(v, decimals) for v in box.as_xyxy()]
    return (
        f'    <box frame="{frame}" keyframe="{int(keyframe)}" outside="{int(outside)}" '
        f'occluded="{int(occluded)}" xtl="{c[0]}" ytl="{c[1]}" xbr="{c[2]}" ybr="{c[3]}" '
        'z_order="0">\n    </box>\n'
    )


def render_track(t: LabelTrack, decimals: int) -> str:
    """One ``<track>``: a box per visible frame, one ``outside`` box where it disappears."""
    out = [f"  <track id={quoteattr(str(t.track_id))} label={quoteattr(t.label)} source=\"manual\">\n"]
    last: Box | None = None  # the last box written while the object is visible, else None
    prev_frame = -2  # frame of the last box written
    for lab in t.labels:
        k = kind(lab)
        box = visible_box(lab)
        if box is not None:
            starts = last is None or prev_frame != lab.frame - 1  # after outside or a gap
            keyframe = starts or _keyframe(lab)
            out.append(_box_xml(lab.frame, box, False, k is FrameState.OCCLUDED, keyframe, decimals))
            last, prev_frame = box, lab.frame
        elif k in (FrameState.ABSENT, FrameState.OUT_OF_VIEW) and last is not None:
            out.append(_box_xml(lab.frame, last, True, False, True, decimals))
            last, prev_frame = None, lab.frame
        # unknown frames are left out: CVAT interpolates across them
    out.append("  </track>\n")
    return "".join(out)


def image_name(i: int) -> str:
    """CVAT's own frame names (``frame_000000``), as JPEG files."""
    return f"frame_{i:06d}.jpg"


def render_images(tracks: Sequence[LabelTrack], info: SequenceInfo, decimals: int) -> str:
    """CVAT for images 1.1: an ``<image>`` per frame something is known on."""
    out = [_head(tracks, info, "annotation")]
    for i in known_frames(tracks, info.frame_count):
        out.append(f'  <image id="{i}" name="{image_name(i)}" width="{info.width}" height="{info.height}">\n')
        for t in tracks:
            box = visible_box(t.labels[i])
            if box is None:
                continue
            c = [fmt_num(v, decimals) for v in box.as_xyxy()]
            occ = int(kind(t.labels[i]) is FrameState.OCCLUDED)
            out.append(f'    <box label={quoteattr(t.label)} source="manual" occluded="{occ}" xtl="{c[0]}" '
                       f'ytl="{c[1]}" xbr="{c[2]}" ybr="{c[3]}" z_order="0">\n    </box>\n')  # fmt: skip
        out.append("  </image>\n")
    return "".join(out) + "</annotations>\n"


def render_cvat(tracks: Sequence[LabelTrack], info: SequenceInfo, decimals: int) -> str:
    return _head(tracks, info, "interpolation") + "".join(render_track(t, decimals) for t in tracks) + "</annotations>\n"


def _head(tracks: Sequence[LabelTrack], info: SequenceInfo, mode: str) -> str:
    labels = list(dict.fromkeys(t.label for t in tracks))
    label_xml = "".join(
        "        <label>\n"
        f"          <name>{_esc(name)}</name>\n"
        f"          <color>{_COLORS[i % len(_COLORS)]}</color>\n"
        "          <type>rectangle</type>\n"
        "          <attributes>\n          </attributes>\n"
        "        </label>\n"
        for i, name in enumerate(labels)
    )
    now = _dt.datetime.now(_dt.UTC).isoformat()
    head = (
        '<?xml version="1.0" encoding="utf-8"?>\n<annotations>\n  <version>1.1</version>\n'
        "  <meta>\n    <task>\n"
        f"      <name>{_esc(info.name or 'sequence')}</name>\n"
        f"      <size>{info.frame_count}</size>\n"
        f"      <mode>{mode}</mode>\n      <overlap>0</overlap>\n"
        "      <start_frame>0</start_frame>\n"
        f"      <stop_frame>{info.frame_count - 1}</stop_frame>\n"
        "      <frame_filter></frame_filter>\n"
        f"      <labels>\n{label_xml}      </labels>\n"
        f"      <original_size>\n        <width>{info.width}</width>\n"
        f"        <height>{info.height}</height>\n      </original_size>\n"
        "    </task>\n"
        f"    <dumped>{now}</dumped>\n  </meta>\n"
    )
    return head


def _esc(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _write(text: str, tracks: Sequence[LabelTrack], info: SequenceInfo, out: Path, force: bool,
           frames: FrameBytes | None) -> list[Path]:
    if frames is None:
        write_file(out, text, force)
        return [out]
    fo = FramesOut(lambda i: "images/" + image_name(i), known_frames(tracks, info.frame_count), frames)
    entries = write_folder(out, {"annotations.xml": text}, force, fo)
    return [out / e for e in entries]


def write_cvat(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write ``out`` (an ``annotations.xml``; with ``frames`` a folder) with every track."""
    frame_count_of(tracks, info)
    return _write(render_cvat(tracks, info, decimals), tracks, info, out, force, frames)


def write_cvat_images(
    tracks: Sequence[LabelTrack],
    info: SequenceInfo,
    out: Path,
    *,
    force: bool = False,
    decimals: int = 4,
    frames: FrameBytes | None = None,
) -> list[Path]:
    """Write CVAT for images 1.1 (``annotations.xml``; with ``frames`` a folder)."""
    frame_count_of(tracks, info)
    return _write(render_images(tracks, info, decimals), tracks, info, out, force, frames)


# -- reading -------------------------------------------------------------------------------
@dataclass
class _El:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list[_El] = field(default_factory=list)
    text: str = ""

    def find(self, *path: str) -> _El | None:
        el: _El | None = self
        for tag in path:
            el = next((c for c in el.children if c.tag == tag), None) if el else None
        return el


def _parse_xml(path: Path) -> _El:
    """A small element tree that remembers each element's line (for ``path:line:`` errors)."""
    text = read_text(path)
    parser = xml.parsers.expat.ParserCreate()
    root = _El("", {}, 0)
    stack = [root]

    def start(tag: str, attrs: dict[str, str]) -> None:
        el = _El(tag, attrs, parser.CurrentLineNumber)
        stack[-1].children.append(el)
        stack.append(el)

    def end(tag: str) -> None:
        stack.pop()

    def chars(data: str) -> None:
        stack[-1].text += data

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as e:
        raise InputError(f"{path}:{e.lineno}: not well-formed XML ({xml.parsers.expat.errors.messages[e.code]})") from None
    if not root.children:
        raise InputError(f"{path}: empty XML file")
    return root.children[0]


@dataclass(frozen=True)
class _Shape:
    frame: int
    box: Box
    outside: bool
    occluded: bool
    keyframe: bool


def _shape(el: _El, where: str, n: int | None) -> _Shape:
    def attr(name: str) -> str:
        if name not in el.attrs:
            raise InputError(f"{where}: <box> has no {name} attribute")
        return el.attrs[name]

    frame = integer(attr("frame"), where, "frame")
    if frame < 0 or (n is not None and frame >= n):
        raise InputError(f"{where}: frame {frame} outside 0..{n - 1 if n else '?'} (CVAT frames are 0-based)")
    xtl, ytl, xbr, ybr = (number(attr(k), where, k) for k in ("xtl", "ytl", "xbr", "ybr"))
    if xbr < xtl or ybr < ytl:
        raise InputError(f"{where}: box corners are swapped (xbr < xtl or ybr < ytl)")
    if abs(number(el.attrs.get("rotation", "0"), where, "rotation")) > 1e-9:
        raise InputError(f"{where}: rotated box (rotation={el.attrs['rotation']}) cannot be imported")
    flags = {}
    for k in ("outside", "occluded", "keyframe"):
        v = el.attrs.get(k, "1" if k == "keyframe" else "0")
        if v not in ("0", "1"):
            raise InputError(f"{where}: {k}={v!r}, expected 0 or 1")
        flags[k] = v == "1"
    return _Shape(frame, Box(xtl, ytl, xbr - xtl, ybr - ytl), **flags)


def _lerp(a: Box, b: Box, t: float) -> Box:
    return Box(*(p + (q - p) * t for p, q in zip(a.as_tuple(), b.as_tuple())))


def _track_labels(shapes: list[_Shape], n: int) -> list[FrameLabel]:
    """Every frame's label as CVAT shows the track: keyframes, interpolation, outside."""
    by_frame = {s.frame: s for s in shapes}
    out: list[FrameLabel] = []
    ordered = sorted(by_frame)
    nxt = 0  # index into ordered of the next shape at or after the frame
    prev: _Shape | None = None
    for i in range(n):
        if nxt < len(ordered) and ordered[nxt] == i:
            prev = by_frame[i]
            nxt += 1
            state = FrameState.ABSENT if prev.outside else (
                FrameState.OCCLUDED if prev.occluded else FrameState.PRESENT)
            lab = imported(i, prev.box, state)
            if not prev.keyframe:
                lab = FrameLabel(lab.frame, lab.box, lab.state, BoxSource.INTERPOLATED)
            out.append(lab)
            continue
        if prev is None or prev.outside:
            out.append(imported(i, None, FrameState.ABSENT))
            continue
        after = by_frame[ordered[nxt]] if nxt < len(ordered) else None
        box = prev.box
        if after is not None and not after.outside:
            box = _lerp(prev.box, after.box, (i - prev.frame) / (after.frame - prev.frame))
        state = FrameState.OCCLUDED if prev.occluded else FrameState.PRESENT
        out.append(FrameLabel(i, box, state, BoxSource.INTERPOLATED))
    return out


def read_cvat(path: Path, info: SequenceInfo | None = None, opts: ReadOptions = ReadOptions()) -> ReadResult:
    """Read a CVAT for video or for images 1.1 ``annotations.xml`` (every box)."""
    if path.is_dir():
        path = path / "annotations.xml"
    root = _parse_xml(path)
    if root.tag != "annotations":
        raise InputError(f"{path}:{root.line}: root element is <{root.tag}>, expected <annotations>")
    task = root.find("meta", "task") or root.find("meta", "job")
    seq = None
    n = info.frame_count if info is not None else None
    if task is not None:
        size, osz = task.find("size"), task.find("original_size")
        if size is not None:
            sz = integer(size.text, f"{path}:{size.line}", "size")
            if n is not None and sz != n:
                raise InputError(f"{path}:{size.line}: task size {sz} but the sequence has {n} frames")
            n = sz
        if osz is not None and osz.find("width") and osz.find("height"):
            w_el, h_el = osz.find("width"), osz.find("height")
            assert w_el is not None and h_el is not None
            w = integer(w_el.text, f"{path}:{w_el.line}", "width")
            h = integer(h_el.text, f"{path}:{h_el.line}", "height")
            check_size(Path(f"{path}:{osz.line}"), w, h, info)
            seq = SequenceInfo(w, h, 0.0, n or 0, str(path), (task.find("name") or _El("", {}, 0)).text.strip())
    if any(c.tag == "image" for c in root.children):
        if any(c.tag == "track" for c in root.children):
            raise InputError(f"{path}: holds both <image> and <track> elements")
        return ReadResult(_read_images(root, path, info, n, opts), seq)
    tracks_el = [c for c in root.children if c.tag == "track"]
    raw: list[tuple[int, str, list[_Shape]]] = []
    for tr in tracks_el:
        boxes = [c for c in tr.children if c.tag == "box"]
        if not boxes:
            continue  # polygon / point tracks have no box to import
        where = f"{path}:{tr.line}"
        tid = integer(tr.attrs.get("id", str(len(raw))), where, "track id")
        label = tr.attrs.get("label", "")
        if not label:
            raise InputError(f"{where}: <track> has no label attribute")
        shapes: list[_Shape] = []
        seen: dict[int, int] = {}
        for b in boxes:
            s = _shape(b, f"{path}:{b.line}", n)
            if s.frame in seen:
                raise InputError(f"{path}:{b.line}: track {tid} has a second box on frame {s.frame} (line {seen[s.frame]})")
            seen[s.frame] = b.line
            shapes.append(s)
        raw.append((tid, label, shapes))
    if not raw:
        raise InputError(f"{path}: no box tracks in file")
    if n is None:
        n = max(s.frame for _, _, shapes in raw for s in shapes) + 1
    tracks = tuple(LabelTrack(tid, label, tuple(_track_labels(shapes, n))) for tid, label, shapes in raw)
    return ReadResult(tracks, seq)


def _read_images(root: _El, path: Path, info: SequenceInfo | None, n: int | None, opts: ReadOptions) -> tuple[LabelTrack, ...]:
    """CVAT for images: boxes per ``<image id=FRAME>``, linked into tracks per label."""
    per_label: dict[str, dict[int, list[tuple[Box, FrameState]]]] = {}
    by_id: dict[str, dict[int, tuple[Box, FrameState]]] = {}  # a "track_id" attribute, when given
    id_label: dict[str, str] = {}
    seen: set[int] = set()
    for im in (c for c in root.children if c.tag == "image"):
        where = f"{path}:{im.line}"
        if "id" not in im.attrs:
            raise InputError(f"{where}: <image> has no id attribute")
        frame = integer(im.attrs["id"], where, "image id")
        if frame < 0 or (n is not None and frame >= n):
            raise InputError(f"{where}: image id {frame} outside 0..{n - 1 if n else '?'} (the frame number)")
        if frame in seen:
            raise InputError(f"{where}: a second <image> for frame {frame}")
        seen.add(frame)
        if "width" in im.attrs and "height" in im.attrs:
            w = integer(im.attrs["width"], where, "width")
            h = integer(im.attrs["height"], where, "height")
            check_size(Path(where), w, h, info)
        for b in (c for c in im.children if c.tag == "box"):
            bw = f"{path}:{b.line}"
            label = b.attrs.get("label", "")
            if not label:
                raise InputError(f"{bw}: <box> has no label attribute")
            s = _shape(_El("box", {**b.attrs, "frame": str(frame)}, b.line), bw, n)
            entry = (s.box, FrameState.OCCLUDED if s.occluded else FrameState.PRESENT)
            tid = next((a.text.strip() for a in b.children if a.tag == "attribute" and a.attrs.get("name") == "track_id"), None)
            if tid:
                if id_label.setdefault(tid, label) != label:
                    raise InputError(f"{bw}: track_id {tid} changes label")
                if frame in by_id.setdefault(tid, {}):
                    raise InputError(f"{bw}: track_id {tid} has a second box on frame {frame}")
                by_id[tid][frame] = entry
            else:
                per_label.setdefault(label, {}).setdefault(frame, []).append(entry)
    if not per_label and not by_id:
        raise InputError(f"{path}: no boxes in file")
    if n is None:
        n = max(seen) + 1
    found: list[tuple[str, dict[int, tuple[Box, FrameState]]]] = [(id_label[k], v) for k, v in by_id.items()]
    for label in sorted(per_label):
        found += [(label, t) for t in split_by_iou(per_label[label], opts.link_iou)]
    tracks = []
    for k, (label, per) in enumerate(found, start=1):
        labels = [imported(i, *per[i]) if i in per else (imported(i, None, FrameState.ABSENT) if i in seen else unknown(i))
                  for i in range(n)]  # fmt: skip
        tracks.append(LabelTrack(k, label, tuple(labels)))
    return tuple(tracks)
