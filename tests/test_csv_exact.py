"""Every float in every CSV reads back bit-identical: control_trace.csv (bridge), control.csvio (simulate
traces), frames.csv (dms.records) and batch_summary.csv cells, on random floats of every scale (1.79728e9-scale
wall times, tiny and subnormal values, negative zero) compared bit for bit."""

from __future__ import annotations

import csv
import dataclasses
import io
import random
import struct
from pathlib import Path

import numpy as np

from bridge.controller_main import trace_csv
from bridge.schema import ControlStateMsg
from control.csvio import write_csv_atomic
from dms.batch.run import _csv_cell
from dms.records import COLUMNS, FrameRecord

N = 300


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def random_floats(rng: random.Random, n: int) -> list[float]:
    """Random doubles from every scale: wall times near 1.79728e9 s with sub-microsecond parts, random bit
    patterns (any exponent), tiny and subnormal values, and a few fixed hard cases."""
    fixed = [1.79728e9 + 0.123456789, 1797280000.0000002, 5e-324, 2.2250738585072014e-308, 1e-300, 0.1, 1 / 3,
             -0.0, 123456.789e-12, 2.0**53 + 2, 1.7976931348623157e308]  # fmt: skip
    out = list(fixed)
    while len(out) < n:
        kind = rng.randrange(4)
        if kind == 0:
            out.append(1.79728e9 + rng.random() * 1e5)
        elif kind == 1:
            x = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
            if x == x and abs(x) != float("inf"):
                out.append(x)
        elif kind == 2:
            out.append(rng.random() * 10.0 ** rng.randint(-320, -5))
        else:
            out.append(rng.uniform(-100.0, 100.0))
    return out


def _msg(vals: list[float], k: int) -> ControlStateMsg:
    return ControlStateMsg(
        vehicle="ego", seq=k, sim_time_s=vals[0], wall_time_s=vals[1], reaction_time_s=vals[2], eta=vals[3],
        a_driver_mps2=vals[4], a_machine_mps2=vals[5], a_applied_mps2=vals[6], a_mps2=vals[7], speed_mps=vals[8],
        lead_speed_mps=vals[9], gap_m=vals[10], desired_gap_m=vals[11], e1_m=vals[12], e2_mps=vals[13],
        gains={"xi0": vals[14], "xi1": vals[15]}, mode="normal", reason=None, estimate_age_s=vals[16],
    )  # fmt: skip


def test_control_trace_csv_is_exact() -> None:
    rng = random.Random(12)
    vals = random_floats(rng, 17 * N)
    rows = [_msg(vals[17 * k : 17 * (k + 1)], k) for k in range(N)]
    table = list(csv.DictReader(io.StringIO(trace_csv(rows))))
    assert len(table) == N
    for msg, row in zip(rows, table, strict=True):
        for f in dataclasses.fields(ControlStateMsg):
            v = getattr(msg, f.name)
            if isinstance(v, float):
                assert _bits(float(row[f.name])) == _bits(v), (f.name, v, row[f.name])
        for g, v in msg.gains.items():
            assert _bits(float(row[f"gain_{g}"])) == _bits(v)
    # the case: wall times 1.79728e9 s apart by 10 ms are all different in the file
    assert len({row["wall_time_s"] for row in table}) == len({m.wall_time_s for m in rows})


def test_control_csvio_is_exact_also_for_numpy_floats(tmp_path: Path) -> None:
    rng = random.Random(5)
    vals = random_floats(rng, 3 * N)
    rows: list[tuple[float, np.float64, np.float32, int, float]] = [
        (vals[3 * k], np.float64(vals[3 * k + 1]), np.float32(vals[3 * k + 2] % 1e3), k, float("nan")) for k in range(N)
    ]
    path = tmp_path / "t.csv"
    write_csv_atomic(path, ["a", "b", "c", "k", "nan"], rows)
    with path.open(newline="") as fh:
        back = list(csv.reader(fh))[1:]
    for row, cells in zip(rows, back, strict=True):
        for x, cell in zip((row[0], float(row[1]), float(row[2])), cells[:3], strict=True):
            assert _bits(float(cell)) == _bits(x), (x, cell)  # float32 widened exactly to float64
        assert cells[3] == str(row[3]) and cells[4] == ""


def test_frames_csv_rows_are_exact() -> None:
    rng = random.Random(7)
    float_fields = [f.name for f in dataclasses.fields(FrameRecord) if "float" in str(f.type)]
    vals = iter(random_floats(rng, len(float_fields) * N))
    for k in range(N):
        kw: dict[str, object] = {
            f.name: (k if str(f.type) == "int" else False if str(f.type) == "bool" else None)
            for f in dataclasses.fields(FrameRecord)
        }
        kw.update({name: next(vals) for name in float_fields})
        rec = FrameRecord(**kw)  # type: ignore[arg-type]
        row = rec.to_row()
        assert tuple(row) == COLUMNS
        back = FrameRecord.from_row(row)
        for name in float_fields:
            assert _bits(getattr(back, name)) == _bits(getattr(rec, name)), (name, getattr(rec, name), row[name])


def test_batch_summary_cells_are_exact() -> None:
    for x in random_floats(random.Random(3), N):
        assert _bits(float(_csv_cell(x))) == _bits(x)
    assert _csv_cell(None) == "" and _csv_cell(3) == "3"
