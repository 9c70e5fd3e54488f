"""The layout of ``annotations.mcap``: blocks of labels, runs of edits, a per-frame Foxglove
overlay in chunks of its own; files of the old layout (format_version 1) still open.

Real files read back: with mcap's own readers (seeking and streaming, CRCs checked), with our
salvaging reader, and through ``Session.open``. Foxglove's TypeScript reader reads both
layouts in ``test_session_mcap_ts.py``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.reader import SeekingReader
from mcap.stream_reader import StreamReader

from drotrack_annotate.session import Session
from drotrack_annotate.store import annotations as ann
from drotrack_annotate.store import mcapblocks
from drotrack_annotate.store.annotations import ANNOTATIONS_KIND, label_to_dict, read_annotations
from drotrack_annotate.store.frames import frame_times_ns
from drotrack_annotate.store.salvage import scan
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, TrackStatus
from tests.sessionkit import make_session

V1 = Path(__file__).parent / "data" / "annotations_v1"


def _props(n: int, dx: float = 0.0, run: str = "r1") -> list[FrameLabel]:
    return [FrameLabel(f, Box(5 + dx, 5, 10, 10), source=BoxSource.PROPOSAL, reviewer="bot", time=1.7e9 + f,
                       confidence=0.8, status=TrackStatus.TRACKING, run_id=run) for f in range(1, n)]


def _cells(s: Session) -> list[dict]:
    return sorted(({"track": tid, "layer": layer, **label_to_dict(lab)} for tid, ls in s._layers.items()
                   for layer, cs in ls.items() for lab in cs.values()), key=lambda d: (d["track"], d["layer"], d["f"]))


def _state(s: Session) -> dict:
    return {
        "tracks": [{"id": t.track_id, "label": t.label} for t in s.tracks()],
        "cells": _cells(s),
        "resolved": {str(t.track_id): [label_to_dict(lab) for lab in s.labels(t.track_id)] for t in s.tracks()},
        "history": [[e.op, e.reviewer, len(e.changes)] for e in s.history()],
    }


def _messages(path: Path) -> dict[str, list]:
    """Every message by topic, read by mcap's seeking reader (through the summary's indexes)."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        for _s, ch, m in SeekingReader(fh, validate_crcs=True).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append(m)
    return out


@pytest.fixture()
def v1_session(tmp_path: Path) -> tuple[Path, dict]:
    expected = json.loads((V1 / "expected.json").read_text())
    root, _ = make_session(tmp_path / "s", n=expected["frames"])
    shutil.copy(V1 / "annotations.mcap", root / "annotations.mcap")
    return root, expected


def test_the_fixture_is_the_old_layout() -> None:
    msgs = _messages(V1 / "annotations.mcap")
    with open(V1 / "annotations.mcap", "rb") as fh:
        meta = {m.name: m.metadata for m in SeekingReader(fh).iter_metadata()}
    assert meta[ANNOTATIONS_KIND]["format_version"] == "1"
    exp = json.loads((V1 / "expected.json").read_text())
    assert len(msgs["/drotrack/labels"]) == len(exp["cells"])  # one message per cell
    assert len(msgs["/drotrack/edits"]) == len(exp["history"])  # one message per edit


@pytest.mark.parametrize("read_only", [True, False])
def test_an_old_layout_file_opens_with_every_label_and_its_history(v1_session, read_only: bool) -> None:
    root, expected = v1_session
    with Session.open(root, read_only=read_only, autosave_s=None) as s:
        assert not s.warnings
        assert s.last_seq == expected["last_seq"]
        got = _state(s)
        for k in ("tracks", "cells", "resolved", "history"):
            assert got[k] == expected[k], k
    if read_only:
        assert (root / "annotations.mcap").read_bytes() == (V1 / "annotations.mcap").read_bytes()


