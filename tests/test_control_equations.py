"""Unit tests of each control equation against hand computations, plus hypothesis properties."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.allocation import authority, authority_array, km_of
from control.config import config_to_toml, load_config
from control.controllers import NullController, Pid, SlidingMode, sat, sgn
from control.delay import DelayBuffer, delay_steps
from control.engine import Engine, resolve_reaction
from control.hinf import A_MAT, B1_VEC, B2_VEC, design, solve_game_riccati
from control.idm import idm_accel, idm_desired_gap, idm_equilibrium_gap
from control.lead import eq62_lead
from control.params import AllocationParams, ControlConfig, HinfParams, IdmParams, PidParams, eta_jumps
from control.scenarios import sudden_reaction

ALLOC = AllocationParams()
IDM = IdmParams()


# --- eq 11 / D14
@pytest.mark.parametrize(
    ("r", "expected"),
    # 0.5 (1 + tanh(3 (R - 1))), evaluated by hand: tanh(-2.4) = -0.98367, tanh(-1.5) = -0.90515,
    # tanh(0.6) = 0.53705, tanh(1.5) = 0.90515, tanh(3) = 0.99505
    [(0.2, 0.008163), (0.5, 0.047426), (1.2, 0.768525), (1.5, 0.952574), (2.0, 0.997527)],
)
def test_eta_values_of_d14(r: float, expected: float) -> None:
    assert authority(r, ALLOC) == pytest.approx(expected, abs=2e-6)


def test_eta_branches_and_jumps() -> None:
    assert authority(0.0999, ALLOC) == 0.0
    assert authority(2.0001, ALLOC) == 1.0
    j_min, j_max = eta_jumps(ALLOC)
    assert j_min == pytest.approx(0.5 * (1 + math.tanh(-2.7)))  # 0.45 % at Rmin (spec D14)
    assert j_min == pytest.approx(0.0045, abs=1e-4)
    assert j_max == pytest.approx(0.0025, abs=1e-4)
    r = np.linspace(0, 3, 301)
    assert np.allclose(authority_array(r, ALLOC), [authority(x, ALLOC) for x in r], atol=1e-15)
    assert km_of(0.01, ALLOC) == 0.05 and km_of(0.7, ALLOC) == 0.7


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_eta_monotone_bounded(r1: float, r2: float) -> None:
    lo, hi = min(r1, r2), max(r1, r2)
    e_lo, e_hi = authority(lo, ALLOC), authority(hi, ALLOC)
    assert 0.0 <= e_lo <= e_hi <= 1.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 4.0), st.floats(0.0, 0.05))
def test_eta_continuous_within_tolerance(r: float, h: float) -> None:
    # Lipschitz constant of k1 (1 + tanh(k2 x)) is k1 k2; plus at most the jump at Rmin or Rmax (< 0.5 %)
    jump = max(eta_jumps(ALLOC))
    assert abs(authority(r + h, ALLOC) - authority(r, ALLOC)) <= ALLOC.k1 * ALLOC.k2 * h + jump + 1e-12


# --- IDM eq 3-6
def test_idm_hand_computation() -> None:
    # v = 20, vL = 18, s = 30: s* = 3 + 20*1.5 + 20*2/(2 sqrt(3*1.5)) = 33 + 9.428090 = 42.428090
    assert idm_desired_gap(20.0, 18.0, IDM) == pytest.approx(42.428090, abs=1e-6)
    # a = 3 (1 - (20/35)^4 - (42.428090/30)^2) = 3 (1 - 0.106622 - 2.000159) = -3.320343
    assert idm_accel(20.0, 18.0, 30.0, IDM) == pytest.approx(-3.320343, abs=1e-5)
    # s* is floored at s0 when closing fast negative: v = 2, vL = 20 -> dynamic term negative
    assert idm_desired_gap(2.0, 20.0, IDM) == 3.0
    # gap floor s_min = 0.1 m: s = -1 behaves like 0.1
    assert idm_accel(5.0, 5.0, -1.0, IDM) == idm_accel(5.0, 5.0, 0.1, IDM)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 34.0))
def test_idm_equilibrium_gap(v: float) -> None:
    s_eq = idm_equilibrium_gap(v, IDM)
    assert s_eq >= IDM.s0_m + IDM.time_gap_s * v
    assert idm_accel(v, v, s_eq, IDM) == pytest.approx(0.0, abs=1e-9)


# --- D15 delay buffer
def test_delay_index_rounding_and_clamp() -> None:
    assert delay_steps(1.2, 0.01, 10_000) == 120
    assert delay_steps(1.2, 0.01, 50) == 50  # clamped to the history
    assert delay_steps(0.004, 0.01, 5) == 0
    assert delay_steps(0.016, 0.01, 5) == 2


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=1, max_size=60), st.integers(1, 20), st.integers(0, 80))
def test_delay_buffer_returns_state_d_steps_back(values: list[float], cap: int, d: int) -> None:
    buf = DelayBuffer(cap)
    for i, x in enumerate(values):
        buf.push(x, x + 1.0, float(i))
    count = min(len(values), cap)
    assert buf.available == count - 1
    want = len(values) - 1 - min(d, count - 1)
    v, vl, s = buf.get(d)
    assert (v, vl, s) == (values[want], values[want] + 1.0, float(want))


# --- controllers (2b)
def test_sign_and_sat() -> None:
    assert sgn(0.0) == 0.0 and sgn(-2.0) == -1.0 and sgn(3.0) == 1.0
    assert sat(0.15, 0.3) == pytest.approx(0.5) and sat(0.3, 0.3) == 1.0 and sat(-7.0, 0.3) == -1.0


def test_aftsmc_first_two_steps_by_hand() -> None:
    cfg = ControlConfig()
    ctl = SlidingMode(cfg, "a-ftsmc", smooth=True, ism=True)
    # E1 = 0.4, E2 = 0.5 < eps -> q = 1.5; psi = 0.4 + 1.5 * 0.5^1.5 = 0.930330 -> sat = 1; A(0) = 1 + 2 = 3
    # h_n = -(psi + 3 + 0.5^0.5 / (1.5 * 1.5)) / 0.77 = -(0.930330 + 3 + 0.314270) / 0.77 = -5.512468
    # ISM first call: c0 = E2 = 0.5, sigma = 0, so h_a = 0
    w0 = ctl.command(0.0, 0.4, 0.5, 0.77, hold=False)
    assert w0 == pytest.approx(-5.512468, abs=1e-6)
    # z += dt (-Km h_n) = 0.01 * 4.2446 = 0.042446; xi unchanged (|sigma| = 0 < phi and xi > floors)
    assert ctl.gains() == pytest.approx((0.1, 0.01, 0.05))
    # second call, t = 0.01: ex = exp(-0.02) = 0.980199; sigma = 0.5 + 0.042446 - 0.490099 = 0.052347
    # Gamma = 2 * 0.980199 * 0.5 = 0.980199; sat(sigma) = 0.174490
    # h_a = -(sigma + 0.5 sqrt(sigma) sat + Gamma sat + (0.1 + 0.01*0.4 + 0.05*0.5) sat) / 0.77
    sigma = 0.5 + 0.01 * 0.77 * 5.512468 - math.exp(-0.02) * 0.5
    ss = sigma / 0.3
    ha = (
        -(sigma + 0.5 * math.sqrt(sigma) * ss + 2 * math.exp(-0.02) * 0.5 * ss + (0.1 + 0.004 + 0.025) * ss)
        / 0.77
    )
    hn = -(0.930330 + (1 + 2 * math.exp(-0.005)) + 0.314270) / 0.77
    assert ctl.command(0.01, 0.4, 0.5, 0.77, hold=False) == pytest.approx(ha + hn, abs=1e-5)
    # xi update with sigma < phi: xi_k > floor -> decreases by dt k_k |sigma| reg_k
    assert ctl.gains()[0] == pytest.approx(0.1 - 0.01 * 0.5 * sigma * 1.0, abs=1e-9)


def test_aftsmc_hold_is_bumpless_and_frozen() -> None:
    cfg = ControlConfig()
    ctl = SlidingMode(cfg, "a-ftsmc", smooth=True, ism=True)
    ctl.command(0.0, 0.2, 0.3, 0.5, hold=False)
    ctl.command(0.01, 0.25, 0.6, 0.5, hold=False)
    g = ctl.gains()
    sigma_before = ctl._sigma_last
    for k in range(2, 50):
        ctl.command(k * 0.01, 1.0 + k, -0.4 * k, 0.05, hold=True)
        assert ctl._sigma_last == pytest.approx(sigma_before, abs=1e-12)
    assert ctl.gains() == g


def test_ftsmc_uses_sign_and_pid_by_hand() -> None:
    cfg = ControlConfig()
    ftsmc = SlidingMode(cfg, "ftsmc", smooth=False, ism=False)
    # E1 = 0.01, E2 = 0: psi = 0.01 -> sgn = 1 (sat would give 0.0333); A(0) = 3; eq term 0
    assert ftsmc.command(0.0, 0.01, 0.0, 1.0, False) == pytest.approx(-(0.01 + 3.0))
    pid = Pid(cfg)
    assert pid.command(0.0, 1.0, 0.5, 0.5, False) == pytest.approx(-(0.6 + 0.8) / 0.5)
    assert pid.command(0.01, 1.0, 0.5, 0.5, False) == pytest.approx(-(0.6 + 0.05 * 0.01 + 0.8) / 0.5)
    assert pid.command(0.02, 1.0, 0.5, 0.5, True) == pytest.approx(-(0.6 + 0.05 * 0.02 + 0.8) / 0.5)
    assert pid.command(0.03, 1.0, 0.5, 0.5, False) == pytest.approx(-(0.6 + 0.05 * 0.02 + 0.8) / 0.5)


# --- H-infinity
def test_hinf_bisection_and_gain() -> None:
    d = design(HinfParams())
    assert d.g_min == pytest.approx(1.0, rel=1e-6)  # B1 = B2, r = 1: the minimum attenuation is 1
    assert d.g == pytest.approx(1.5, rel=1e-6)
    assert d.gain == pytest.approx((0.300, 1.624, 2.598), abs=1e-3)
    p = solve_game_riccati(d.g, (0.05, 0.6, 0.5), 1.0)
    assert p is not None
    # the game ARE residual, computed independently with numpy
    m = B2_VEC @ B2_VEC.T - B1_VEC @ B1_VEC.T / d.g**2
    res = A_MAT.T @ p + p @ A_MAT + np.diag([0.05, 0.6, 0.5]) - p @ m @ p
    assert np.abs(res).max() < 1e-9
    assert solve_game_riccati(0.9, (0.05, 0.6, 0.5), 1.0) is None


# --- plant step (section 2, 2c)
def test_engine_first_step_by_hand() -> None:
    cfg = ControlConfig()
    eng = Engine(cfg, NullController(), 20.0)
    out = eng.step(0.2, 0.0, 20.0, 0.0)
    # s = 33 = s*, ratio 1: a_drv = 3 (1 - (20/35)^4 - 1) = -0.319866
    assert out.a_driver_mps2 == pytest.approx(-0.319866, abs=1e-6)
    assert out.gap_m == 33.0 and out.e1_m == 0.0 and out.e2_mps == 0.0
    assert eng.a == pytest.approx(0.01 * -0.319866 / 0.3, abs=1e-7)
    assert eng.v == 20.0 and eng.s == 33.0


def test_resolve_reaction_failsafe() -> None:
    cfg = ControlConfig()
    assert resolve_reaction(None, cfg, False) == (2.0, 1.0, True)
    assert resolve_reaction(math.nan, cfg, False) == (2.0, 1.0, True)
    assert resolve_reaction(-0.1, cfg, False) == (2.0, 1.0, True)
    assert resolve_reaction(1.2, cfg, True) == (1.2, 0.0, False)


# --- scenarios (D16, 2c)
def test_eq62_lead_and_sudden_profile() -> None:
    lead = eq62_lead()
    assert np.allclose(lead.manoeuvres(), [(20, 26), (36, 42), (60, 65), (76, 83.2)], atol=1e-9)
    assert lead.v_mps[2600] == pytest.approx(2.0) and lead.v_mps[4200] == pytest.approx(17.0)
    assert lead.v_mps.min() == pytest.approx(2.0) and lead.v_mps.max() == 20.0
    assert sudden_reaction(39.99) == 0.2 and sudden_reaction(45.0) == pytest.approx(1.1)
    assert sudden_reaction(50.0) == 2.0


# --- configuration
def test_print_config_is_the_loaded_defaults_with_units() -> None:
    """The defaults live once (the dataclasses); --print-config renders them as TOML that loads back."""
    text = config_to_toml(ControlConfig())
    data = tomllib.loads(text)
    assert data["sim"]["dt_s"] == 0.01 and data["aftsmc"]["rate"] == [0.5, 0.05, 0.2]
    assert set(data["failsafe"]) == {"reaction_time_s"}  # the staleness limit is the bridge's ([bridge])
    assert "[s] (0, 1]" in text.split("dt_s = 0.01", 1)[1].splitlines()[0]
    assert load_config(overrides=data) == ControlConfig()
    assert load_config(overrides={"pid": {"kp": 0.9}}).pid == PidParams(kp=0.9)
