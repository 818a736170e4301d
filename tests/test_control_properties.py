"""The properties listed at the top of control-spec.md, shown on full 100 s runs."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from control.config import load_config
from control.metrics import RunMetrics
from control.params import ControlConfig
from control.scenarios import Scenario, build_scenarios, constant_scenario, sudden_scenario
from control.simulate import Trace, run_with_metrics

CFG = load_config()
BLENDED = ("a-ftsmc", "ftsmc", "pid", "hinf")


@cache
def _scenario(label: str) -> Scenario:
    if label == "sudden":
        return sudden_scenario(CFG)
    return build_scenarios("eq62", CFG, [float(label)])[0]


@cache
def result(controller: str, label: str) -> tuple[Trace, RunMetrics]:
    return run_with_metrics(_scenario(label), controller, CFG)


def test_driver_alone_smooth_at_0_1() -> None:
    tr, m = result("driver", "0.1")
    assert not m.collision and m.oscillations == 0
    assert m.min_gap_m > 5.0


@pytest.mark.parametrize("r", ["0.5", "1.2"])
def test_driver_alone_oscillatory(r: str) -> None:
    _, m = result("driver", r)
    assert not m.collision
    assert m.oscillations >= 2  # >= 2 acceleration reversals after a manoeuvre


@pytest.mark.parametrize("r", ["1.5", "2.0", "sudden"])
def test_driver_alone_collides(r: str) -> None:
    tr, m = result("driver", r)
    assert m.collision and m.collision_time_s is not None
    assert tr["gap_m"][-1] <= 0.0 and np.all(tr["gap_m"][:-1] > 0.0)  # stops at the first gap <= 0
    assert m.settled_abs_e1_m is None


@pytest.mark.parametrize("r", ["0.2", "1.2", "2.0", "sudden"])
@pytest.mark.parametrize("controller", BLENDED)
def test_blended_controllers_collision_free(controller: str, r: str) -> None:
    _, m = result(controller, r)
    assert not m.collision
    assert m.min_gap_m > 5.0


@pytest.mark.parametrize("controller", (*BLENDED, "a-ftsmc-no-ism"))
def test_below_rmin_identical_to_driver(controller: str) -> None:
    sc = constant_scenario(_scenario("0.1").lead, 0.05)
    drv, _ = run_with_metrics(sc, "driver", CFG)
    tr, _ = run_with_metrics(sc, controller, CFG)
    assert np.array_equal(tr["eta"], np.zeros(tr.n))
    for name in ("gap_m", "speed_mps", "a_mps2", "a_applied_mps2"):
        assert np.array_equal(tr[name], drv[name]), name


@pytest.mark.parametrize("label", ["1.2", "sudden"])
@pytest.mark.parametrize("controller", BLENDED)
def test_error_model_exact_where_nothing_saturates(controller: str, label: str) -> None:
    tr, _ = result(controller, label)
    e2m = -tr["e2_mps"]  # mirrored E2 = v + T a - vL
    de2 = np.diff(e2m) / CFG.sim.dt_s
    predicted = tr["chi_e"] + tr["eta"] * tr["w_mps2"]
    veh = CFG.vehicle
    blend = (1 - tr["eta"]) * tr["a_driver_mps2"] + tr["eta"] * tr["a_machine_mps2"]
    free = (
        (tr["saturated"] == 0)
        & (blend > veh.a_min_mps2)
        & (blend < veh.a_max_mps2)
        & (tr["speed_mps"] + CFG.sim.dt_s * tr["a_mps2"] > 0)
    )[:-1]
    assert free.sum() > 0.5 * free.size
    residual = np.abs(de2 - predicted[:-1])[free]
    assert residual.max() < 1e-10  # round-off of a difference quotient over dt = 0.01


def _u_total_variation(tr: Trace) -> float:
    return float(np.abs(np.diff(tr["a_applied_mps2"])).sum())


@pytest.mark.parametrize("r", ["1.2", "1.5", "2.0"])
def test_aftsmc_smallest_distance_error_and_jerk(r: str) -> None:
    ms = {c: result(c, r)[1] for c in BLENDED}
    a = ms["a-ftsmc"]
    for c in ("ftsmc", "pid", "hinf"):
        assert a.max_abs_e1_m < ms[c].max_abs_e1_m, c
        assert a.rms_jerk_mps3 < ms[c].rms_jerk_mps3, c


@pytest.mark.parametrize("r", ["1.2", "2.0"])
def test_ftsmc_chatters(r: str) -> None:
    # the sign switch makes the command jump by 2 A(t) alpha1 / Km when psi crosses 0
    tv = {c: _u_total_variation(result(c, r)[0]) for c in BLENDED}
    for c in ("a-ftsmc", "pid", "hinf"):
        assert tv["ftsmc"] > 20.0 * tv[c], (c, tv)


@pytest.mark.parametrize("r", ["1.2", "2.0", "sudden"])
def test_aftsmc_stabilises_fastest(r: str) -> None:
    ms = {c: result(c, r)[1] for c in BLENDED}
    a = ms["a-ftsmc"]
    for c in ("ftsmc", "pid", "hinf"):
        assert a.mean_ts_e1_s < ms[c].mean_ts_e1_s, c
        assert a.mean_ts_accel_s < ms[c].mean_ts_accel_s, c


@pytest.mark.parametrize("r", ["1.2", "2.0"])
def test_ablation_without_ism_distance_error_grows(r: str) -> None:
    _, full = result("a-ftsmc", r)
    _, ablated = result("a-ftsmc-no-ism", r)
    assert ablated.max_abs_e1_m > 2.0 * full.max_abs_e1_m
    assert ablated.mean_ts_e1_s > full.mean_ts_e1_s
    assert ablated.final_adaptive_gains is None


def test_anti_windup_freezes_gains_while_eta_below_floor() -> None:
    _, m = result("a-ftsmc", "0.2")  # eta(0.2) = 0.008 < eta_floor for the whole run
    assert m.final_adaptive_gains == pytest.approx(list(CFG.aftsmc.xi_init))


def test_unbounded_request_option_changes_only_the_limit() -> None:
    cfg = ControlConfig(vehicle=CFG.vehicle.__class__(limit_request=False))
    tr, m = run_with_metrics(_scenario("2.0"), "a-ftsmc", cfg)
    assert not m.collision
    u = tr["a_applied_mps2"]
    assert np.all(u <= CFG.vehicle.a_max_mps2) and np.all(u >= CFG.vehicle.a_min_mps2)


def test_literal_paper_surface_leaves_a_gap_offset() -> None:
    # D7: with psi = E2 + beta |E2|^q sgn(E2), e1 is not controlled; FTSMC settles about 1.7 m off
    cfg = load_config(overrides={"ftsmc": {"literal_surface": True}})
    _, lit = run_with_metrics(_scenario("1.2"), "ftsmc", cfg)
    _, ref = result("ftsmc", "1.2")
    assert lit.settled_abs_e1_m is not None and ref.settled_abs_e1_m is not None
    assert 1.5 < lit.settled_abs_e1_m < 2.0
    assert lit.settled_abs_e1_m > 10 * ref.settled_abs_e1_m
    assert not lit.collision


def test_fixed_gain_hinf_variant_differs_only_below_full_authority() -> None:
    cfg = load_config(overrides={"hinf": {"fixed_gain": True}})
    fixed_12, _ = run_with_metrics(_scenario("1.2"), "hinf", cfg)
    fair_12, _ = result("hinf", "1.2")
    assert not np.allclose(fixed_12["gap_m"], fair_12["gap_m"], atol=1e-3)
    # at R > Rmax, eta = 1 = Km: the two designs coincide exactly
    sc = constant_scenario(_scenario("2.0").lead, 2.5)
    a, _ = run_with_metrics(sc, "hinf", cfg)
    b, _ = run_with_metrics(sc, "hinf", CFG)
    assert np.array_equal(a["gap_m"], b["gap_m"])
