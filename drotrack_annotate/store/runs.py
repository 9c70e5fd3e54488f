"""Tracking runs: one finished MCAP per run, ``SESSION/runs/<run_id>.mcap``.

Layout (format_version 1)
- metadata ``drotrack.run`` (written first, so even a torn file says what it was): run_id,
  track_id, preset, params (JSON), direction, from_frame, span_start, span_stop (inclusive),
  created, reviewer, tracker, fps, width, height.
- metadata ``drotrack.run.end`` (written last): frames (proposals written), cancelled,
  elapsed_s, recovered (only in a file rebuilt from a killed run).
- ``/drotrack/annotations``: ``foxglove.ImageAnnotations`` of each final proposal at exactly the
  frame's time (``frame_time_ns``) and ``sequence = frame``: Foxglove's Image panel with "sync
  annotations" draws them over ``frames.mcap``'s ``/camera/image/compressed``.
- ``/drotrack/proposals`` JSON: the final proposal per frame (box, x/y/w/h, state, status,
  confidence, direction, and ``fb_iou`` / ``fb_ambiguity`` where forward and backward
  passes met).
- ``/drotrack/diagnostics`` JSON: per frame and per pass the tracker's
  ``FrameResult.diagnostics.to_dict()`` (corners, flow, correction, fcm, scaling, confidence,
  timing) plus frame, direction, status, confidence: plottable in Foxglove, e.g.
  ``/drotrack/diagnostics.flow.fb_error``.

The file is written under a temporary name (``.<run_id>.mcap.part``) and renamed when finished,
also when the run is cancelled or interrupted (Ctrl-C): what was proposed is kept. The writer
flushes its chunk every few frames, so a run killed outright leaves a ``.part`` file from which
:func:`recover_partial` salvages every complete message into a finished run file.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.writer import CompressionType, Writer

from drotrack_annotate.errors import StoreError
from drotrack_annotate.fileio import fsync_dir_under, mkdir_under, open_under, refuse_links, replace_under, unlink_under
from drotrack_annotate.store import mcapio
from drotrack_annotate.store.frames import frame_time_ns
from drotrack_annotate.store.salvage import scan
from drotrack_annotate.types import Box, FrameLabel

log = logging.getLogger(__name__)

RUNS_DIR = "runs"
RUN_KIND = "drotrack.run"
RUN_END_KIND = "drotrack.run.end"
FORMAT_VERSION = 1

ANNOTATIONS_TOPIC = "/drotrack/annotations"
PROPOSALS_TOPIC = "/drotrack/proposals"
DIAGNOSTICS_TOPIC = "/drotrack/diagnostics"

#: Flush the open chunk every this many frames: a killed run loses at most these.
FLUSH_EVERY = 16

PROPOSAL_COLOR = (1.0, 0.85, 0.0, 1.0)
LOST_COLOR = (1.0, 0.2, 0.2, 1.0)

_PROPOSAL_SCHEMA = {
    "title": "drotrack.Proposal",
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "x": {"type": "number"},
        "y": {"type": "number"},
        "w": {"type": "number"},
        "h": {"type": "number"},
        "state": {"type": "string"},
        "status": {"type": "string"},
        "confidence": {"type": "number"},
        "direction": {"type": "string"},
        "fb_iou": {"type": "number", "description": "IoU of the forward and backward passes"},
        "fb_ambiguity": {"type": "number", "description": "0 at an anchor keyframe, 1 half-way between"},
    },
}
_DIAG_SCHEMA = {
    "title": "drotrack.Diagnostics",
    "description": "Per-stage DroTrack figures of one frame of one pass (FrameDiagnostics.to_dict()).",
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "direction": {"type": "string"},
        "status": {"type": "string"},
        "score": {"type": "number", "description": "the tracker's confidence in [0, 1]"},
        "corners": {"type": "object"},
        "flow": {"type": "object"},
        "correction": {"type": "object"},
        "fcm": {"type": "object"},
        "scaling": {"type": "object"},
        "confidence": {"type": "object", "description": "the signals the confidence is made of"},
        "recovery": {"type": "object", "description": "re-detection search while lost/uncertain"},
        "timing": {"type": "object"},
    },
}


@dataclass(frozen=True, slots=True)
class RunInfo:
    """What one tracking run was: enough to reproduce it and to compare presets."""

    run_id: str
    track_id: int
    preset: str
    direction: str  # "forward" | "backward" | "both"
    from_frame: int
    span: tuple[int, int]  # first and last frame the run could propose (inclusive)
    created: float  # unix seconds
    reviewer: str
    frames: int  # proposals written
    cancelled: bool
    complete: bool  # the file was finished by its writer (False: damaged, partly recovered)
    recovered: int | None = None  # messages salvaged from a killed/damaged run, else None
    params: dict[str, Any] = field(default_factory=dict, compare=False)
    path: str = ""  # relative to the session folder


@dataclass(slots=True)
class RunData:
    """A run loaded whole: its info, final proposals and diagnostics per frame."""

    info: RunInfo
    proposals: dict[int, dict[str, Any]]
    diagnostics: dict[int, list[dict[str, Any]]]  # frame -> one dict per pass
    warnings: list[str] = field(default_factory=list)


def new_run_id(track_id: int) -> str:
    """Sortable and unique: UTC time, track, random suffix (safe as a file name)."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-t{track_id}-{os.urandom(3).hex()}"


