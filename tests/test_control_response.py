"""The vehicle's response to the driver states (control/response.py) and its use by the live loop: authority
floors, the minimum-risk manoeuvre (MRM), the held stop and the release, against hand-computed values and
physical invariants."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control.allocation import authority
from control.config import load_config
from control.errors import ControlError
from control.lead import constant_lead, from_speeds
from control.loop import SharedControlLoop
from control.params import ResponseParams
from control.response import (
    UNRESPONSIVE,
    ResponseTracker,
    assess_response,
    authority_floor,
    mrm_request,
    raised_authority,
)
from control.types import ControlState, DriverCondition

CFG = load_config()
P = ResponseParams()
DT = CFG.sim.dt_s
OK = DriverCondition(False, "none", False, False, True, 1.0, "none")
GONE = DriverCondition(False, "sleep", True, False, None, 0.0, "critical", "unresponsive")


def cond(**kw: object) -> DriverCondition:
    return replace(OK, **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------- authority floor


@pytest.mark.parametrize(
    ("c", "want"),
    [
        (None, (0.0, None)),
        (OK, (0.0, None)),
        (cond(warning_level="pre_alert"), (0.3, "warning pre_alert")),
        (cond(warning_level="pre_alert", distracted=True), (0.5, "distracted")),
        (cond(warning_level="alert", distracted=True), (0.6, "warning alert")),
        (cond(fatigue_level="drowsy"), (0.3, "drowsy")),
        (cond(fatigue_level="microsleep", warning_level="pre_alert"), (0.7, "microsleep")),
        (cond(fatigue_level="sleep", warning_level="alert"), (1.0, "sleep")),
        (cond(unobserved=True), (1.0, "unobserved")),
        (GONE, (1.0, "unresponsive")),
        (cond(warning_level="panic"), (1.0, "unknown warning level 'panic'")),
        (cond(fatigue_level="tired"), (1.0, "unknown fatigue level 'tired'")),
        (cond(awareness=math.nan), (1.0, "invalid awareness nan")),
        (cond(awareness=1.5), (1.0, "invalid awareness 1.5")),
    ],
)
def test_authority_floor(c: DriverCondition | None, want: tuple[float, str | None]) -> None:
    assert authority_floor(c, P) == want


def test_raised_authority_is_the_larger_of_eta_c_and_the_floor() -> None:
    eta_c = 0.5 * (1.0 + math.tanh(3.0 * (1.2 - 1.0)))  # eq 11 at R = 1.2 s: 0.7685
    assert authority(1.2, CFG.allocation) == pytest.approx(eta_c)
    assert raised_authority(eta_c, 0.6) == pytest.approx(0.76852, abs=1e-5)
    assert raised_authority(authority(0.2, CFG.allocation), 0.6) == 0.6  # eta_c(0.2) = 0.0025


def test_loop_applies_the_floor_in_normal_mode() -> None:
    loop = SharedControlLoop(constant_lead(20.0, DT, 5.0), "a-ftsmc", CFG)
    s = loop.step(0.2, None, cond(warning_level="alert", awareness=0.5))
    assert (s.mode, s.eta, s.reason, s.hazard) == ("normal", 0.6, None, False)
    s = loop.step(0.2, None, OK)
    assert s.eta == pytest.approx(authority(0.2, CFG.allocation))
    off = SharedControlLoop(constant_lead(20.0, DT, 5.0), "a-ftsmc", load_config(overrides=["response.enabled=false"]))
    assert off.step(0.2, None, cond(warning_level="alert")).eta == pytest.approx(authority(0.2, CFG.allocation))
    assert off.step(0.2, None, GONE).mode == "normal"  # disabled: the paper's system, R alone


def test_config_rejects_inconsistent_response() -> None:
    with pytest.raises(ControlError, match="eta_pre_alert <= eta_alert"):
        load_config(overrides=["response.eta_alert=0.2"])
    with pytest.raises(ControlError, match="braking limit"):
        load_config(overrides=["response.mrm_decel_mps2=7"])
    with pytest.raises(ControlError, match="response.mrm_jerk_mps3"):
        load_config(overrides=["response.mrm_jerk_mps3=0"])


# ---------------------------------------------------------------- pure mode logic


def test_mrm_request_is_jerk_limited_and_bounded() -> None:
    assert mrm_request("mrm", 0.0, 0.01, P) == pytest.approx(-0.01)  # 1 m/s^3 x 0.01 s
    assert mrm_request("mrm", -1.995, 0.01, P) == -2.0
    assert mrm_request("mrm", -2.0, 0.01, P) == -2.0
    assert mrm_request("held_stop", 0.5, 0.01, P) == -2.0
    a, n = 0.0, 0
    while a > -2.0:
        a, n = mrm_request("mrm", a, 0.01, P), n + 1
    assert n == 200  # 2 m/s^2 at 1 m/s^3: 2 s


def test_assess_response_modes() -> None:
    go = assess_response
    assert go("normal", None, 1.0, True, None, OK, 20.0, P).mode == "normal"
    assert go("normal", None, 1.0, False, None, OK, 20.0, P).mode == "failsafe"
    d = go("normal", None, 1.0, True, "estimate stale 0.62 s", OK, 20.0, P)
    assert (d.mode, d.reason) == ("failsafe", "estimate stale 0.62 s")
    assert go("normal", None, 1.0, False, None, GONE, 20.0, P).mode == "mrm"  # no valid R: still the MRM
    assert go("failsafe", None, 1.0, True, None, GONE, 20.0, P).reason == UNRESPONSIVE
    assert go("normal", None, 1.0, True, "estimate stale 0.62 s", GONE, 20.0, P).mode == "mrm"  # last known
    assert go("normal", None, 1.0, True, None, None, 20.0, P).mode == "normal"  # schema 1: R alone
    # in the MRM: a stale estimate keeps it (the safer state) and says so
    d = go("mrm", 5.0, 6.0, True, "estimate stale 0.62 s", OK, 10.0, P)
    assert (d.mode, d.reason, d.responsive_since_s) == (
        "mrm",
        "unresponsive driver; estimate stale 0.62 s: staying in mrm",
        None,
    )
    assert (
        go("mrm", None, 6.0, True, None, None, 10.0, P).reason
        == "unresponsive driver; no driver states: staying in mrm"
    )
    assert go("mrm", None, 6.0, True, None, GONE, 0.1, P).mode == "held_stop"  # at stop_speed_mps
    assert go("mrm", None, 6.0, True, None, GONE, 0.11, P).mode == "mrm"
    assert go("held_stop", None, 6.0, True, None, GONE, 0.5, P).mode == "held_stop"  # stays stopped
    # release: responsive for release_s = 3 s without a break
    d = go("held_stop", None, 10.0, True, None, OK, 0.0, P)
    assert (d.mode, d.responsive_since_s) == ("held_stop", 10.0)
    assert go("held_stop", 10.0, 12.99, True, None, OK, 0.0, P).mode == "held_stop"
    assert go("held_stop", 10.0, 13.0, True, None, OK, 0.0, P) == type(d)("normal", None, None)
    assert go("mrm", 10.0, 12.0, False, None, OK, 5.0, P).responsive_since_s is None  # a break restarts it


def test_tracker_records_transitions_with_reasons() -> None:
    tr = ResponseTracker(P, 0.01)
    tr.update(0.0, False, None, None, 20.0, 0.0, failsafe_reason="invalid reaction time -0.3")
    tr.update(0.01, True, None, OK, 20.0, 0.0)
    tr.update(0.02, True, None, GONE, 20.0, 0.4)
    assert tr.stop_target_mps2 == pytest.approx(0.39)  # starts at the applied 0.4, one jerk step down
    tr.update(0.03, True, None, OK, 0.05, -1.0)
    for k in range(300):
        tr.update(0.04 + k * 0.01, True, None, OK, 0.0, -2.0)
    assert [(round(t.t_s, 2), t.from_mode, t.to_mode, t.reason) for t in tr.transitions] == [
        (0.0, "normal", "failsafe", "invalid reaction time -0.3"),
        (0.01, "failsafe", "normal", "estimate valid again"),
        (0.02, "normal", "mrm", UNRESPONSIVE),
        (0.03, "mrm", "held_stop", "unresponsive driver; responsive again, release after 3 s"),
        (3.03, "held_stop", "normal", "driver responsive for 3 s"),
    ]
    assert tr.stop_target_mps2 is None
    assert tr.transitions[2].message == "normal -> mrm (unresponsive driver)"


# ---------------------------------------------------------------- the MRM in the live loop


def run_mrm(
    v_lead: np.ndarray, unresponsive: tuple[float, float], controller: str = "a-ftsmc"
) -> tuple[SharedControlLoop, list[ControlState]]:
    loop = SharedControlLoop(from_speeds("test", DT, v_lead), controller, CFG)
    out = []
    for k in range(v_lead.shape[0] - 1):
        t = k * DT
        gone = unresponsive[0] <= t < unresponsive[1]
        out.append(loop.step(None if gone else 0.8, None, GONE if gone else OK))  # no face: no R
    return loop, out


def test_mrm_with_a_constant_lead_stops_comfortably() -> None:
    loop, st = run_mrm(np.full(4001, 20.0), (5.0, 1e9))
    modes = [s.mode for s in st]
    assert [(round(t.t_s, 2), t.to_mode) for t in loop.transitions][0] == (5.0, "mrm")
    k0 = modes.index("mrm")
    k1 = modes.index("held_stop")
    # hand estimate of the stop: 2 s ramp to -2 m/s^2 (2 m/s lost), 18 m/s at 2 m/s^2 (9 s), the 0.3 s actuator
    # lag; the held stop starts at 0.1 m/s, 0.05 s before standstill: 5 + 2 + 9 + 0.3 - 0.05 = 16.25 s
    assert st[k1].sim_time_s == pytest.approx(16.25, abs=0.05)
    assert all(m == "held_stop" for m in modes[k1:])
    moving = st[k0 : k1 + 5]
    assert min(s.a_applied_mps2 for s in moving) >= -2.0 - 1e-12  # the stated limit
    assert min(s.a_mps2 for s in moving) >= -2.0 - 1e-12
    u = np.array([s.a_applied_mps2 for s in moving])
    assert np.max(np.abs(np.diff(u))) / DT <= 1.0 + 1e-9  # jerk-limited command
    v = np.array([s.speed_mps for s in st[k0:]])
    assert np.all(np.diff(v) <= 1e-12)  # monotone speed in the MRM
    assert st[-1].speed_mps == 0.0 and st[-1].hazard and st[-1].eta == 1.0
    assert all(s.hazard for s in st[k0:]) and not any(s.hazard for s in st[:k0])
    assert min(s.gap_m for s in st) >= CFG.idm.s0_m and not any(s.collision for s in st)
    assert st[k0].reason == UNRESPONSIVE and st[-1].reason == UNRESPONSIVE


@pytest.mark.parametrize(("brake_at_s", "lead_decel_mps2"), [(5.0, 6.0), (6.0, 5.0), (7.0, 3.0)])
def test_mrm_keeps_a_safe_gap_when_the_lead_brakes_harder(brake_at_s: float, lead_decel_mps2: float) -> None:
    t = np.arange(4001) * DT
    v_lead = np.clip(20.0 - lead_decel_mps2 * np.clip(t - brake_at_s, 0.0, None), 0.0, None)
    loop, st = run_mrm(v_lead, (5.0, 1e9))
    assert not any(s.collision for s in st)
    assert min(s.gap_m for s in st) >= CFG.idm.s0_m  # the following law still applies under the stop target
    if lead_decel_mps2 > 4.0:
        assert min(s.a_applied_mps2 for s in st) < -2.0  # it brakes harder than the MRM's own limit
    assert st[-1].mode == "held_stop" and st[-1].speed_mps == 0.0


def test_stale_estimate_keeps_the_mrm_and_release_needs_release_s() -> None:
    loop = SharedControlLoop(constant_lead(20.0, DT, 30.0), "a-ftsmc", CFG)
    for _ in range(100):
        loop.step(0.8, None, OK)
    s = loop.step(None, None, GONE)
    assert s.mode == "mrm"
    s = loop.step(0.8, "estimate stale 0.62 s", OK)
    assert (s.mode, s.reason) == ("mrm", "unresponsive driver; estimate stale 0.62 s: staying in mrm")
    states = [loop.step(0.8, None, OK) for _ in range(301)]
    t_resp = states[0].sim_time_s
    back = next(s for s in states if s.mode == "normal")
    assert back.sim_time_s == pytest.approx(t_resp + 3.0) and not back.hazard and back.reason is None
    assert loop.transitions[-1].reason == "driver responsive for 3 s"


def test_driver_only_baseline_has_no_response() -> None:
    loop, st = run_mrm(np.full(801, 20.0), (2.0, 1e9), controller="driver")
    assert {s.mode for s in st} == {"normal", "failsafe"} and not any(s.hazard for s in st)


def test_an_attentive_condition_changes_nothing() -> None:
    lead = constant_lead(20.0, DT, 10.0)
    a = SharedControlLoop(lead, "a-ftsmc", CFG)
    b = SharedControlLoop(lead, "a-ftsmc", CFG)
    for _ in range(lead.n_steps):
        sa, sb = a.step(1.2), b.step(1.2, None, OK)
        assert sa == sb  # floor 0: eta = eta_c(R) exactly, same mode, no hazard
    assert a.transitions == b.transitions == []
