"""Property tests (hypothesis) for every parser and the box/metric arithmetic.

Parsers get arbitrary text, and valid files mutated at random (truncated, overwritten with
random bytes, a line replaced, bytes inserted). Each must either read the file or raise the
tool's own error (a :class:`~drotrack_annotate.errors.DroTrackError`, which the CLI prints as
one line) -- never IndexError, KeyError, UnicodeDecodeError, struct.error... which would be a
traceback for a user.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drotrack_annotate import boxio
from drotrack_annotate.errors import DroTrackError
from drotrack_annotate.export import FORMATS, export_tracks, read_tracks
from drotrack_annotate.formats import LabelTrack
from drotrack_annotate.metrics import boxes_to_array, iou
from drotrack_annotate.params import DroTrackParams, preset
from drotrack_annotate.review_queue import box_iou
from drotrack_annotate.session import Session, edit_from_record
from drotrack_annotate.store.annotations import label_from_dict, read_annotations
from drotrack_annotate.store.frames import FrameStore
from drotrack_annotate.store.journal import read_journal
from drotrack_annotate.store.runs import _info_from, read_run
from drotrack_annotate.store.salvage import scan
from drotrack_annotate.types import Box, BoxSource, FrameLabel, FrameState, SequenceInfo
from tests.sessionkit import make_session

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                       HealthCheck.too_slow])
FEW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                      HealthCheck.too_slow])

# Text that looks like box files: numbers, separators, NaN/inf, junk, unicode, newlines.
_TOKENS = st.sampled_from(["1", "0", "-3", "12.5", "1e308", "1e-320", "nan", "NaN", "inf", "-inf", ",", " ", "\t",
                           ";", "\n", "\r\n", "x", "é", "\x00", "0x10", "1_000", "--", ".", "+"])
box_like_text = st.one_of(st.text(max_size=80), st.lists(_TOKENS, max_size=40).map("".join))


# --------------------------------------------------------------------------------------------
# Box strings and box files
# --------------------------------------------------------------------------------------------
@FUZZ
@given(box_like_text)
def test_parse_box_raises_only_input_errors(text: str) -> None:
    try:
        b = boxio.parse_box(text)
    except DroTrackError:
        return
    assert all(math.isfinite(v) for v in b.as_tuple()) and b.w > 0 and b.h > 0


@FUZZ
@given(box_like_text)
def test_parse_boxes_raises_only_input_errors(text: str) -> None:
    try:
        boxes = boxio.parse_boxes(text, "f.txt")
    except DroTrackError as e:
        assert "f.txt:" in str(e)  # names the file and the line
        return
    assert all(b is None or (b.w > 0 and b.h > 0) for b in boxes)


@FUZZ
@given(st.binary(max_size=300))
def test_read_boxes_of_any_bytes(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "gt.txt"
    p.write_bytes(data)
    try:
        boxio.read_boxes(p)
    except DroTrackError as e:
        assert str(p) in str(e)


coord = st.floats(-1e4, 1e4, allow_nan=False).map(lambda v: round(v, 2))
side = st.floats(0.01, 1e4, allow_nan=False).map(lambda v: max(round(v, 2), 0.01))
boxes_st = st.builds(Box, coord, coord, side, side)


@FUZZ
@given(st.lists(st.one_of(st.none(), boxes_st), min_size=1, max_size=20))
def test_box_file_write_read_identity(tmp_path: Path, boxes: list[Box | None]) -> None:
    p = tmp_path / "b.txt"
    boxio.write_boxes(p, boxes)
    back = boxio.read_boxes(p, expected=len(boxes))
    assert [b is None for b in back] == [b is None for b in boxes]
    for got, want in zip(back, boxes):
        if want is not None:  # 2 decimals in, 2 out; only the 1-based offset's rounding differs
            assert got is not None and got.as_tuple() == pytest.approx(want.as_tuple(), abs=1e-9)


# --------------------------------------------------------------------------------------------
# Box and metric arithmetic
# --------------------------------------------------------------------------------------------
@FUZZ
@given(boxes_st, boxes_st)
def test_iou_bounded_symmetric_and_both_implementations_agree(a: Box, b: Box) -> None:
    v = float(iou(boxes_to_array([a]), boxes_to_array([b]))[0])
    assert 0.0 <= v <= 1.0
    assert v == pytest.approx(float(iou(boxes_to_array([b]), boxes_to_array([a]))[0]), abs=1e-12)
    assert v == pytest.approx(box_iou(a, b), abs=1e-9)
    assert box_iou(a, a) == pytest.approx(1.0)
    # Shifting both boxes together changes nothing (translation invariance).
    sa, sb = Box(a.x + 7.5, a.y - 3.25, a.w, a.h), Box(b.x + 7.5, b.y - 3.25, b.w, b.h)
    assert box_iou(sa, sb) == pytest.approx(box_iou(a, b), abs=1e-6)


@FUZZ
@given(boxes_st, st.integers(16, 4000), st.integers(16, 4000))
def test_clip_stays_inside_and_validate_refuses_or_clips(b: Box, w: int, h: int) -> None:
    c = b.clipped(w, h)
    if not c.is_empty():
        assert 0 <= c.x and 0 <= c.y and c.x2 <= w + 1e-9 and c.y2 <= h + 1e-9
    try:
        v = b.validate_in_frame(w, h)
    except DroTrackError:
        return
    assert v.w > 0 and v.h > 0 and v.x >= 0 and v.y >= 0 and v.x2 <= w + 1e-9 and v.y2 <= h + 1e-9


# --------------------------------------------------------------------------------------------
# Ground-truth files of every format: export, mutate, import
# --------------------------------------------------------------------------------------------
N = 8
INFO = SequenceInfo(320, 240, 25.0, N, "fuzz", "seq")


def _track() -> LabelTrack:
    labs = []
    for i in range(N):
        state = [FrameState.PRESENT, FrameState.OCCLUDED, FrameState.ABSENT, FrameState.PRESENT][i % 4]
        box = None if state is FrameState.ABSENT else Box(10.5 + 3 * i, 20.25 + i, 40.0, 30.5)
        labs.append(FrameLabel(i, box, state, BoxSource.CORRECTED))
    return LabelTrack(1, "drone", tuple(labs))


@pytest.fixture(scope="module")
def exports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A valid export of every format (with frames where the format has a frames folder)."""
    base = tmp_path_factory.mktemp("exports")
    out = {}
    for name, spec in FORMATS.items():
        if name == "dtb70":
            continue  # an alias of otb
        p = base / (f"{name}.{ {'uav123': 'txt', 'cvat': 'xml', 'coco': 'json'}.get(name, 'd') }")
        export_tracks([_track()], INFO, name, p, frames=(lambda i: b"\xff\xd8jpeg\xff\xd9") if spec.frames and spec.folder else None)
        out[name] = p
    return out