def run_path(session_dir: Path, run_id: str) -> Path:
    return session_dir / RUNS_DIR / f"{run_id}.mcap"


def _partial_path(session_dir: Path, run_id: str) -> Path:
    return session_dir / RUNS_DIR / f".{run_id}.mcap.part"


class RunWriter:
    """Writes one run file. Use :meth:`finish` in a ``finally``: a cancelled run keeps its file."""

    def __init__(
        self,
        session_dir: Path,
        run_id: str,
        *,
        track_id: int,
        preset: str,
        params: dict[str, Any],
        direction: str,
        from_frame: int,
        span: tuple[int, int],
        reviewer: str,
        fps: float,
        width: int,
        height: int,
        tracker: str = "DroTrack",
    ) -> None:
        self.session_dir = session_dir
        self.run_id = run_id
        self.fps = fps
        mkdir_under(session_dir, RUNS_DIR)  # never through a link: runs stay inside the session
        self.final_path = run_path(session_dir, run_id)
        self.part_path = _partial_path(session_dir, run_id)
        self._fh: IO[bytes] = os.fdopen(
            open_under(session_dir, f"{RUNS_DIR}/{self.part_path.name}", os.O_WRONLY | os.O_CREAT | os.O_EXCL), "wb"
        )
        self._t0 = time.time()
        # zstd: JSON diagnostics compress ~10x; chunks stay small for seeking readers.
        self._w: Writer = mcapio.open_writer(self._fh, compression=CompressionType.ZSTD)
        self._ann_c = mcapio.protobuf_channel(self._w, ANNOTATIONS_TOPIC, ImageAnnotations)
        self._prop_c = mcapio.json_channel(self._w, PROPOSALS_TOPIC, "drotrack.Proposal", _PROPOSAL_SCHEMA)
        self._diag_c = mcapio.json_channel(self._w, DIAGNOSTICS_TOPIC, "drotrack.Diagnostics", _DIAG_SCHEMA)
        mcapio.add_kind_metadata(
            self._w,
            RUN_KIND,
            FORMAT_VERSION,
            {
                "run_id": run_id,
                "track_id": int(track_id),
                "preset": preset,
                "params": json.dumps(params, sort_keys=True),
                "direction": direction,
                "from_frame": int(from_frame),
                "span_start": int(span[0]),
                "span_stop": int(span[1]),
                "created": self._t0,
                "reviewer": reviewer,
                "tracker": tracker,
                "fps": float(fps),
                "width": int(width),
                "height": int(height),
            },
        )
        self._w.flush()
        self.proposals = 0
        self._since_flush = 0
        self._finished = False

    def add_diagnostics(self, frame: int, record: dict[str, Any]) -> None:
        """One pass's diagnostics of one frame (JSON-ready dict)."""
        t = frame_time_ns(frame, self.fps)
        self._w.add_message(self._diag_c, t, json.dumps(record, allow_nan=False, default=_json_default).encode(), t, frame)
        self._tick()

    def add_proposal(self, label: FrameLabel, direction: str, fb_iou: float | None = None, fb_ambiguity: float | None = None) -> None:
        """The final proposal of a frame: JSON record and the Foxglove overlay at frame time."""
        t = frame_time_ns(label.frame, self.fps)
        rec: dict[str, Any] = {
            "frame": label.frame,
            "box": None if label.box is None else list(label.box.as_tuple()),
            "state": label.state.value,
            "status": None if label.status is None else label.status.value,
            "confidence": label.confidence,
            "direction": direction,
        }
        if label.box is not None:
            rec.update(x=label.box.x, y=label.box.y, w=label.box.w, h=label.box.h)
        if fb_iou is not None:
            rec["fb_iou"] = fb_iou
        if fb_ambiguity is not None:
            rec["fb_ambiguity"] = fb_ambiguity
        self._w.add_message(self._prop_c, t, json.dumps(rec, allow_nan=False, default=_json_default).encode(), t, label.frame)
        boxes: list[tuple[Box, tuple[float, float, float, float]]] = []
        if label.box is not None:
            boxes.append((label.box, PROPOSAL_COLOR))
        ann = mcapio.box_annotations(boxes, t)
        if label.box is not None and label.confidence is not None:
            _add_text(ann, label.box, f"{label.confidence:.2f}", t, PROPOSAL_COLOR)
        self._w.add_message(self._ann_c, t, ann.SerializeToString(), t, label.frame)
        self.proposals += 1
        self._tick()

    def _tick(self) -> None:
        self._since_flush += 1
        if self._since_flush >= FLUSH_EVERY * 2:
            # Closes the open chunk: a run killed from here on keeps everything so far.
            self._w.flush()
            self._since_flush = 0

    def finish(self, cancelled: bool = False) -> Path:
        """Finish and rename the file into place (durable). Idempotent."""
        if self._finished:
            return self.final_path
        self._finished = True
        try:
            mcapio.add_kind_metadata(
                self._w,
                RUN_END_KIND,
                FORMAT_VERSION,
                {"frames": self.proposals, "cancelled": "true" if cancelled else "false", "elapsed_s": time.time() - self._t0},
            )
            self._w.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()
        replace_under(self.session_dir, f"{RUNS_DIR}/{self.part_path.name}", f"{RUNS_DIR}/{self.final_path.name}")
        fsync_dir_under(self.session_dir, RUNS_DIR)
        return self.final_path


