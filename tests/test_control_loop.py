"""Live step-wise loop (SharedControlLoop), fail-safe and the watchdog."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import load_config
from control.errors import ControlError
from control.idm import idm_accel
from control.lead import constant_lead, eq62_lead
from control.loop import SharedControlLoop
from control.scenarios import constant_scenario
from control.simulate import run, trace_metrics
from control.types import ControlState
from control.watchdog import Watchdog, assess, describe

CFG = load_config()


def test_live_loop_equals_offline_run() -> None:
    lead = eq62_lead()
    loop = SharedControlLoop("eq62", "a-ftsmc", CFG)
    states = [loop.step(1.2) for _ in range(lead.n_steps)]
    tr = run(constant_scenario(lead, 1.2), "a-ftsmc", CFG)
    assert np.array_equal([s.gap_m for s in states], tr["gap_m"])
    assert np.array_equal([s.a_applied_mps2 for s in states], tr["a_applied_mps2"])
    assert np.array_equal([s.a_machine_mps2 for s in states], tr["a_machine_mps2"])
    assert states[-1].gains == pytest.approx(tuple(tr.gains[-1]))
    assert all(s.mode == "normal" and s.reason is None and s.reaction_time_s == 1.2 for s in states)
    m_live, m_off = loop.metrics(), trace_metrics(tr, lead)
    assert m_live.max_abs_e1_m == m_off.max_abs_e1_m and m_live.rms_jerk_mps3 == m_off.rms_jerk_mps3
    assert m_live.stabilisation_time_e1_s == m_off.stabilisation_time_e1_s


@pytest.mark.parametrize(
    ("r", "reason"),
    [
        (None, "reaction time unknown"),
        (math.nan, "reaction time unknown"),
        (-0.3, "invalid reaction time -0.3"),
    ],
)
def test_unknown_reaction_time_is_failsafe(r: float | None, reason: str) -> None:
    loop = SharedControlLoop("eq62", "a-ftsmc", CFG)
    state = loop.step(r)
    assert isinstance(state, ControlState)
    assert state.mode == "failsafe" and state.reason == reason
    assert state.eta == 1.0 and state.reaction_time_s is None
    given = loop.step(0.5, reason="estimate stale 0.62 s")
    assert given.mode == "failsafe" and given.reason == "estimate stale 0.62 s" and given.eta == 1.0


def test_failsafe_driver_uses_conservative_delay_not_last_good_value() -> None:
    loop = SharedControlLoop("eq62", "pid", CFG)
    states = [loop.step(0.2) for _ in range(2100)]  # lead braking starts at 20 s
    states += [loop.step(None) for _ in range(300)]
    k = 2300
    past = states[k - 200]  # failsafe.reaction_time_s = 2.0 s = 200 steps
    want = min(max(idm_accel(past.speed_mps, past.lead_speed_mps, past.gap_m, CFG.idm), -6.0), 3.0)
    assert states[k].a_driver_mps2 == pytest.approx(want, abs=1e-12)
    recent = states[k - 20]  # what the last good R = 0.2 s would have given
    other = min(max(idm_accel(recent.speed_mps, recent.lead_speed_mps, recent.gap_m, CFG.idm), -6.0), 3.0)
    assert abs(other - want) > 1e-3
    assert all(s.eta == 1.0 for s in states[2100:])


def test_loop_stops_at_collision_and_runs_past_profile_end() -> None:
    loop = SharedControlLoop("eq62", "driver", CFG)
    state = loop.step(2.0)
    while not state.collision:
        state = loop.step(2.0)
    assert loop.finished and state.sim_time_s == pytest.approx(27.43)
    assert loop.step(2.0) is state
    assert loop.metrics().collision
    short = SharedControlLoop(constant_lead(15.0, CFG.sim.dt_s, 1.0), "a-ftsmc", CFG)
    for _ in range(300):
        s = short.step(1.0)
    assert s.sim_time_s == pytest.approx(2.99) and s.lead_speed_mps == 15.0 and not s.collision
    with pytest.raises(ControlError):
        SharedControlLoop("moon", "a-ftsmc", CFG)
    with pytest.raises(ControlError):
        SharedControlLoop("eq62", "mpc", CFG)


def test_watchdog_modes_and_transitions() -> None:
    wd = Watchdog(stale_limit_s=0.5)
    assert wd.evaluate(0.0, None, None, True) == ("failsafe", "no valid estimate yet")
    assert wd.last_transition is None  # starts in fail-safe
    assert wd.evaluate(1.0, 0.95, 0.8, True) == ("normal", None)
    assert (
        wd.last_transition is not None
        and describe(wd.last_transition) == "left fail-safe: estimate valid again"
        and wd.last_transition.message == "failsafe -> normal"
    )
    assert wd.evaluate(1.3, 0.95, 0.8, True) == ("normal", None) and wd.last_transition is None
    mode, reason = wd.evaluate(1.57, 0.95, 0.8, True)
    assert (mode, reason) == ("failsafe", "estimate stale 0.62 s")
    assert (
        wd.last_transition is not None
        and describe(wd.last_transition) == "entered fail-safe: estimate stale 0.62 s"
        and wd.last_transition.message == "normal -> failsafe (estimate stale 0.62 s)"
    )
    assert wd.evaluate(1.6, 1.59, 0.8, False) == ("failsafe", "vision process not alive")
    assert wd.last_transition is None
    assert assess(2.0, 1.9, math.nan, True, 0.5) == ("failsafe", "reaction time unknown")
    assert assess(2.0, 1.9, -1.0, True, 0.5) == ("failsafe", "reaction time unknown")
    assert assess(2.0, 1.5, 0.3, True, 0.5) == ("normal", None)  # exactly at the limit is still fresh
    assert [t.to_mode for t in wd.transitions] == ["normal", "failsafe"]
    with pytest.raises(ControlError):
        Watchdog(stale_limit_s=-1.0)


def test_loop_without_record_keeps_no_log() -> None:
    a = SharedControlLoop("eq62", "pid", CFG, record=False)
    b = SharedControlLoop("eq62", "pid", CFG)
    for _ in range(500):
        sa, sb = a.step(1.0), b.step(1.0)
    assert sa == sb
    with pytest.raises(ControlError, match="record=True"):
        a.metrics()
