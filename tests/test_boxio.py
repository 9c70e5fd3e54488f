"""boxio.py: 1-based x,y,w,h box files (UAV123/OTB/DTB70) <-> 0-based Box."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drotrack_annotate.boxio import format_box, parse_box, parse_boxes, read_boxes, write_boxes
from drotrack_annotate.errors import InputError
from drotrack_annotate.types import Box


@pytest.mark.parametrize("line", ["11,21,30,40", "11\t21\t30\t40", "11 21 30 40", "11, 21 ,30,40", "11;21;30;40"])
def test_separators_and_one_based(line: str) -> None:
    assert parse_boxes(line) == [Box(10, 20, 30, 40)]


def test_absent_rows() -> None:
    text = "1,1,5,5\nNaN,NaN,NaN,NaN\nnan nan nan nan\n3,3,0,0\n"
    assert parse_boxes(text) == [Box(0, 0, 5, 5), None, None, None]
    # Either side zero (or negative) is absent too, as the toolkits read it.
    assert parse_boxes("3,3,0,5\n3,3,5,0\n3,3,-1,5\n3,3,0.5,0.5\n") == [None, None, None, Box(2, 2, 0.5, 0.5)]


def test_zero_based_option() -> None:
    assert parse_boxes("10,20,30,40", one_based=False) == [Box(10, 20, 30, 40)]
    assert parse_box("10,20,30,40", one_based=False) == Box(10, 20, 30, 40)


@pytest.mark.parametrize(
    "text, match",
    [
        ("1,2,3\n", "expected 4 values"),
        ("1,2,3,4,5\n", "expected 4 values"),
        ("1,2,x,4\n", "not a number"),
        ("1,2,inf,4\n", "infinite"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "gt.txt"
    p.write_text("1,1,5,5\n" + text)
    with pytest.raises(InputError, match=match) as e:
        read_boxes(p)
    assert f"{p}:2" in str(e.value)


def test_read_boxes_checks(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_boxes(tmp_path / "missing.txt")
    with pytest.raises(InputError, match="is a folder"):
        read_boxes(tmp_path)
    (tmp_path / "empty.txt").write_text("\n\n")
    with pytest.raises(InputError, match="no boxes"):
        read_boxes(tmp_path / "empty.txt")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(InputError, match="not a text file"):
        read_boxes(tmp_path / "bin.txt")
    p = tmp_path / "three.txt"
    p.write_text("1,1,2,2\n1,1,2,2\n1,1,2,2\n")
    assert len(read_boxes(p, expected=3)) == 3
    with pytest.raises(InputError, match="3 lines but the sequence has 4 frames"):
        read_boxes(p, expected=4)


def test_bom_and_crlf(tmp_path: Path) -> None:
    p = tmp_path / "gt.txt"
    p.write_bytes("\ufeff1,1,5,5\r\n2,2,5,5\r\n".encode())
    assert read_boxes(p) == [Box(0, 0, 5, 5), Box(1, 1, 5, 5)]


def test_parse_box_cli() -> None:
    assert parse_box("101,51,20,10") == Box(100, 50, 20, 10)
    with pytest.raises(InputError, match="positive"):
        parse_box("1,1,0,10")
    with pytest.raises(InputError, match="NaN"):
        parse_box("nan,1,2,3")


def test_format_box() -> None:
    assert format_box(Box(0, 0, 10.5, 20)) == "1,1,10.5,20"
    assert format_box(None) == "NaN,NaN,NaN,NaN"
    assert format_box(Box(99, 9, 100, 50), decimals=0) == "100,10,100,50"  # no "1" for "100"
    assert format_box(Box(0.004, 0, 1, 1), one_based=False) == "0,0,1,1"


def test_real_ground_truth_files(shared_data: Path) -> None:
    gull = read_boxes(shared_data / "Gull2" / "Gull2.txt", expected=237)
    assert gull[0] == Box(665, 11, 29, 24)  # "666,12,29,24" is 1-based
    wake = read_boxes(shared_data / "wakeboard10" / "wakeboard10.txt", expected=157)
    assert wake[0] == Box(656, 256, 10, 9)


coord = st.floats(-1e4, 1e4, allow_nan=False).map(lambda v: round(v, 2))
side = st.floats(0.01, 1e4, allow_nan=False).map(lambda v: round(v, 2))


@given(st.lists(st.one_of(st.none(), st.builds(Box, coord, coord, side, side)), min_size=1, max_size=30))
def test_write_read_round_trip(tmp_path_factory: pytest.TempPathFactory, boxes: list[Box | None]) -> None:
    p = tmp_path_factory.mktemp("rt") / "gt.txt"
    write_boxes(p, boxes)
    back = read_boxes(p, expected=len(boxes))
    for a, b in zip(boxes, back):
        if a is None or a.w < 0.005 or a.h < 0.005:
            assert b is None
        else:
            assert b is not None
            for u, v in zip(a.as_tuple(), b.as_tuple()):
                assert math.isclose(u, v, abs_tol=0.0051)


def test_parse_box_refuses_each_side_zero_and_keeps_a_1px_box() -> None:
    for text in ("1,1,0,5", "1,1,5,0", "1,1,-2,5", "1,1,5,-2"):
        with pytest.raises(InputError, match="must be positive"):
            parse_box(text)
    assert parse_box("1,1,1,1") == Box(0, 0, 1, 1) and parse_box("1,1,0.5,0.5") == Box(0, 0, 0.5, 0.5)


def test_check_in_frame_refuses_only_a_box_wholly_outside(tmp_path: Path) -> None:
    from drotrack_annotate.boxio import check_in_frame

    check_in_frame([None, Box(0, 0, 10, 10), Box(-5, -5, 10, 10), Box(95, 45, 20, 20)], 100, 50, "gt.txt")
    with pytest.raises(InputError, match=r"gt.txt: row 3 \(frame 2\): box 101,1,10,10 \(1-based\) lies outside the 100x50"):
        check_in_frame([None, Box(0, 0, 10, 10), Box(100, 0, 10, 10)], 100, 50, "gt.txt")


def test_write_boxes_rounds_to_2_decimals_by_default(tmp_path: Path) -> None:
    p = tmp_path / "b.txt"
    write_boxes(p, [Box(0.123456, 1, 2.5, 3.999), None])
    assert p.read_text() == "1.12,2,2.5,4\nNaN,NaN,NaN,NaN\n"
