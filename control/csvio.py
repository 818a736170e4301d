"""CSV input (lead profiles, reaction-time traces incl. the dms ``frames.csv``) and atomic output."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from control.errors import ControlError
from control.infra.atomic import atomic_write
from control.types import FATIGUE_LEVELS, WARNING_LEVELS, DriverCondition, FatigueLevel, WarningLevel

TIME_COLUMNS = ("t_s", "sim_time_s", "timestamp_s", "time_s")
REACTION_COLUMNS = ("reaction_time_s", "R_s", "r_s")
LEAD_COLUMNS = ("lead_speed_mps", "v_lead_mps")  # v_lead_mps: the name before the vocabulary was unified
# The driver-state columns of a dms frames.csv that make a DriverCondition (the names of
# dms.records.FrameRecord; a test keeps them equal). eyes_off_road is the condition's ``not eyes_on_road``.
CONDITION_COLUMNS = (
    "distracted",
    "fatigue_level",
    "unresponsive",
    "unobserved",
    "eyes_off_road",
    "awareness",
    "warning_level",
    "warning_reason",
)
# cells that may be empty in a row that has a condition (unknown gaze; no warning)
_OPTIONAL_CONDITION_COLUMNS = ("eyes_off_road", "warning_reason")


@dataclass(frozen=True)
class Table:
    path: Path
    header: list[str]
    rows: list[tuple[int, list[str]]]  # (line number, cells)


def read_table(path: str | Path) -> Table:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ControlError(f"CSV file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ControlError(f"cannot read CSV {p}: {exc}") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise ControlError(f"{p}: empty CSV (no header)") from None
    except csv.Error as exc:
        raise ControlError(f"{p}:1: malformed CSV: {exc}") from None
    header = [h.strip() for h in header]
    rows: list[tuple[int, list[str]]] = []
    try:
        for cells in reader:
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != len(header):
                raise ControlError(f"{p}:{reader.line_num}: expected {len(header)} fields, got {len(cells)}")
            rows.append((reader.line_num, cells))
    except csv.Error as exc:
        raise ControlError(f"{p}:{reader.line_num}: malformed CSV: {exc}") from None
    if not rows:
        raise ControlError(f"{p}: no data rows")
    return Table(path=p, header=header, rows=rows)


def _find(table: Table, names: Sequence[str], what: str, required: bool = True) -> int | None:
    for name in names:
        if name in table.header:
            return table.header.index(name)
    if required:
        raise ControlError(f"{table.path}: no {what} column (expected one of {', '.join(names)})")
    return None


def _number(table: Table, line: int, col: int, cells: list[str], allow_empty: bool) -> float:
    raw = cells[col].strip()
    name = table.header[col]
    if raw == "" or raw.lower() in ("nan", "none", "null"):
        if allow_empty:
            return math.nan
        raise ControlError(f"{table.path}:{line}: empty {name}")
    try:
        value = float(raw)
    except ValueError:
        raise ControlError(f"{table.path}:{line}: {name} = {raw!r} is not a number") from None
    if not math.isfinite(value):
        raise ControlError(f"{table.path}:{line}: {name} = {raw!r} is not finite")
    return value


def _times(table: Table, col: int) -> NDArray[np.float64]:
    t = np.empty(len(table.rows))
    prev = -math.inf
    for i, (line, cells) in enumerate(table.rows):
        value = _number(table, line, col, cells, allow_empty=False)
        if value < prev:
            raise ControlError(f"{table.path}:{line}: {table.header[col]} decreases ({value} after {prev})")
        t[i] = prev = value
    return t


def _reactions(table: Table, col: int) -> NDArray[np.float64]:
    r = np.empty(len(table.rows))
    for i, (line, cells) in enumerate(table.rows):
        value = _number(table, line, col, cells, allow_empty=True)
        if value < 0.0:
            raise ControlError(f"{table.path}:{line}: negative {table.header[col]} = {value}")
        r[i] = value
    return r


@dataclass(frozen=True)
class ReactionTrace:
    """R samples (NaN = unknown) at times relative to the first row, s; ``conditions``: each row's driver
    condition (None in a row whose states are empty), or None for a trace without the state columns (an old
    trace: R alone decides, as a schema-1 source)."""

    t_s: NDArray[np.float64]
    r_s: NDArray[np.float64]
    source: str
    conditions: tuple[DriverCondition | None, ...] | None = None


def _flag(table: Table, line: int, col: int, cells: list[str]) -> bool | None:
    raw = cells[col].strip()
    if raw == "":
        return None
    if raw in ("0", "1"):
        return raw == "1"
    raise ControlError(f"{table.path}:{line}: {table.header[col]} = {raw!r} is not 0 or 1")


def _fatigue(table: Table, line: int, raw: str) -> FatigueLevel:
    for level in FATIGUE_LEVELS:
        if level == raw:
            return level
    raise ControlError(f"{table.path}:{line}: fatigue_level = {raw!r} is not one of {', '.join(FATIGUE_LEVELS)}")


def _warning(table: Table, line: int, raw: str) -> WarningLevel:
    for level in WARNING_LEVELS:
        if level == raw:
            return level
    raise ControlError(f"{table.path}:{line}: warning_level = {raw!r} is not one of {', '.join(WARNING_LEVELS)}")


def _conditions(table: Table) -> tuple[DriverCondition | None, ...] | None:
    """Each row's :class:`DriverCondition` from :data:`CONDITION_COLUMNS` (None for the trace when none of
    them is in the header; None for a row where a required cell is empty: states not computed/unknown)."""
    present = [name for name in CONDITION_COLUMNS if name in table.header]
    if not present:
        return None
    missing = [name for name in CONDITION_COLUMNS if name not in table.header]
    if missing:
        raise ControlError(f"{table.path}: driver-state columns without {', '.join(missing)}")
    col = {name: table.header.index(name) for name in CONDITION_COLUMNS}
    out: list[DriverCondition | None] = []
    for line, cells in table.rows:
        if any(cells[col[n]].strip() == "" for n in CONDITION_COLUMNS if n not in _OPTIONAL_CONDITION_COLUMNS):
            out.append(None)
            continue
        awareness = _number(table, line, col["awareness"], cells, allow_empty=False)
        if not 0.0 <= awareness <= 1.0:
            raise ControlError(f"{table.path}:{line}: awareness = {awareness} is outside [0, 1]")
        off_road = _flag(table, line, col["eyes_off_road"], cells)
        distracted = _flag(table, line, col["distracted"], cells)
        unresponsive = _flag(table, line, col["unresponsive"], cells)
        unobserved = _flag(table, line, col["unobserved"], cells)
        assert distracted is not None and unresponsive is not None and unobserved is not None
        out.append(
            DriverCondition(
                distracted=distracted,
                fatigue_level=_fatigue(table, line, cells[col["fatigue_level"]].strip()),
                unresponsive=unresponsive,
                unobserved=unobserved,
                eyes_on_road=None if off_road is None else not off_road,
                awareness=awareness,
                warning_level=_warning(table, line, cells[col["warning_level"]].strip()),
                warning_reason=cells[col["warning_reason"]].strip() or None,
            )
        )
    return tuple(out)


def read_reaction_trace(path: str | Path) -> ReactionTrace:
    """Read ``t_s``/``timestamp_s`` and ``reaction_time_s`` (empty or NaN = unknown; e.g. dms frames.csv), and
    the driver states of :data:`CONDITION_COLUMNS` when the file has them (a dms frames.csv does)."""
    table = read_table(path)
    tc = _find(table, TIME_COLUMNS, "time")
    rc = _find(table, REACTION_COLUMNS, "reaction-time")
    assert tc is not None and rc is not None
    t = _times(table, tc)
    return ReactionTrace(t_s=t - t[0], r_s=_reactions(table, rc), source=str(table.path), conditions=_conditions(table))


@dataclass(frozen=True)
class LeadTrace:
    t_s: NDArray[np.float64]
    lead_speed_mps: NDArray[np.float64]
    reaction: ReactionTrace | None


def read_lead_csv(path: str | Path) -> LeadTrace:
    """Read a lead profile (``t_s``, ``lead_speed_mps``) and, if present, a ``reaction_time_s`` column."""
    table = read_table(path)
    tc = _find(table, TIME_COLUMNS, "time")
    vc = _find(table, LEAD_COLUMNS, "lead-speed")
    assert tc is not None and vc is not None
    t = _times(table, tc)
    v = np.empty(len(table.rows))
    for i, (line, cells) in enumerate(table.rows):
        value = _number(table, line, vc, cells, allow_empty=False)
        if value < 0.0:
            raise ControlError(f"{table.path}:{line}: negative {table.header[vc]} = {value}")
        v[i] = value
    rc = _find(table, REACTION_COLUMNS, "reaction-time", required=False)
    reaction = (
        None
        if rc is None
        else ReactionTrace(
            t_s=t - t[0], r_s=_reactions(table, rc), source=str(table.path), conditions=_conditions(table)
        )
    )
    return LeadTrace(t_s=t, lead_speed_mps=v, reaction=reaction)


def _cell(x: object) -> object:
    """A CSV cell: floats (also numpy's) as the shortest text that reads back bit-identical, NaN as empty."""
    if isinstance(x, float | np.floating):
        value = float(x)
        return "" if math.isnan(value) else repr(value)
    return x


def write_csv_atomic(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    """Write a CSV atomically; every float cell reads back exactly with ``float(cell)`` (empty = NaN)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(x) for x in row])
    atomic_write(path, buf.getvalue())