def _mutate(data: bytes, how: str, at: float, junk: bytes) -> bytes:
    k = int(at * len(data))
    if how == "truncate":
        return data[:k]
    if how == "overwrite":
        return data[:k] + junk + data[k + len(junk):]
    if how == "insert":
        return data[:k] + junk + data[k:]
    if how == "line":  # replace one line with junk
        lines = data.split(b"\n")
        i = min(int(at * len(lines)), len(lines) - 1)
        lines[i] = junk
        return b"\n".join(lines)
    return junk


_JUNK = st.one_of(st.binary(max_size=40), st.lists(_TOKENS, max_size=12).map(lambda t: "".join(t).encode()),
                  st.sampled_from([b"<", b"</box>", b'"', b"{", b"]", b"null", b"-1", b"1e999", b"\xff\xfe", b"NaN,NaN",
                                   b'<box frame="99999" xtl="a"/>', b'{"id": "x"}', b"0 0.5 0.5 2 2"]))
_HOW = st.sampled_from(["truncate", "overwrite", "insert", "line", "replace"])


@pytest.mark.parametrize("fmt", sorted(n for n in FORMATS if n != "dtb70"))
@FEW
@given(data=st.data())
def test_every_format_reader_on_mutated_files(exports: dict[str, Path], tmp_path_factory, fmt: str, data) -> None:
    src = exports[fmt]
    work = tmp_path_factory.mktemp(f"m-{fmt}") / src.name
    if src.is_dir():
        shutil.copytree(src, work)
    else:
        shutil.copy(src, work)
    files = [p for p in sorted(work.rglob("*")) if p.is_file() and p.suffix != ".jpg"] if work.is_dir() else [work]
    victim = data.draw(st.sampled_from(files), label="file")
    new = _mutate(victim.read_bytes(), data.draw(_HOW, label="how"), data.draw(st.floats(0, 1), label="at"),
                  data.draw(_JUNK, label="junk"))
    victim.write_bytes(new)
    for info in (INFO, None):  # with the session's info (import) and without (a bare file)
        try:
            res = read_tracks(fmt, work, info)
        except DroTrackError:
            continue
        for t in res.tracks:
            for lab in t.labels:
                assert lab.box is None or all(math.isfinite(v) for v in lab.box.as_tuple())


