"""One replay semantics: ``simulate --reaction-trace`` and ``control --reaction-trace`` give the same run for the
same trace (t = 0 at the first row, R unknown before the first known R, in a gap longer than the stale limit
and past the end of the trace), step by step; both warn when the trace is shorter than the scenario."""

from __future__ import annotations

import csv
import json
import logging
import math
import re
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


# the driver-state columns as dms writes them in frames.csv (spelled here by hand, independently of the code)
STATE_HEADER = [
    "distracted",
    "fatigue_level",
    "unresponsive",
    "unobserved",
    "eyes_off_road",
    "awareness",
    "warning_level",
    "warning_reason",
]
ATTENTIVE = ["0", "none", "0", "0", "0", "1.0", "none", ""]
ASLEEP = ["0", "sleep", "1", "0", "", "0.0", "critical", "unresponsive"]
DISTRACTED = ["1", "none", "0", "0", "1", "0.4", "pre_alert", "eyes_off_road"]
UNKNOWN = [""] * 8  # states not computed in this row


def _states_csv(path: Path) -> None:
    """25 fps from a video clock of 40 s. States empty for the first 0.2 s (R = 0.8 known), attentive with
    R = 0.8 to 1.0 s, asleep and unresponsive (R unknown) on [1.0, 3.0), attentive with R = 0.8 on [3.0, 7.0],
    no rows on (7.0, 8.0) (a dropped stretch), distracted with R = 0.2 on [8.0, 8.96] (the last row)."""
    rows = []
    for i in range(225):
        t = i * 0.04
        if 7.0 + 1e-9 < t < 8.0 - 1e-9:
            continue
        if t < 0.2 - 1e-9:
            r, st = "0.8", UNKNOWN
        elif t < 1.0 - 1e-9:
            r, st = "0.8", ATTENTIVE
        elif t < 3.0 - 1e-9:
            r, st = "", ASLEEP
        elif t < 8.0 - 1e-9:
            r, st = "0.8", ATTENTIVE
        else:
            r, st = "0.2", DISTRACTED
        rows.append([str(i), f"{40.0 + t:.2f}", r, *st])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["frame_index", "timestamp_s", "reaction_time_s", *STATE_HEADER])
        w.writerows(rows)


def test_simulate_and_control_replay_driver_states_alike(tmp_path: Path) -> None:
    """A trace with driver states: the same condition per step in both replays, by the R rule (none in the gap
    and past the end); the unresponsive stretch starts the MRM, the release comes release_s = 3 s after the
    driver is responsive again, distraction raises eta to its floor; simulate and control agree step by step."""
    from control.types import MODES

    frames = tmp_path / "frames.csv"
    _states_csv(frames)
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[sim]\nduration_s = 10.0\n")
    cfg = load_config(cfg_path)
    assert cfg.response.release_s == 3.0 and cfg.response.eta_distracted == 0.5
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames)
    assert sc.conditions is not None
    sim = run(sc, "a-ftsmc", cfg)
    assert replay_control(frames, out=tmp_path / "out", config=cfg_path) == 0
    with (tmp_path / "out" / "control_trace.csv").open(newline="") as fh:
        ctl = list(csv.DictReader(fh))
    n = len(ctl)
    assert n == 1000
    # by hand: no condition for t < 0.2 (empty states), 7.0 + 0.5 < t < 8.0 (stale gap), t >= 8.96 + 0.04
    no_cond = set(range(0, 20)) | set(range(751, 800)) | set(range(900, n))
    assert {k for k in range(n) if ctl[k]["warning_level"] == ""} == no_cond
    assert {k for k in range(n) if sc.conditions[k] is None} == no_cond
    assert {ctl[k]["warning_level"] for k in range(100, 300)} == {"critical"}
    # modes by hand: mrm from t = 1.0 (unresponsive, R unknown) until the driver was responsive 3 s (t = 3 + 3)
    expected = ["normal"] * n
    expected[100:600] = ["mrm"] * 500
    expected[751:800] = ["failsafe"] * 49  # R and states stale
    expected[900:] = ["failsafe"] * 100  # past the end
    assert [r["mode"] for r in ctl] == expected
    assert [MODES[m] for m in sim.modes[:n]] == expected
    assert [r["hazard"] for r in ctl] == ["True" if m == "mrm" else "False" for m in expected]
    assert list(sim.hazard[:n]) == [m == "mrm" for m in expected]
    # the MRM brakes: speed falls, the stop target within -2 m/s^2 reached at the 1 m/s^3 ramp
    v = [float(r["speed_mps"]) for r in ctl]
    assert v[599] < v[100] - 5.0 and all(v[k + 1] <= v[k] + 1e-12 for k in range(150, 599))
    assert min(float(r["a_applied_mps2"]) for r in ctl[100:600]) >= -2.0 - 1e-9
    # distracted on [8.0, 8.96): eta = the distraction floor 0.5 (eta_c(0.2) is far below it)
    assert {float(ctl[k]["eta"]) for k in range(800, 896)} == {0.5}
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [(t["from_mode"], t["to_mode"], t["step"], t["reason"]) for t in s["transitions"]][:3] == [
        ("start", "normal", 0, None),
        ("normal", "mrm", 100, "unresponsive driver"),
        ("mrm", "normal", 600, "driver responsive for 3 s"),
    ]
    assert s["mode_steps"] == {"normal": 1000 - 500 - 149, "mrm": 500, "failsafe": 149}
    assert [(t.from_mode, t.to_mode, round(t.t_s / DT)) for t in sim.transitions][:2] == [
        ("normal", "mrm", 100),
        ("mrm", "normal", 600),
    ]
    assert sim.transitions[1].reason == "driver responsive for 3 s"
    for k in range(n):
        assert float(ctl[k]["eta"]) == sim["eta"][k], k
        assert float(ctl[k]["gap_m"]) == sim["gap_m"][k], k
        assert float(ctl[k]["a_applied_mps2"]) == sim["a_applied_mps2"][k], k