def test_an_old_layout_session_edits_undoes_and_saves_in_the_new_layout(v1_session) -> None:
    root, expected = v1_session
    with Session.open(root, autosave_s=None) as s:
        # Undo after the reopen, from the old file's history: ana's occluded mark on track 2 frame 9.
        assert s.label(2, 9).state is FrameState.OCCLUDED
        assert s.undo(reviewer="ana")
        assert s.label(2, 9).state is FrameState.PRESENT and s.label(2, 9).source is BoxSource.IMPORTED
        assert s.redo(reviewer="ana")
        s.set_box(1, 33, Box(3, 4, 10, 10), reviewer="cy")
        after = _state(s)
    f = read_annotations(root / "annotations.mcap")
    with open(root / "annotations.mcap", "rb") as fh:
        meta = {m.name: m.metadata for m in SeekingReader(fh).iter_metadata()}
    assert meta[ANNOTATIONS_KIND]["format_version"] == str(ann.FORMAT_VERSION) == "2"
    assert f.complete and len(f.cells) == len(expected["cells"]) + 1
    msgs = _messages(root / "annotations.mcap")
    assert len(msgs["/drotrack/labels"]) == 4  # track 1 key and prop, track 2 key and imp: one block each
    assert len(msgs["/drotrack/edits"]) == 1 and len(msgs["/drotrack/annotations"]) == expected["frames"]
    with Session.open(root, autosave_s=None) as s:
        assert _state(s) == after
        assert after["history"][: len(expected["history"])] == expected["history"]
        assert [h[0] for h in after["history"][len(expected["history"]):]] == ["undo", "redo", "set_box"]


def test_labels_come_in_blocks_of_frames_and_the_overlay_one_per_frame(tmp_path: Path) -> None:
    n = 600
    root, gt = make_session(tmp_path / "s", n=n, fps=25.0)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track("kite")
        s.set_box(t, 0, gt[0])
        s.set_proposals(t, _props(n), op="retrack", reviewer="bot", run_id="r1")
        s.set_box(t, 300, Box(1, 2, 3, 4))
        s.set_state(t, 599, FrameState.ABSENT)
        labels = s.labels(t)
    path = root / "annotations.mcap"
    msgs = _messages(path)
    blocks = [json.loads(m.data) for m in msgs["/drotrack/labels"]]
    # prop: frames 1..599 in blocks 0, 1, 2 (256 frames each); key: frames 0, 300, 599 in blocks 0, 1, 2.
    assert sorted((b["layer"], b["block"], len(b["labels"])) for b in blocks) == [
        ("key", 0, 1), ("key", 1, 1), ("key", 2, 1), ("prop", 0, 255), ("prop", 1, 256), ("prop", 2, 88)]
    for b in blocks:
        frames = [d["f"] for d in b["labels"]]
        assert frames == sorted(frames) and {f // ann.LABEL_BLOCK for f in frames} == {b["block"]}
    times = frame_times_ns(n, 25.0).tolist()
    overlay = msgs["/drotrack/annotations"]
    assert [m.log_time for m in sorted(overlay, key=lambda m: m.log_time)] == times
    by_time = {m.log_time: ImageAnnotations.FromString(m.data) for m in overlay}
    for f in (0, 300, 450, 599):
        a = by_time[times[f]]
        lab = labels[f]
        if lab.box is None:
            assert not a.points  # absent: an empty message clears the overlay
        else:
            pts = [(p.x, p.y) for p in a.points[0].points]
            assert pts[0] == (lab.box.x, lab.box.y) and pts[2] == (lab.box.x2, lab.box.y2)
            assert a.timestamp.seconds * 10**9 + a.timestamp.nanos == times[f]
    # The overlay sits in chunks that hold nothing else: our readers skip them undecompressed.
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
    ann_id = next(c.id for c in summary.channels.values() if c.topic == "/drotrack/annotations")
    mixed = [ci for ci in summary.chunk_indexes if ann_id in ci.message_index_offsets and len(ci.message_index_offsets) > 1]
    assert not mixed and summary.statistics.channel_message_counts[ann_id] == n
    res = scan(path, skip_topics=frozenset({"/drotrack/annotations"}))
    assert res.complete and not any(m.topic == "/drotrack/annotations" for m in res.messages)
    assert len(scan(path).on("/drotrack/annotations")) == n


def test_the_file_is_valid_mcap_for_the_stream_reader_with_every_crc(tmp_path: Path) -> None:
    root, gt = make_session(tmp_path / "s", n=300)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, gt[0])
        s.set_proposals(t, _props(300), op="retrack", reviewer="bot", run_id="r1")
    counts: dict[str, int] = {}
    with open(root / "annotations.mcap", "rb") as fh:
        channels = {}
        kinds = set()
        for rec in StreamReader(fh, validate_crcs=True).records:  # data-section and chunk CRCs
            kinds.add(type(rec).__name__)
            if type(rec).__name__ == "Channel":
                channels[rec.id] = rec.topic
            if type(rec).__name__ == "Message":
                counts[channels[rec.channel_id]] = counts.get(channels[rec.channel_id], 0) + 1
    assert {"Header", "Schema", "Channel", "Metadata", "MessageIndex", "DataEnd", "Statistics", "ChunkIndex",
            "MetadataIndex", "SummaryOffset", "Footer"} <= kinds
    with open(root / "annotations.mcap", "rb") as fh:
        stats = SeekingReader(fh).get_summary().statistics
    # edits: add_track and set_box in one run; the retrack (299 cells, over 32 KiB) alone.
    assert counts == {"/drotrack/session": 1, "/drotrack/labels": 3, "/drotrack/edits": 2, "/drotrack/annotations": 300}
    assert stats.message_count == sum(counts.values())


