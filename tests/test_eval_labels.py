"""Label readers: the .tag header variants of the blinkmatters sets (ZJU, Eyeblink8, Talking Face, Researcher's
Night) on synthetic files whose blinks are known, and the CSV interval format."""

from __future__ import annotations

from pathlib import Path

import pytest

from dms.errors import DmsError
from dms.labels import LabelInterval, read_interval_csv, read_tag


def _row(frame: int, blink: int) -> str:
    """One row in the full 19-field shape."""
    return f"{frame}:{blink}:X:X:X:X:X:121:69:120:118:139:93:161:96:197:98:219:98"


# blinks at IDs 5-7 and 12-13 (blink IDs 0 and 1), frames 1..20
ROWS_1_20 = [_row(i, 0 if 5 <= i <= 7 else 1 if 12 <= i <= 13 else -1) for i in range(1, 21)]

ZJU_HEADER = """#eye-blink annotation file version 1.1
#author:  Magdalenka
#glasses: NO
#challenging: NO
#message start
free text: with colons 1:2:3
#message end
"""
EYEBLINK8_HEADER = "#eye-blink annotation file version 1.1\n#glasses: NO\n"


@pytest.mark.parametrize(
    "header",
    [ZJU_HEADER, EYEBLINK8_HEADER, ""],
    ids=["zju-full-header", "eyeblink8-short-header", "no-header"],
)
def test_tag_header_variants(tmp_path: Path, header: str) -> None:
    p = tmp_path / "a.tag"
    p.write_text(header + "#start\n" + "\n".join(ROWS_1_20) + "\n#end\n")
    tag = read_tag(p)
    assert tag.blinks == ((5, 7), (12, 13))
    assert (tag.frames, tag.first_id, tag.last_id, tag.id_base, tag.id_range) == (20, 1, 20, 1, 20)


def test_tag_crlf_bom_blank_lines_and_short_rows(tmp_path: Path) -> None:
    rows = ["1:-1", "2:-1:X", "", "3:4:X:X:X:X:X", "4:4", "5:-1:X:X:X:X:X:1:2:3:4:5:6:7:8:9:10:11:12:13:14"]
    p = tmp_path / "w.tag"
    p.write_bytes(
        ("\ufeff" + EYEBLINK8_HEADER + "#start\n" + "\n".join(rows) + "\n#end\n").replace("\n", "\r\n").encode()
    )
    tag = read_tag(p)
    assert tag.blinks == ((3, 4),)
    assert tag.frames == 5


def test_tag_zero_based_ids_talking_face(tmp_path: Path) -> None:
    """Talking Face numbers its frames from 0: ID 0 is the clip's first frame."""
    rows = [_row(i, 0 if 3 <= i <= 5 else -1) for i in range(0, 10)]
    p = tmp_path / "talking.tag"
    p.write_text(ZJU_HEADER + "#start\n" + "\n".join(rows) + "\n#end\n")
    tag = read_tag(p)
    assert (tag.id_base, tag.first_id, tag.last_id, tag.id_range, tag.frames) == (0, 0, 9, 10, 10)
    assert tag.blinks == ((3, 5),)


def test_tag_late_start_and_skipped_ids(tmp_path: Path) -> None:
    """Annotation from ID 8 (Researcher's Night / blinkmatters ZJU style), IDs 15 and 16 skipped inside blink 2."""
    ids = [i for i in range(8, 31) if i not in (15, 16)]
    blink = {10: 1, 11: 1, 14: 2, 17: 2, 18: 2, 25: 3}
    p = tmp_path / "rn.tag"
    p.write_text("#start\n" + "\n".join(_row(i, blink.get(i, -1)) for i in ids) + "\n#end\n")
    tag = read_tag(p)
    assert tag.blinks == ((10, 11), (14, 18), (25, 25))  # one blink across the skipped IDs
    assert (tag.first_id, tag.last_id, tag.id_base, tag.frames, tag.id_range) == (8, 30, 1, 21, 30)