def _json_default(v: Any) -> Any:
    if hasattr(v, "item"):
        return v.item()  # numpy scalars
    if hasattr(v, "value"):
        return v.value  # enums
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _add_text(ann: ImageAnnotations, box: Box, text: str, t: int, rgba: tuple[float, float, float, float]) -> None:
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.Point2_pb2 import Point2

    ta = ann.texts.add()
    ta.timestamp.CopyFrom(mcapio.timestamp(t))
    ta.position.CopyFrom(Point2(x=box.x, y=max(box.y - 4.0, 0.0)))
    ta.text = text
    ta.font_size = 12.0
    ta.text_color.CopyFrom(Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))
    ta.background_color.CopyFrom(Color(r=0.0, g=0.0, b=0.0, a=0.6))


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
def _info_from(path: Path, meta: dict[str, str], end: dict[str, str] | None, complete: bool, recovered: int | None, frames: int) -> RunInfo:
    mcapio.check_format_version(path, meta, FORMAT_VERSION)
    try:
        params = json.loads(meta.get("params", "{}"))
    except ValueError:
        params = {}
    try:
        return RunInfo(
            run_id=meta["run_id"],
            track_id=int(meta["track_id"]),
            preset=meta.get("preset", ""),
            direction=meta.get("direction", "forward"),
            from_frame=int(meta["from_frame"]),
            span=(int(meta["span_start"]), int(meta["span_stop"])),
            created=float(meta.get("created", "0")),
            reviewer=meta.get("reviewer", ""),
            frames=int(end["frames"]) if end and "frames" in end else frames,
            cancelled=(end or {}).get("cancelled", "true") == "true",
            complete=complete,
            recovered=recovered,
            params=params,
            path=f"{RUNS_DIR}/{path.name}",
        )
    except (KeyError, ValueError) as e:
        raise StoreError(f"{path}: bad {RUN_KIND} metadata ({e})") from None


def read_run(path: Path) -> RunData:
    """Load a run file whole. A damaged file gives every complete message it still holds."""
    res = scan(path)
    meta = res.metadata.get(RUN_KIND)
    if meta is None:
        raise StoreError(f"{path}: not a drotrack-annotate run file (no {RUN_KIND!r} metadata)")
    end = res.metadata.get(RUN_END_KIND)
    proposals: dict[int, dict[str, Any]] = {}
    for rec in res.json_on(PROPOSALS_TOPIC):
        if isinstance(rec.get("frame"), int):
            proposals[rec["frame"]] = rec
    diagnostics: dict[int, list[dict[str, Any]]] = {}
    for rec in res.json_on(DIAGNOSTICS_TOPIC):
        if isinstance(rec.get("frame"), int):
            diagnostics.setdefault(rec["frame"], []).append(rec)
    warnings = []
    recovered = None
    if end is not None and end.get("recovered"):
        recovered = int(end["recovered"])
    if not res.complete:
        recovered = res.recovered
        warnings.append(f"{path}: damaged ({res.error}); recovered {res.recovered} complete messages")
        log.warning("%s", warnings[-1])
    info = _info_from(path, meta, end, res.complete, recovered, len(proposals))
    return RunData(info, proposals, diagnostics, warnings)