def test_edit_records_with_newlines_and_separators_in_their_strings_round_trip(tmp_path: Path) -> None:
    root, gt = make_session(tmp_path / "s", n=10)
    name = 'gull,\n"two"\n,\n]'
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track(name, reviewer="a,\nb")
        s.set_box(t, 3, gt[3], reviewer="a,\nb")
        want = [(e.op, e.reviewer) for e in s.history()]
    for ro in (True, False):
        with Session.open(root, read_only=ro, autosave_s=None) as s:
            assert not s.warnings
            assert s.tracks()[0].label == name and [(e.op, e.reviewer) for e in s.history()] == want
            assert s.can_undo(reviewer="a,\nb")


def test_history_runs_are_split_by_size_and_count_and_read_back_in_order(tmp_path: Path) -> None:
    root, gt = make_session(tmp_path / "s", n=30)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        for k in range(ann.EDIT_BLOCK + 40):
            s.set_box(t, k % 30, Box(1 + k % 7, 2, 5, 5), reviewer=f"r{k}")
        s.set_proposals(t, [FrameLabel(f, Box(3, 3, 5, 5), source=BoxSource.PROPOSAL) for f in range(30)],
                        op="retrack", reviewer="bot", run_id="r9")
        ops = [(e.seq, e.op, e.reviewer) for e in s.history()]
    msgs = _messages(root / "annotations.mcap")
    runs = [json.loads(m.data) for m in sorted(msgs["/drotrack/edits"], key=lambda m: m.sequence)]
    assert len(runs) >= 2 and all(len(r) <= ann.EDIT_BLOCK for r in runs)
    assert [(r["seq"], r["op"], r["rev"]) for run in runs for r in run] == ops
    with Session.open(root, autosave_s=None) as s:
        assert [(e.seq, e.op, e.reviewer) for e in s.history()] == ops


def test_a_save_after_one_edit_encodes_a_few_chunks_whatever_the_history(tmp_path: Path, monkeypatch) -> None:
    """The growth promise, without a clock: after N full re-tracks, a save after one small edit
    encodes the same few chunks (the edited block of labels, its block of overlay frames, the
    newest run of edits); every other chunk is written from the kept bytes."""
    n = 700
    encoded: list[int] = []
    real = mcapblocks.encode_chunk

    def counting(messages, *a, **k):
        c = real(messages, *a, **k)
        encoded.append(c.messages)
        return c

    monkeypatch.setattr(ann, "encode_chunk", counting)
    per_history = {}
    for runs in (0, 6):
        root, gt = make_session(tmp_path / f"s{runs}", n=n)
        with Session.create(root, autosave_s=None) as s:
            t = s.add_track()
            s.set_box(t, 0, gt[0])
            for k in range(runs):
                s.set_proposals(t, _props(n, dx=k * 0.5, run=f"r{k}"), op="retrack", reviewer="bot", run_id=f"r{k}")
            s.save()
            encoded.clear()
            s.set_box(t, 400, Box(2, 2, 6, 6), reviewer="ana")
            s.save()
            per_history[runs] = sorted(encoded)
            # Nothing stale: what was written is what a fresh open reads.
            labels = s.labels(t)
        with Session.open(root, read_only=True, autosave_s=None) as s2:
            assert s2.labels(t) == labels
    session_msg, key_block, edit_run, overlay = 1, 1, 1, ann.OVERLAY_BLOCK
    assert per_history[0] == per_history[6] == sorted([session_msg, key_block, edit_run, overlay])