def test_a_trace_without_states_is_schema_1(tmp_path: Path) -> None:
    """The same trace without its state columns: no conditions, R alone decides (no MRM: R unknown is fail-safe)."""
    frames = tmp_path / "frames.csv"
    _states_csv(frames)
    with frames.open(newline="") as fh:
        rows = [r[:3] for r in csv.reader(fh)]
    with frames.open("w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    cfg = load_config(None)
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames)
    assert sc.conditions is None
    sim = run(sc, "a-ftsmc", cfg)
    assert not sim.hazard.any() and set(sim.modes.tolist()) == {0, 1}  # normal and failsafe only
    assert sim.failsafe[100:300].all() and not sim.failsafe[300:700].any()
    assert sim["eta"][850] < 0.5  # eta_c(0.2): no distraction floor
    # state columns present but every cell empty: a condition of None at every step, through the response rules
    # step by step, gives the very same run as no columns at all
    with frames.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([*rows[0], *STATE_HEADER])
        w.writerows([*r, *UNKNOWN] for r in rows[1:])
    (empty,) = build_scenarios("eq62", cfg, reaction_trace=frames)
    assert empty.conditions is not None and set(empty.conditions) == {None}
    again = run(empty, "a-ftsmc", cfg)
    assert again.transitions == sim.transitions and len(sim.transitions) == 5
    for name in ("eta", "gap_m", "a_applied_mps2"):
        assert np.array_equal(again[name], sim[name])
    assert np.array_equal(again.modes, sim.modes)


@pytest.mark.parametrize(
    ("cells", "message"),
    [
        (["2", "none", "0", "0", "0", "1.0", "none", ""], "distracted = '2' is not 0 or 1"),
        (["0", "tired", "0", "0", "0", "1.0", "none", ""], "fatigue_level = 'tired' is not one of"),
        (["0", "none", "0", "0", "0", "1.5", "none", ""], "awareness = 1.5 is outside [0, 1]"),
        (["0", "none", "0", "0", "0", "1.0", "loud", ""], "warning_level = 'loud' is not one of"),
    ],
)
def test_bad_state_cells_are_one_line_errors(tmp_path: Path, cells: list[str], message: str) -> None:
    from control.csvio import read_reaction_trace
    from control.errors import ControlError

    path = tmp_path / "frames.csv"
    path.write_text(",".join(["timestamp_s", "reaction_time_s", *STATE_HEADER]) + "\n0.0,1.0," + ",".join(cells) + "\n")
    with pytest.raises(ControlError, match=f"frames.csv:2: {re.escape(message)}"):
        read_reaction_trace(path)
    path.write_text("timestamp_s,reaction_time_s,distracted,awareness\n0.0,1.0,0,1.0\n")
    with pytest.raises(ControlError, match="driver-state columns without fatigue_level, unresponsive"):
        read_reaction_trace(path)


def test_condition_columns_are_the_dms_frames_columns(tmp_path: Path) -> None:
    """control spells the state columns once (control.csvio); they are dms frames.csv's, and cells formatted as
    dms writes them read back as the DriverCondition the bridge makes of the same DriverStatus."""
    from dataclasses import replace

    from bridge.condition import driver_condition
    from control.csvio import CONDITION_COLUMNS, read_reaction_trace
    from dms.records import COLUMNS, STATUS_COLUMNS, _format
    from tests.synthetic_vision import unresponsive_status

    assert CONDITION_COLUMNS == tuple(STATE_HEADER)
    assert set(CONDITION_COLUMNS) <= set(STATUS_COLUMNS) <= set(COLUMNS)
    asleep = unresponsive_status(2.0)
    away = replace(
        asleep,
        eyes_off_road=True,
        distracted=True,
        fatigue_level="drowsy",
        unresponsive=False,
        awareness=0.25,
        warning_level="alert",
        warning_reason="eyes_off_road",
    )
    path = tmp_path / "frames.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["timestamp_s", "reaction_time_s", *CONDITION_COLUMNS])
        for i, status in enumerate((asleep, away)):
            w.writerow([str(i * 0.04), "", *(_format(n, getattr(status, n)) for n in CONDITION_COLUMNS)])
    trace = read_reaction_trace(path)
    assert trace.conditions == (driver_condition(asleep), driver_condition(away))
    assert trace.conditions[1] is not None and trace.conditions[1].eyes_on_road is False


