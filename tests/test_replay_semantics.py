"""One replay semantics: ``simulate --reaction-trace`` and ``control --reaction-trace`` give the same run for the
same trace (t = 0 at the first row, R unknown before the first known R, in a gap longer than the stale limit
and past the end of the trace), step by step; both warn when the trace is shorter than the scenario."""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from bridge.controller_main import replay_control
from bridge.settings import BridgeSection
from control.config import load_config
from control.csvio import ReactionTrace
from control.replay import DEFAULT_STALE_LIMIT_S, replay_schedule
from control.scenarios import build_scenarios
from control.simulate import run

DT = 0.01


def _frames_csv(path: Path) -> None:
    """25 fps from a video clock of 12 s: R unknown for the first 0.4 s (calibrating), R = 1.2 to 1.0 s, no rows
    at all on (1.0, 1.8) s (a dropped stretch: stale after 0.5 s), R = 0.6 from 1.8 s to the last row at 2.96 s."""
    rows = []
    for i in range(75):
        t_rel = i * 0.04
        if 1.0 + 1e-9 < t_rel < 1.8 - 1e-9:
            continue
        r = "" if t_rel < 0.4 - 1e-9 else ("1.2" if t_rel <= 1.0 + 1e-9 else "0.6")
        rows.append((i, f"{12.0 + t_rel:.2f}", r))
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["frame_index", "timestamp_s", "reaction_time_s"])
        w.writerows(rows)


def _hand_failsafe(n: int) -> set[int]:
    """Fail-safe steps by hand: t < 0.4 (no R yet), 1.0 + 0.5 < t < 1.8 (stale), t >= 2.96 + 0.04 (past the end)."""
    return set(range(0, 40)) | set(range(151, 180)) | set(range(300, n))


def test_default_stale_limits_agree() -> None:
    assert BridgeSection().stale_limit_s == DEFAULT_STALE_LIMIT_S


def test_simulate_and_control_replays_agree_step_by_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    frames = tmp_path / "frames.csv"
    _frames_csv(frames)
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[sim]\nduration_s = 5.0\n")
    cfg = load_config(cfg_path)
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames)
    sim = run(sc, "a-ftsmc", cfg)
    assert sc.warning is not None and "covers 3.00 s" in sc.warning
    with caplog.at_level(logging.WARNING, logger="hmvfas.controller"):
        assert replay_control(frames, out=tmp_path / "out", config=cfg_path) == 0
    assert any("covers 3.00 s" in r.getMessage() for r in caplog.records)
    with (tmp_path / "out" / "control_trace.csv").open(newline="") as fh:
        ctl = list(csv.DictReader(fh))
    n = len(ctl)
    assert n == 500 and sim.n == 501  # control runs duration / dt steps, simulate also the step at t = 5 s
    assert {k for k in range(n) if ctl[k]["mode"] == "failsafe"} == _hand_failsafe(n)
    assert {k for k in range(n) if sim.failsafe[k]} == _hand_failsafe(n)
    for k in range(n):
        assert float(ctl[k]["sim_time_s"]) == sim["sim_time_s"][k]
        assert float(ctl[k]["eta"]) == sim["eta"][k], k
        assert float(ctl[k]["gap_m"]) == sim["gap_m"][k], k
        r_ctl = ctl[k]["reaction_time_s"]
        assert (r_ctl == "") == math.isnan(sim.reported_r_s[k])
        if r_ctl:
            assert float(r_ctl) == sim.reported_r_s[k]


def test_schedule_loop_and_single_row() -> None:
    frames_t = np.array([0.0, 0.5])
    tr = ReactionTrace(t_s=frames_t, r_s=np.array([0.8, math.nan]), source="x")
    times = np.arange(400) * DT
    looped = replay_schedule(tr, times, loop=True)
    # span 1 s; the known row at the start of each cycle holds 0.5 s, the unknown row the other half
    assert not looped.ended.any()
    known = np.isfinite(looped.reaction_s)
    assert [bool(known[k]) for k in (0, 49, 50, 99, 100, 149, 150)] == [True] * 2 + [False] * 2 + [True] * 2 + [False]
    one = replay_schedule(ReactionTrace(np.array([0.0]), np.array([1.0]), "y"), times, stale_limit_s=0.5)
    assert one.span_s == 0.5 and np.isfinite(one.reaction_s[:50]).all() and np.isnan(one.reaction_s[50:]).all()