def test_a_torn_new_layout_file_recovers_whole_blocks_and_says_how_many(tmp_path: Path) -> None:
    n = 1200
    root, gt = make_session(tmp_path / "s", n=n)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_proposals(t, _props(n), op="retrack", reviewer="bot", run_id="r1")
    data = (root / "annotations.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = []
    for k in range(1, 20):
        cut.write_bytes(data[: len(data) * k // 20])
        f = read_annotations(cut)
        assert not f.complete and f"of {n - 1} labels" in f.warnings[-1]
        # Only whole blocks come back, each in full and unchanged.
        frames = sorted(lab.frame for _t, _l, lab in f.cells)
        assert frames == list(range(1, len(frames) + 1)) and all(lab.run_id == "r1" for _t, _l, lab in f.cells)
        seen.append(len(frames))
    assert seen == sorted(seen) and seen[-1] == n - 1  # the labels come before the overlay


def test_damage_inside_the_skipped_overlay_is_still_reported(tmp_path: Path) -> None:
    n = 600
    root, gt = make_session(tmp_path / "s", n=n)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_proposals(t, _props(n), op="retrack", reviewer="bot", run_id="r1")
    path = root / "annotations.mcap"
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
    ann_id = next(c.id for c in summary.channels.values() if c.topic == "/drotrack/annotations")
    ci = next(ci for ci in summary.chunk_indexes if set(ci.message_index_offsets) == {ann_id})
    data = bytearray(path.read_bytes())
    at = ci.chunk_start_offset + ci.chunk_length - 10  # inside the chunk's compressed bytes
    data[at] ^= 0x40
    path.write_bytes(bytes(data))
    f = read_annotations(path)
    assert not f.complete and "damaged" in f.warnings[-1] and "CRC" in f.warnings[-1]
    assert len(f.cells) == n - 1  # every label was before the damage, and all came back
    with Session.open(root, autosave_s=None) as s:
        assert any("original kept as" in w for w in s.warnings)
        assert s.labels(t)[300].run_id == "r1"


def test_a_read_only_open_decompresses_the_history_only_when_asked(tmp_path: Path) -> None:
    n = 400
    root, gt = make_session(tmp_path / "s", n=n)
    with Session.create(root, autosave_s=None) as s:
        t = s.add_track()
        s.set_box(t, 0, gt[0], reviewer="ana")
        for k in range(3):
            s.set_proposals(t, _props(n, dx=k, run=f"r{k}"), op="retrack", reviewer="bot", run_id=f"r{k}")
        s.set_box(t, 9, gt[9], reviewer="ana")
        want = [(e.seq, e.op, e.reviewer, len(e.changes)) for e in s.history()]
        summary = {**s.summary(), "pending_edits": 0}  # all folded at close
    with Session.open(root, read_only=True, autosave_s=None) as s:
        lazy = s._lazy_history
        assert isinstance(lazy, ann.DeferredEdits) and lazy._records is None
        assert s.summary() == summary and lazy._records is None  # counted from the metadata
        assert [(e.seq, e.op, e.reviewer, len(e.changes)) for e in s.history()] == want
        assert s.can_undo(reviewer="ana") and not s.warnings
    # A damaged file is read whole at once, so its warning counts the history too.
    data = (root / "annotations.mcap").read_bytes()
    (root / "annotations.mcap").write_bytes(data[: len(data) * 3 // 4])
    f = read_annotations(root / "annotations.mcap", defer_history=True)
    assert isinstance(f.edits, list) and not f.complete and "history entries" in f.warnings[-1]