def test_tag_adjacent_blinks_split_by_id(tmp_path: Path) -> None:
    rows = [(1, -1), (2, 0), (3, 0), (4, 1), (5, 1), (6, -1), (7, 2)]
    p = tmp_path / "y.tag"
    p.write_text("#start\n" + "\n".join(f"{a}:{b}:X:X:X:X:X" for a, b in rows) + "\n#end\n")
    assert read_tag(p).blinks == ((2, 3), (4, 5), (7, 7))


def test_tag_without_end_reads_to_the_end_of_the_file(tmp_path: Path) -> None:
    p = tmp_path / "t.tag"
    p.write_text("#start\n" + "\n".join(ROWS_1_20[:14]) + "\n")
    tag = read_tag(p)
    assert tag.blinks == ((5, 7), (12, 13)) and tag.last_id == 14


def test_tag_start_inside_message_block_is_text(tmp_path: Path) -> None:
    p = tmp_path / "m.tag"
    p.write_text("#message start\n#start\nnot a row\n#message end\n#start\n1:-1\n2:0\n#end\n")
    assert read_tag(p).blinks == ((2, 2),)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("#start\n1:-1:X\nnot a row\n#end\n", r"x.tag:3: not a tag row"),
        ("#start\n1:-1\n1:-1\n#end\n", r"x.tag:3: frame ID 1 does not follow 1"),
        ("#start\n5:-1\n4:-1\n#end\n", r"frame ID 4 does not follow 5"),
        ("#start\n1:-3\n#end\n", r"negative frame ID or blink ID below -1"),
        ("#start\n#end\n", "no annotated frames"),
        ("1:-1\n2:-1\n", "no '#start' line"),
        ("", "no '#start' line"),
    ],
)
def test_tag_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "x.tag"
    p.write_text(text)
    with pytest.raises(DmsError, match=message):
        read_tag(p)


def test_tag_missing_or_binary(tmp_path: Path) -> None:
    with pytest.raises(DmsError, match="cannot read tag file"):
        read_tag(tmp_path / "missing.tag")
    p = tmp_path / "b.tag"
    p.write_bytes(b"\xff\xfe\x00\x81#start")
    with pytest.raises(DmsError, match="not a text file"):
        read_tag(p)


def test_csv_with_header_kinds_and_comments(tmp_path: Path) -> None:
    p = tmp_path / "l.csv"
    p.write_text("# my recording\nstart_s,end_s,kind\n1.0,1.2,blink\n\n3.5, 5.25 ,yawn\n7,7.1,\n")
    assert read_interval_csv(p) == (
        LabelInterval(1.0, 1.2, "blink"),
        LabelInterval(3.5, 5.25, "yawn"),
        LabelInterval(7.0, 7.1, None),
    )


def test_csv_without_header(tmp_path: Path) -> None:
    p = tmp_path / "l.csv"
    p.write_text("0,0.5\n2.5,3\n")
    assert read_interval_csv(p) == (LabelInterval(0.0, 0.5, None), LabelInterval(2.5, 3.0, None))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1.0,nan\n", r"l.csv:1: start_s and end_s must be finite"),
        ("start_s,end_s\n1,inf\n", r"l.csv:2: start_s and end_s must be finite"),
        ("2,1\n", r"need 0 <= start_s <= end_s"),
        ("-1,1\n", r"need 0 <= start_s <= end_s"),
        ("1\n", r"expected start_s,end_s\[,kind\], got 1 fields"),
        ("1,2,blink,extra\n", r"got 4 fields"),
        ("begin,end\n1,2\n", r"header must be 'start_s,end_s\[,kind\]'"),
        ("1,2\nx,3\n", r"l.csv:2: start_s and end_s must be numbers"),
        ("start_s,end_s\n", "no labelled intervals"),
        ("", "no labelled intervals"),
    ],
)
def test_csv_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "l.csv"
    p.write_text(text)
    with pytest.raises(DmsError, match=message):
        read_interval_csv(p)


def test_csv_missing(tmp_path: Path) -> None:
    with pytest.raises(DmsError, match="cannot read label file"):
        read_interval_csv(tmp_path / "none.csv")