# --------------------------------------------------------------------------------------------
# Session files: journal lines, edit records, labels, run metadata, the MCAP files
# --------------------------------------------------------------------------------------------
_json_scalar = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                         st.text(max_size=10))
json_values = st.recursive(_json_scalar, lambda c: st.one_of(st.lists(c, max_size=4),
                                                             st.dictionaries(st.text(max_size=6), c, max_size=4)),
                           max_leaves=12)
_EDIT_KEYS = ["v", "seq", "id", "op", "rev", "time", "changes", "target", "run", "t", "f", "l", "b", "a", "box",
              "state", "src", "conf", "status"]
edit_like = st.dictionaries(st.sampled_from(_EDIT_KEYS), st.one_of(json_values, st.lists(
    st.dictionaries(st.sampled_from(_EDIT_KEYS), json_values, max_size=6), max_size=3)), max_size=9)


@FUZZ
@given(edit_like)
def test_edit_and_label_records_raise_only_store_errors(rec: dict) -> None:
    for parse in (edit_from_record, label_from_dict):
        try:
            parse(rec)
        except DroTrackError:
            pass


@FUZZ
@given(st.lists(st.one_of(edit_like.map(lambda d: json.dumps(d).encode()), st.binary(max_size=30)), max_size=6),
       st.booleans())
def test_read_journal_of_any_lines(tmp_path: Path, lines: list[bytes], final_newline: bool) -> None:
    p = tmp_path / "journal.jsonl"
    p.write_bytes(b"\n".join(lines) + (b"\n" if final_newline else b""))
    try:
        jr = read_journal(p)
    except DroTrackError as e:
        assert str(p) in str(e)
        return
    assert all(isinstance(r, dict) and "seq" in r for r in jr.records)


@pytest.fixture(scope="module")
def base_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root, boxes = make_session(tmp_path_factory.mktemp("fz") / "s.session", n=10)
    with Session.open(root, autosave_s=None) as s:
        t = s.add_track("boat", reviewer="ann")
        s.set_box(t, 0, boxes[0], reviewer="ann")
        s.retrack(t, 0, preset="angular")
        s.set_box(t, 4, boxes[4], reviewer="bob")
    with Session.open(root, autosave_s=None) as s:  # leave two edits in the journal, unfolded
        s.accept(1, 6, reviewer="ann")
        s.set_state(1, 7, FrameState.OCCLUDED, reviewer="ann")
        s._release()
    return root


@pytest.fixture(scope="module")
def base_truth(base_session: Path) -> tuple[list, set[int], list[bytes]]:
    """What the base session holds: every label, every acknowledged seq, the journal's lines."""
    with Session.open(base_session, read_only=True, autosave_s=None) as s:
        labels = [s.labels(t.track_id) for t in s.tracks()]
        seqs = {e.seq for e in s.history()}
    return labels, seqs, (base_session / "journal.jsonl").read_bytes().splitlines(keepends=True)


# A journal line naming a layer 'k y' once raised KeyError in Session._apply (issue 13, items
# 9 and 13): replaced line 0 with a valid-looking record of an unknown layer and a high seq.
_K_Y = (b'{"v":1,"seq":1000,"id":"x","op":"set_box","rev":"ann","time":0,"changes":[{"t":1,"f":2,"l":"k y",'
        b'"b":null,"a":{"f":2,"box":[1,1,5,5],"src":"corrected"}}]}')


