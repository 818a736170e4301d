"""control_trace.csv streamed during the run: the file equals the in-memory trace of the same rows byte for byte,
nothing appears before the commit, and a failed write (an injected ENOSPC, or a real full tmpfs when root may
mount one) keeps the control loop running, keeps every complete row and ends in one line with exit 1."""

from __future__ import annotations

import csv
import errno
import io
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.control_trace import TraceWriter, trace_csv
from bridge.controller_main import replay_control
from bridge.controller_node import StepDriver, run_replay
from bridge.schema import ControlStateMsg
from control.csvio import ReactionTrace
from control.infra.outputs import OutputWriteError
from control.loop import SharedControlLoop
from control.watchdog import Watchdog

ROOT = Path(__file__).resolve().parents[1]
TRACE = ReactionTrace(t_s=np.arange(0, 6.0, 0.04), r_s=np.where(np.arange(150) % 40 < 30, 1.1, np.nan), source="t")


def _run(n: int, sinks: list[Any]) -> StepDriver:
    loop = SharedControlLoop("eq62", "a-ftsmc")

    def tee(msg: ControlStateMsg) -> None:
        for s in sinks:
            s(msg)

    driver = StepDriver(loop, Watchdog(0.5), vehicle="ego", sink=tee)
    run_replay(driver, TRACE, n, loop.dt_s)
    return driver


def test_streamed_trace_equals_in_memory_trace(tmp_path: Path) -> None:
    rows: list[ControlStateMsg] = []
    path = tmp_path / "control_trace.csv"
    writer = TraceWriter(path, SharedControlLoop("eq62", "a-ftsmc").gain_names)
    d = _run(700, [rows.append, writer])
    assert not path.exists()  # atomic: nothing under the final name before the commit
    writer.close()
    assert path.read_bytes() == trace_csv(rows).encode()
    assert d.result.steps == len(rows) == 700 and writer.rows == 700
    assert d.result.failsafe_steps == sum(r.mode == "failsafe" for r in rows) > 0
    assert [p.name for p in tmp_path.iterdir()] == ["control_trace.csv"]  # the work file became the trace
    header = path.read_text().split("\n", 1)[0].split(",")
    assert [h for h in header if h.startswith("gain_")] == [f"gain_{g}" for g in sorted(writer.gains)] != []


class _FullDisk(io.TextIOWrapper):
    """A text file that fails with ENOSPC once ``limit`` bytes were written (the buffer flushed each write)."""

    limit = 20_000

    def write(self, s: str) -> int:
        if self.tell() + len(s) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = super().write(s)
        self.flush()
        return n


def test_failed_write_keeps_rows_and_the_loop_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "control_trace.csv"
    writer = TraceWriter(path, ("xi0",))
    writer._fh.close()  # type: ignore[union-attr]
    fh = _FullDisk(open(writer.work, "wb"), encoding="utf-8", newline="")
    writer._fh = fh
    writer._csv = csv.writer(fh, lineterminator="\n")
    d = _run(500, [writer])
    assert d.result.steps == 500  # the control loop never stopped
    with pytest.raises(OutputWriteError) as err:
        writer.close()
    msg = str(err.value)
    assert "\n" not in msg and "No space left on device" in msg and str(writer.work) in msg
    kept = writer.work.read_text().splitlines()
    assert not path.exists() and 0 < len(kept) - 1 < 500
    assert f"({len(kept) - 1} rows kept in" in msg
    assert all(len(next(csv.reader([line]))) == len(kept[0].split(",")) for line in kept)  # only whole rows


def _tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({p.stderr.decode(errors='replace').strip()})")


def test_control_on_a_full_tmpfs_is_one_line_exit_1(tmp_path: Path) -> None:
    if sys.platform != "linux":
        pytest.skip("tmpfs is Linux")
    mnt = tmp_path / "small"
    _tmpfs(mnt, "64k")
    try:
        frames = tmp_path / "frames.csv"
        frames.write_text("t_s,reaction_time_s\n" + "".join(f"{i * 0.04!r},1.0\n" for i in range(2600)))
        p = subprocess.run(
            [sys.executable, "-m", "bridge.cli", "control", "--reaction-trace", str(frames), "--out", str(mnt / "o")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 1, p.stderr[-2000:]
        last = p.stderr.strip().splitlines()[-1]
        assert last.startswith("hmvfas control: error: cannot write") and "No space left on device" in last
        work = [f for f in (mnt / "o").iterdir() if f.name.endswith(".work")]
        assert len(work) == 1 and work[0].stat().st_size > 30_000  # the rows written before the disk filled
        assert "Traceback" not in p.stderr
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_replay_into_an_unwritable_place_fails_before_work(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    from bridge.errors import BridgeError

    with pytest.raises(BridgeError, match="exists and is not a folder"):
        replay_control(tmp_path / "missing.csv", out=f)
