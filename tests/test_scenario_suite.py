"""The driver-state scenario suite (control/suite, ``hmvfas scenarios``): the synthetic driver agrees with the dms
tracker it restates, every scenario passes, the unresponsive one ends stopped within the deceleration limit, a
wrong expectation fails, and the CLI writes its outputs without loading torch."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main
from control.config import load_config
from control.suite.catalogue import SCENARIOS, DriveScenario, Expect, Never, by_name
from control.suite.driver import DmsTimings, SyntheticDriver
from control.suite.runner import evaluate, mrm_max_decel_mps2, piecewise
from control.types import MODES
from dms.gaze import NO_GAZE, Gaze
from dms.state.attention import NeutralPoseLearner
from dms.state.config import TemporalConfig
from dms.state.driver_states import DriverStatesTracker
from dms.state.states_config import DriverStatesConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config()
DT = CFG.sim.dt_s


def test_timings_are_the_dms_defaults() -> None:
    dms = DriverStatesConfig()
    for f in dataclasses.fields(DmsTimings):
        want = TemporalConfig().long_closure_s if f.name == "long_closure_s" else getattr(dms, f.name)
        assert getattr(DmsTimings(), f.name) == pytest.approx(want), f.name


def tracker_trace(sc: DriveScenario) -> list[tuple[object, ...]]:
    """The dms tracker's states on the scenario's behaviour (gaze 40 deg off for 'away', head still)."""
    tracker = DriverStatesTracker(DriverStatesConfig(), TemporalConfig().long_closure_s)
    neutral = NeutralPoseLearner(tracker.cfg, tracker.max_gap_s)  # the temporal stage's part
    closed_since: float | None = None
    out = []
    for k in range(int(round(sc.duration_s / DT)) + 1):
        t = k * DT
        look = piecewise(sc.looks, t)
        face = look != "no_face"
        closed = look == "closed"
        closed_since = (t if closed_since is None else closed_since) if closed else None
        closed_s = 0.0 if closed_since is None else t - closed_since
        if not face:
            gaze = NO_GAZE
        else:
            yaw = 40.0 if look == "away" else 0.0
            gaze = Gaze(yaw, 0.0, yaw, 0.0, "iris")
        neutral.add(t, gaze, face and not closed)
        s, _ = tracker.update(
            t,
            k,
            valid=face,
            eye_closed=closed,
            eye_closed_s=closed_s,
            long_closure_active=closed and closed_s >= TemporalConfig().long_closure_s - 1e-9,
            perclos=0.0,
            perclos_covered_s=0.0,
            yawns_in_window=0,
            gaze=gaze,
            head_yaw_deg=0.0,
            head_pitch_deg=0.0,
            new_events=[],
            neutral=neutral.neutral,
        )
        out.append(
            (
                s.distracted,
                s.fatigue_level,
                s.unresponsive,
                s.unobserved,
                s.warning_level,
                s.warning_reason,
                None if s.eyes_off_road is None else not s.eyes_off_road,
                round(s.awareness, 9),
            )
        )
    return out


def synthetic_trace(sc: DriveScenario) -> list[tuple[object, ...]]:
    drv = SyntheticDriver()
    out = []
    for k in range(int(round(sc.duration_s / DT)) + 1):
        c = drv.step(k * DT, piecewise(sc.looks, k * DT))
        out.append(
            (
                c.distracted,
                c.fatigue_level,
                c.unresponsive,
                c.unobserved,
                c.warning_level,
                c.warning_reason,
                c.eyes_on_road,
                round(c.awareness, 9),
            )
        )
    return out


@pytest.mark.parametrize("name", ["glance_3_5s", "time_sharing", "microsleep", "sleep", "recovers", "camera_covered"])
def test_synthetic_driver_matches_the_dms_tracker(name: str) -> None:
    sc = by_name([name])[0]
    got, want = synthetic_trace(sc), tracker_trace(sc)
    bad = [(k * DT, g, w) for k, (g, w) in enumerate(zip(got, want, strict=True)) if g != w]
    assert bad[:3] == []


def test_every_scenario_passes() -> None:
    results = [evaluate(sc, CFG) for sc in SCENARIOS]
    failed = {r.scenario.name: [c for c in r.checks if not c.passed] for r in results if not r.passed}
    assert failed == {}
    assert len(results) >= 10


def test_unresponsive_driver_ends_stopped_with_hazard_within_the_limit() -> None:
    res = evaluate(by_name(["unresponsive"])[0], CFG)
    tl = res.timeline
    assert not tl.collision and float(tl.gap_m.min()) >= CFG.idm.s0_m
    assert tl.speed_mps[-1] == 0.0 and bool(tl.hazard[-1]) and MODES[int(tl.mode[-1])] == "held_stop"
    assert mrm_max_decel_mps2(tl) <= CFG.response.mrm_decel_mps2 + 1e-9
    assert mrm_max_decel_mps2(tl) == pytest.approx(2.0, abs=1e-6)  # it does reach the stated limit
    k = int(round(16.0 / DT))
    k_brake = k + int(np.flatnonzero(tl.a_mps2[k:] <= 0.0)[0])  # the actuator's lag: a few steps of a > 0 left
    assert k_brake - k < 10 and float(tl.speed_mps[k:k_brake].max() - tl.speed_mps[k]) < 1e-4
    assert np.all(np.diff(tl.speed_mps[k_brake:]) <= 1e-12)  # then speed monotone in the MRM, constant lead
    assert [(round(t.t_s, 2), t.to_mode) for t in res.transitions] == [(16.0, "mrm"), (27.25, "held_stop")]


def test_a_lead_that_stops_makes_the_mrm_brake_harder_than_its_own_limit() -> None:
    res = evaluate(by_name(["unresponsive_lead_stops"])[0], CFG)
    assert res.passed
    assert mrm_max_decel_mps2(res.timeline) > CFG.response.mrm_decel_mps2 + 1.0  # the following law's braking
    assert float(res.timeline.gap_m.min()) >= CFG.idm.s0_m


def test_a_wrong_expectation_fails() -> None:
    sc = by_name(["unresponsive"])[0]
    early = dataclasses.replace(sc, expects=(Expect("mode", "mrm", 15.0),), nevers=(Never("warning", "alert"),))
    res = evaluate(early, CFG)
    assert [c.passed for c in res.checks[:2]] == [False, False]
    assert res.checks[0].detail == "first at 16.00 s" and res.checks[1].detail == "at 13.00 s"
    strict = dataclasses.replace(sc, name="strict")
    res2 = evaluate(strict, load_config(overrides=["response.mrm_decel_mps2=1.0"]))
    assert not res2.passed  # a gentler MRM stops later than the deadline computed for 2 m/s^2
    with pytest.raises(ValueError, match="unknown scenario 'moon'"):
        by_name(["moon"])


def test_cli_run_writes_table_json_and_timelines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["scenarios", "run", "unresponsive", "--json", "--out", str(tmp_path)])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["passed"], data["failed"]) == (1, 0)
    unr = data["scenarios"][0]
    assert unr["end_mode"] == "held_stop" and unr["end_hazard"] and unr["end_speed_mps"] == 0.0
    assert unr["transitions"][0] == {"t_s": 16.0, "from": "normal", "to": "mrm", "reason": "unresponsive driver"}
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    provenance = on_disk.pop("provenance")  # the file also says what produced it
    assert on_disk == data and provenance["command"] == "scenarios run" and provenance["inputs"] == []
    assert "1/1 scenarios passed" in (tmp_path / "table.txt").read_text()
    assert (tmp_path / "unresponsive.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_cli_list_and_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios", "list", "--json"]) == 0
    names = [s["name"] for s in json.loads(capsys.readouterr().out)]
    assert names == [s.name for s in SCENARIOS]
    assert main(["scenarios", "run", "moon"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmvfas scenarios: error: unknown scenario 'moon'")
    assert main(["scenarios", "run", "sleep", "--controller", "driver"]) == 2
    rc = main(["scenarios", "run", "unresponsive", "--set", "response.mrm_decel_mps2=1.0"])
    assert rc == 1  # a failing scenario is exit status 1
    assert "FAILED unresponsive: mode held_stop by 27.5 s" in capsys.readouterr().out


def test_scenarios_command_does_not_load_torch() -> None:
    code = (
        "import sys; from bridge.cli import main; rc = main(['scenarios', 'run', 'glance_3_5s']); "
        "assert 'torch' not in sys.modules, 'torch loaded'; sys.exit(rc)"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "1/1 scenarios passed" in r.stdout