@FEW
@example(how="line", at=0.0, junk=_K_Y, which="journal.jsonl")
@example(how="line", at=0.0, junk=_K_Y.replace(b'"k y"', b'"key"').replace(b'"f":2', b'"f":99999'), which="journal.jsonl")
@example(how="line", at=0.0, junk=_K_Y.replace(b'"k y"', b'"key"').replace(b'"time":0', b'"time":1e309'), which="journal.jsonl")
@given(how=_HOW, at=st.floats(0, 1), junk=_JUNK, which=st.sampled_from(["journal.jsonl", "annotations.mcap"]))
def test_session_open_on_mutated_journal_or_fold(base_session: Path, base_truth, tmp_path_factory, how: str, at: float,
                                                 junk: bytes, which: str) -> None:
    """A damaged journal or fold either refuses the session with the tool's own error, or
    opens with every acknowledged edit, or says (a warning) what it could not recover: no
    edit is ever dropped silently, and whatever opens can be saved again."""
    labels, seqs, lines = base_truth
    root = tmp_path_factory.mktemp("sess") / "s.session"
    shutil.copytree(base_session, root)
    p = root / which
    p.write_bytes(_mutate(p.read_bytes(), how, at, junk))
    intact = [ln for ln in lines if ln in p.read_bytes().splitlines(keepends=True)] if which == "journal.jsonl" else lines
    for ro in (True, False):
        try:
            with Session.open(root, read_only=ro, autosave_s=None) as s:
                got = [s.labels(t.track_id) for t in s.tracks()]
                have = {e.seq for e in s.history()}
                s.summary()
                warned = bool(s.warnings)
                if not ro:
                    s.set_box(1, 9, Box(1, 1, 5, 5), reviewer="fuzz")  # every later save still works
                    s.save()
        except DroTrackError:
            continue
        # Every journal line that survived intact was replayed (or already folded): a record is
        # never skipped for its seq or dropped because a neighbour is damaged. (Whole lines cut
        # off the end leave no trace: that is a shorter journal, not a damaged one.)
        assert {json.loads(ln)["seq"] for ln in intact} <= have, (intact, have)
        if which == "annotations.mcap" and not warned:  # CRC-checked: damage is always reported
            assert seqs <= have and got == labels, (seqs, have)
@FUZZ
@given(st.dictionaries(st.sampled_from(["run_id", "track_id", "preset", "params", "direction", "from_frame",
                                        "span_start", "span_stop", "created", "reviewer", "format_version"]),
                       st.one_of(st.text(max_size=8), st.integers(-5, 5).map(str), st.just("1")), max_size=11),
       st.one_of(st.none(), st.dictionaries(st.sampled_from(["frames", "cancelled", "recovered"]),
                                            st.one_of(st.text(max_size=5), st.integers(-3, 99).map(str)), max_size=3)))
def test_run_metadata_raises_only_store_errors(meta: dict, end: dict | None) -> None:
    try:
        _info_from(Path("runs/x.mcap"), meta, end, True, None, 0)
    except DroTrackError:
        pass


@pytest.fixture(scope="module")
def run_file(base_session: Path) -> Path:
    (p,) = sorted((base_session / "runs").glob("*.mcap"))
    return p


@FEW
@given(how=_HOW, at=st.floats(0, 1), junk=_JUNK)
def test_mcap_readers_on_mutated_files(base_session: Path, run_file: Path, tmp_path_factory, how: str, at: float,
                                       junk: bytes) -> None:
    d = tmp_path_factory.mktemp("mc")
    for name, src, read in [("run.mcap", run_file, read_run),
                            ("annotations.mcap", base_session / "annotations.mcap", read_annotations),
                            ("frames.mcap", base_session / "frames.mcap", None)]:
        p = d / name
        p.write_bytes(_mutate(src.read_bytes(), how, at, junk))
        try:
            scan(p)  # never raises for a torn file; StoreError only for "not MCAP at all"
        except DroTrackError:
            pass
        try:
            if read is not None:
                read(p)
            else:
                (d / "sess").mkdir(exist_ok=True)
                shutil.copy(p, d / "sess" / "frames.mcap")
                with FrameStore.open(d / "sess") as fs:
                    for i in range(len(fs)):
                        fs.frame(i)
        except DroTrackError:
            pass


@FUZZ
@given(json_values)
def test_params_json_raises_only_input_errors(value) -> None:
    try:
        text = json.dumps(value)
    except ValueError:
        return
    try:
        p = DroTrackParams.from_json(text, base=preset("full"))
    except DroTrackError:
        return
    assert DroTrackParams.from_json(json.dumps(p.to_dict())) == p  # what it accepts round-trips
