"""Offline replay of a recorded estimate and the step driver: fail-safe exactly where the watchdog rules say,
determinism, and equivalence with a hand-stepped control loop."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.controller_node import StepDriver, run_replay
from bridge.schema import ControlStateMsg
from control.csvio import ReactionTrace
from control.loop import SharedControlLoop
from control.watchdog import Watchdog

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01


def _trace() -> list[tuple[float, float | None]]:
    """R = 1.2 every 50 ms on [0, 1], none on (1, 2), R = 1.5 on [2, 3) except unknown on [2.5, 2.6)."""
    rows: list[tuple[float, float | None]] = [(round(0.05 * i, 6), 1.2) for i in range(21)]
    for i in range(20):
        t = round(2.0 + 0.05 * i, 6)
        rows.append((t, None if 2.5 <= t < 2.6 - 1e-9 else 1.5))
    return rows


def _as_trace(rows: list[tuple[float, float | None]]) -> ReactionTrace:
    return ReactionTrace(
        t_s=np.array([t for t, _ in rows]),
        r_s=np.array([math.nan if r is None else r for _, r in rows]),
        source="test",
    )


def _replay(
    trace: list[tuple[float, float | None]], n: int, loop_trace: bool = False
) -> tuple[StepDriver, list[ControlStateMsg]]:
    rows: list[ControlStateMsg] = []
    driver = StepDriver(SharedControlLoop("eq62"), Watchdog(0.5), vehicle="ego", sink=rows.append)
    run_replay(driver, _as_trace(trace), n, DT, loop_trace=loop_trace)
    return driver, rows


def test_replay_failsafe_windows_match_watchdog_rules() -> None:
    d, rows = _replay(_trace(), 320)
    modes = [r.mode for r in rows]
    used = [r.reaction_time_s for r in rows]
    # stale once t - 1.0 > 0.5, i.e. from step 151 (t = 1.51 s) until the next row at t = 2.0 s (step 200)
    # and unknown on [2.5, 2.6); the trace covers [0, 2.95 + 0.05) s: past its end (step 300) fail-safe
    expected_fail = set(range(151, 200)) | set(range(250, 260)) | set(range(300, 320))
    assert {k for k, m in enumerate(modes) if m == "failsafe"} == expected_fail
    assert all(u == 1.2 for u in used[:151]) and all(u == 1.5 for u in used[200:250])
    assert all(rows[k].eta == 1.0 for k in expected_fail)
    assert d.result.steps == 320 and d.result.failsafe_steps == len(expected_fail)
    assert d.result.min_gap_m == min(r.gap_m for r in rows)
    assert [(t.change.from_mode, t.change.to_mode, t.step) for t in d.result.transitions] == [
        ("start", "normal", 0),
        ("normal", "failsafe", 151),
        ("failsafe", "normal", 200),
        ("normal", "failsafe", 250),
        ("failsafe", "normal", 260),
        ("normal", "failsafe", 300),
    ]
    assert d.result.transitions[1].change.reason == "estimate stale 0.51 s"
    assert d.result.transitions[3].change.reason == "reaction time unknown"
    assert d.result.transitions[5].change.reason == "past the end of the reaction trace"


def test_replay_equals_hand_stepped_loop_and_is_deterministic() -> None:
    trace = _trace()
    _, a = _replay(trace, 300)
    _, b = _replay(trace, 300)
    assert a == b
    # the same loop stepped by hand with the R the rules give
    ref = SharedControlLoop("eq62")
    for k, row in enumerate(a):
        st = ref.step(row.reaction_time_s, None if row.mode == "normal" else "x")
        assert st.gap_m == row.gap_m and st.eta == row.eta and st.sim_time_s == pytest.approx(k * DT)


def test_loop_trace_repeats() -> None:
    trace = [(0.0, 0.8), (0.5, 0.8)]  # rows every 0.5 s: span 1.0 s when looped, never stale
    _, rows = _replay(trace, 400, loop_trace=True)
    assert all(r.mode == "normal" and r.reaction_time_s == 0.8 for r in rows)
    _, rows2 = _replay(trace, 400)
    # without looping: past the end of the trace (0.5 s + one 0.5 s period) from step 100
    assert [r.mode for r in rows2].index("failsafe") == 100


def test_cli_replay_of_frames_csv(tmp_path: Path) -> None:
    csv_path = tmp_path / "frames.csv"
    lines = ["frame_index,timestamp_s,reaction_time_s,unknown_reason"]
    for i in range(100):  # 25 fps, 4 s, unknown for the first second (calibration)
        t = 10.0 + i * 0.04
        lines.append(f"{i},{t:.2f},{'' if i < 25 else '1.4'},{'calibrating' if i < 25 else ''}")
    csv_path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    runs = []
    for _ in range(2):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "bridge.cli",
                "control",
                "--reaction-trace",
                str(csv_path),
                "--duration",
                "5",
                "--out",
                str(out),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        assert "time in fail-safe" in p.stdout
        runs.append((out / "control_trace.csv").read_text())
    assert runs[0] == runs[1]
    s = json.loads((out / "summary.json").read_text())
    assert s["run_mode"] == "replay" and s["steps"] == 500
    # t = 0 at the first row: R unknown for the first second (calibrating, steps 0-99), then known until the
    # trace ends at 3.96 + 0.04 s (step 400); past its end fail-safe, and a one-line warning says so
    assert s["failsafe_steps"] == 100 + 100
    assert math.isclose(s["failsafe_time_s"], 2.0)
    assert "covers 4.00 s, the scenario runs to t = 4.99 s" in p.stderr
    # provenance: the replayed trace identified by its bytes, --duration recorded as the override it is
    prov = s["provenance"]
    assert prov["command"] == "control" and prov["overrides"] == ["sim.duration_s=5.0"]
    assert prov["config_changed"] == {"sim.duration_s": {"value": 5.0, "default": 100.0}}
    (trace,) = prov["inputs"]
    blob = csv_path.read_bytes()
    assert trace["role"] == "reaction-time trace" and trace["size_bytes"] == len(blob)
    assert trace["sha256_first_mib"] == hashlib.sha256(blob[: 1 << 20]).hexdigest()


def test_cli_bad_trace_is_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("foo,bar\n1,2\n")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "bridge.cli",
            "control",
            "--reaction-trace",
            str(bad),
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and p.stderr.startswith("hmvfas control: error:"), p.stderr