def test_looped_trace_gives_its_states_every_cycle() -> None:
    """--loop-trace: the rows' conditions repeat with the trace (period 1 s here), none only in its stale gap."""
    from control.replay import step_conditions
    from control.types import DriverCondition

    c = DriverCondition(False, "none", False, True, None, 1.0, "none")
    tr = ReactionTrace(
        t_s=np.array([0.0, 0.2, 0.9]), r_s=np.array([1.0, 1.0, 1.0]), source="x", conditions=(c, None, c)
    )
    sched = replay_schedule(tr, np.arange(300) * DT, stale_limit_s=0.5, loop=True)
    conds = step_conditions(tr, sched)
    assert conds is not None and sched.span_s == pytest.approx(1.35)  # 0.9 + the median spacing 0.45
    # by hand, per cycle of 135 steps: row 0 on [0, 0.2), row 1 (no states) on [0.2, 0.7] and stale after
    # 0.2 + 0.5 = 0.7 until row 2 at 0.9, row 2 to the cycle's end (1.35 - 0.9 = 0.45 s, fresh)
    expected = [c if (k % 135) < 20 or (k % 135) >= 90 else None for k in range(300)]
    assert conds == expected


def test_first_estimate_start_drops_the_calibration_in_both_replays(tmp_path: Path) -> None:
    """``--trace-start first-estimate``: t = 0 at the first known R (0.4 s into the trace above). Both replays
    agree step by step, and equal the default replay of the same file with its calibration rows deleted (the
    independent expectation: that file's first row is then the first estimate)."""
    frames = tmp_path / "frames.csv"
    _frames_csv(frames)
    with frames.open(newline="") as fh:
        rows = list(csv.reader(fh))
    trimmed = tmp_path / "trimmed.csv"
    with trimmed.open("w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows([rows[0], *(r for r in rows[1:] if r[2] != "")])
    assert len(rows) - 1 - (sum(1 for r in rows[1:] if r[2] != "")) == 10  # 0.4 s at 25 fps dropped
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[sim]\nduration_s = 5.0\n")
    cfg = load_config(cfg_path)
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames, trace_start="first-estimate")
    (ref,) = build_scenarios("eq62", cfg, reaction_trace=trimmed)
    sim, sim_ref = run(sc, "a-ftsmc", cfg), run(ref, "a-ftsmc", cfg)
    assert sc.warning is not None and "covers 2.60 s" in sc.warning  # 3.00 s less the 0.4 s of calibration
    assert not sim.failsafe[0] and list(sim.failsafe) == list(sim_ref.failsafe)
    assert np.array_equal(sim["gap_m"], sim_ref["gap_m"]) and np.array_equal(sim["eta"], sim_ref["eta"])
    for name, path, start in (("a", frames, "first-estimate"), ("b", trimmed, "first-row")):
        assert replay_control(path, out=tmp_path / name, config=cfg_path, trace_start=start) == 0
    ctl = [list(csv.DictReader((tmp_path / n / "control_trace.csv").open(newline=""))) for n in ("a", "b")]
    assert len(ctl[0]) == 500
    for k in range(500):
        assert ctl[0][k]["mode"] == ctl[1][k]["mode"] == ("failsafe" if sim.failsafe[k] else "normal"), k
        assert float(ctl[0][k]["gap_m"]) == float(ctl[1][k]["gap_m"]) == sim["gap_m"][k], k


def test_unknown_trace_start_is_one_line() -> None:
    from control.errors import ControlError
    from control.replay import start_trace

    tr = ReactionTrace(t_s=np.array([0.0, 0.04]), r_s=np.array([math.nan, 1.0]), source="x")
    with pytest.raises(ControlError, match="unknown trace start 'middle'"):
        start_trace(tr, "middle")
    moved = start_trace(tr, "first-estimate")
    assert moved.t_s.tolist() == [0.0] and moved.r_s.tolist() == [1.0]
    none_known = ReactionTrace(t_s=np.array([0.0, 0.04]), r_s=np.array([math.nan, math.nan]), source="y")
    assert start_trace(none_known, "first-estimate") is none_known  # nothing to start at: the first row
