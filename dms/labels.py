"""Readers for labelled events: blinkmatters ``.tag`` files and plain CSV interval files.

``.tag`` (the eye-blink annotation format of blinkmatters.com, used for the ZJU re-annotation, Eyeblink8,
Talking Face and Researcher's Night): an optional header of ``#key: value`` lines (``#eye-blink annotation
file version 1.1``, ``#author``, ``#glasses``, ``#challenging``, a ``#message start`` ... ``#message end``
block of free text), then rows ``frameID:blinkID:NF:LE_FC:LE_NV:RE_FC:RE_NV:F_X:...`` between ``#start`` and
``#end``. Only the first two fields are used; blinkID is -1 outside a blink, and a blink is a run of
consecutive rows with one blinkID >= 0. Variants this reader accepts: no header at all, any subset of the
header lines, CRLF line ends, a UTF-8 byte-order mark, blank lines, rows with fewer or more than 19 fields,
frame IDs numbered from 0 (Talking Face) or from 1 (the others), a first annotated ID after the first frame
(annotators often start after the clip's first frames), IDs that skip frames, and a file without ``#end``
(the rows up to the end of the file). Frame IDs must increase.

CSV: one interval per line, ``start_s,end_s[,kind]`` (seconds from the start of the video, start <= end),
an optional header line naming the columns, ``#`` comments and blank lines ignored. A row without a kind
takes the kind asked for when scoring.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from dms.errors import DmsError


@dataclass(frozen=True)
class TagAnnotation:
    """A parsed .tag file. Frame IDs as written in the file; ``blinks`` are inclusive (first ID, last ID)."""

    path: str
    frames: int  # number of annotated rows
    first_id: int  # frame ID of the first row
    last_id: int  # frame ID of the last row
    id_base: int  # the ID of the clip's first frame: 0 when the file numbers frames from 0, else 1
    blinks: tuple[tuple[int, int], ...]

    @property
    def id_range(self) -> int:
        """Frames the IDs number up to the end of the annotation: last_id - id_base + 1."""
        return self.last_id - self.id_base + 1


@dataclass(frozen=True)
class LabelInterval:
    """One labelled event of a CSV file, in seconds (inclusive start, end)."""

    start_s: float
    end_s: float
    kind: str | None  # None: the row had no kind column


def _read_text(path: Path, what: str) -> str:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise DmsError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DmsError(f"{path}: not a text file (not UTF-8)") from None


def read_tag(path: Path) -> TagAnnotation:
    """Parse a blinkmatters ``.tag`` file (see the module docstring for the variants)."""
    text = _read_text(path, "tag file")
    rows: list[tuple[int, int]] = []
    inside = False
    in_message = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        low = line.lower()
        if not inside:
            if low == "#message start":
                in_message = True
            elif low == "#message end":
                in_message = False
            elif low == "#start" and not in_message:
                inside = True
            continue
        if low == "#end":
            break
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        try:
            if len(parts) < 2:
                raise ValueError
            frame, blink = int(parts[0]), int(parts[1])
        except ValueError:
            raise DmsError(f"{path}:{lineno}: not a tag row 'frameID:blinkID:...': {line[:40]!r}") from None
        if frame < 0 or blink < -1:
            raise DmsError(f"{path}:{lineno}: negative frame ID or blink ID below -1: {line[:40]!r}")
        if rows and frame <= rows[-1][0]:
            raise DmsError(f"{path}:{lineno}: frame ID {frame} does not follow {rows[-1][0]} (IDs must increase)")
        rows.append((frame, blink))
    if not inside:
        raise DmsError(f"{path}: no '#start' line: not a .tag annotation file")
    if not rows:
        raise DmsError(f"{path}: no annotated frames between #start and #end")
    blinks: list[tuple[int, int]] = []
    cur_id, start, last = -1, 0, 0
    for frame, blink in rows:
        if blink != cur_id:
            if cur_id >= 0:
                blinks.append((start, last))
            cur_id, start = blink, frame
        last = frame
    if cur_id >= 0:
        blinks.append((start, last))
    return TagAnnotation(
        path=str(path),
        frames=len(rows),
        first_id=rows[0][0],
        last_id=rows[-1][0],
        id_base=0 if rows[0][0] == 0 else 1,
        blinks=tuple(blinks),
    )


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_interval_csv(path: Path) -> tuple[LabelInterval, ...]:
    """Parse a CSV of labelled intervals ``start_s,end_s[,kind]`` (see the module docstring)."""
    text = _read_text(path, "label file")
    out: list[LabelInterval] = []
    seen_data = False
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not cells or all(not c for c in cells) or cells[0].startswith("#"):
            continue
        if not seen_data and not _is_number(cells[0]):
            names = [c.lower() for c in cells]
            if names[:2] != ["start_s", "end_s"] or len(names) > 3 or (len(names) == 3 and names[2] != "kind"):
                raise DmsError(f"{path}:{lineno}: header must be 'start_s,end_s[,kind]', got {','.join(cells)!r}")
            seen_data = True
            continue
        seen_data = True
        if len(cells) not in (2, 3):
            raise DmsError(f"{path}:{lineno}: expected start_s,end_s[,kind], got {len(cells)} fields")
        try:
            start, end = float(cells[0]), float(cells[1])
        except ValueError:
            raise DmsError(f"{path}:{lineno}: start_s and end_s must be numbers: {','.join(cells)!r}") from None
        if not (math.isfinite(start) and math.isfinite(end)):
            raise DmsError(f"{path}:{lineno}: start_s and end_s must be finite, got {cells[0]!r}, {cells[1]!r}")
        if start < 0.0 or end < start:
            raise DmsError(f"{path}:{lineno}: need 0 <= start_s <= end_s, got {start}, {end}")
        kind = cells[2] if len(cells) == 3 and cells[2] else None
        out.append(LabelInterval(start, end, kind))
    if not out:
        raise DmsError(f"{path}: no labelled intervals (rows start_s,end_s[,kind])")
    return tuple(out)


__all__ = ["LabelInterval", "TagAnnotation", "read_interval_csv", "read_tag"]