def run_info(path: Path) -> RunInfo:
    """A run's info, cheaply for a finished file (metadata index), by scanning otherwise."""
    metas = mcapio.read_metadata_only(path)
    if metas is None:
        try:
            with mcapio.open_reader(path) as (reader, _summary):
                metas = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except StoreError:
            return read_run(path).info
    meta = metas.get(RUN_KIND)
    if meta is None:
        raise StoreError(f"{path}: not a drotrack-annotate run file (no {RUN_KIND!r} metadata)")
    end = metas.get(RUN_END_KIND)
    rec = int(end["recovered"]) if end and end.get("recovered") else None
    return _info_from(path, meta, end, True, rec, int((end or {}).get("frames", "0")))


def list_runs(session_dir: Path, cache: dict[str, tuple[tuple[int, int], RunInfo]] | None = None) -> list[RunInfo]:
    """Every run of a session, oldest first. Unreadable files are skipped with a warning.

    ``cache`` (file name -> ((mtime_ns, size), info)) spares re-reading unchanged files.
    """
    d = session_dir / RUNS_DIR
    out = []
    for p in sorted(d.glob("*.mcap")) if d.is_dir() else []:
        try:
            st = p.stat()
            key = (st.st_mtime_ns, st.st_size)
            hit = cache.get(p.name) if cache is not None else None
            if hit is not None and hit[0] == key:
                out.append(hit[1])
                continue
            info = run_info(p)
            if cache is not None:
                cache[p.name] = (key, info)
            out.append(info)
        except FileNotFoundError:
            continue
        except StoreError as e:
            if "newer" in str(e):
                raise
            log.warning("skipping run %s: %s", p, e)
    return sorted(out, key=lambda r: (r.created, r.run_id))


def recover_partial(session_dir: Path) -> list[Path]:
    """Turn every ``.part`` file left by a killed run into a finished run file.

    Every complete message is copied into a new file (temp + fsync + rename) whose end
    metadata says ``cancelled`` and how many messages were ``recovered``. Returns the paths.
    """
    d = session_dir / RUNS_DIR
    out = []
    refuse_links(session_dir, [RUNS_DIR])  # a planted link would be read and copied in
    for part in sorted(d.glob(".*.mcap.part")) if d.is_dir() else []:
        run_id = part.name[1 : -len(".mcap.part")]
        try:
            res = scan(part)
        except StoreError as e:
            log.warning("%s: cannot recover (%s); left as is", part, e)
            continue
        meta = res.metadata.get(RUN_KIND)
        if meta is None:
            log.warning("%s: no run metadata survived; removed", part)
            unlink_under(session_dir, f"{RUNS_DIR}/{part.name}")
            continue
        final = run_path(session_dir, run_id)
        tmp = f"{RUNS_DIR}/.{final.name}.recover"
        unlink_under(session_dir, tmp)  # a leftover of a recovery killed in turn
        with os.fdopen(open_under(session_dir, tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL), "wb") as fh:
            w = mcapio.open_writer(fh, compression=CompressionType.ZSTD)
            chans = {
                ANNOTATIONS_TOPIC: mcapio.protobuf_channel(w, ANNOTATIONS_TOPIC, ImageAnnotations),
                PROPOSALS_TOPIC: mcapio.json_channel(w, PROPOSALS_TOPIC, "drotrack.Proposal", _PROPOSAL_SCHEMA),
                DIAGNOSTICS_TOPIC: mcapio.json_channel(w, DIAGNOSTICS_TOPIC, "drotrack.Diagnostics", _DIAG_SCHEMA),
            }
            w.add_metadata(RUN_KIND, meta)
            n_prop = 0
            for m in res.messages:
                if m.topic in chans:
                    w.add_message(chans[m.topic], m.log_time, m.data, m.publish_time, m.sequence)
                    n_prop += m.topic == PROPOSALS_TOPIC
            mcapio.add_kind_metadata(
                w, RUN_END_KIND, FORMAT_VERSION, {"frames": n_prop, "cancelled": "true", "elapsed_s": 0.0, "recovered": res.recovered}
            )
            w.finish()
            fh.flush()
            os.fsync(fh.fileno())
        replace_under(session_dir, tmp, f"{RUNS_DIR}/{final.name}")
        unlink_under(session_dir, f"{RUNS_DIR}/{part.name}")
        fsync_dir_under(session_dir, RUNS_DIR)
        log.warning("%s: run killed mid-way; recovered %d messages into %s", part, res.recovered, final.name)
        out.append(final)
    return out
