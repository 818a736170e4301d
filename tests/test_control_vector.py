"""The vectorised batch agrees with the scalar step; sweeps and the collision boundary R*."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import apply_overrides, load_config
from control.lead import eq62_lead
from control.scenarios import constant_scenario, sudden_scenario
from control.simulate import run
from control.sweep import boundary, grid
from control.vector import simulate_batch

CFG = load_config()
LEAD = eq62_lead()
SHORT = eq62_lead(duration_s=45.0)  # the first two manoeuvres, for the cheaper checks
COMPARED = ("gap_m", "speed_mps", "a_mps2", "a_applied_mps2", "a_machine_mps2", "e1_m", "eta", "a_driver_mps2")


@pytest.mark.parametrize("controller", ["driver", "a-ftsmc", "ftsmc", "pid", "hinf", "a-ftsmc-no-ism"])
def test_batch_agrees_with_scalar_path(controller: str) -> None:
    rs = [0.3, 1.2, 2.0]
    res = simulate_batch(controller, LEAD, np.array(rs)[:, None], [CFG], record=True)
    assert res.traces is not None
    for i, r in enumerate(rs):
        tr = run(constant_scenario(LEAD, r), controller, CFG)
        assert bool(res.collision[i]) == tr.collision
        for name in COMPARED:
            got = res.traces[name][: tr.n, i]
            assert np.allclose(got, tr[name], rtol=0, atol=1e-9), (name, r)
        assert np.all(np.isnan(res.traces["gap_m"][tr.n :, i]))
        assert res.min_gap_m[i] == pytest.approx(tr["gap_m"].min(), abs=1e-9)
        assert res.max_abs_e1_m[i] == pytest.approx(np.abs(tr["e1_m"]).max(), abs=1e-9)
        jerk = np.diff(tr["a_mps2"]) / CFG.sim.dt_s
        assert res.rms_jerk_mps3[i] == pytest.approx(np.sqrt(np.mean(jerk**2)), rel=1e-9)
        if tr.final_gains is not None:
            assert res.final_gains is not None
            assert np.allclose(res.final_gains[i], tr.final_gains, atol=1e-9)


def test_batch_shared_schedule_and_per_run_parameters() -> None:
    sc = sudden_scenario(CFG)
    cfg_b = apply_overrides(CFG, {"pid": {"kp": 0.3}})
    res = simulate_batch("pid", LEAD, sc.reaction_s[None, :], [CFG, cfg_b], record=True)
    assert res.traces is not None
    for i, cfg in enumerate((CFG, cfg_b)):
        tr = run(sc, "pid", cfg)
        assert np.allclose(res.traces["gap_m"][: tr.n, i], tr["gap_m"], atol=1e-9)
    assert not np.allclose(res.traces["gap_m"][:, 0], res.traces["gap_m"][:, 1])


def test_batch_failsafe_for_unknown_reaction() -> None:
    r = np.full((1, SHORT.n_steps), 0.2)
    r[0, 3000:3500] = np.nan
    sc = constant_scenario(SHORT, 0.2)
    sc = sc.__class__(name=sc.name, lead=SHORT, reaction_s=r[0], label="gap")
    res = simulate_batch("a-ftsmc", SHORT, r, [CFG], record=True)
    tr = run(sc, "a-ftsmc", CFG)
    assert res.traces is not None
    assert np.all(tr["eta"][3000:3500] == 1.0) and np.all(tr["r_driver_s"][3000:3500] == 2.0)
    assert np.allclose(res.traces["gap_m"][:, 0], tr["gap_m"], atol=1e-9)


def test_driver_collision_boundary_between_spec_values() -> None:
    # spec section 3: safe at R = 1.35 s, collides at 1.40 s
    (b,) = boundary("driver", LEAD, [CFG], r_lo=1.30, r_hi=1.45, coarse=4, points=3, tol_s=0.005)
    assert b.safe_s is not None and b.collide_s is not None
    assert 1.35 <= b.safe_s < b.collide_s <= 1.40 and b.collide_s - b.safe_s <= 0.005
    assert not run(constant_scenario(LEAD, b.safe_s), "driver", CFG).collision
    assert run(constant_scenario(LEAD, b.collide_s), "driver", CFG).collision


def test_grid_r_by_parameters() -> None:
    cfgs = [CFG, apply_overrides(CFG, {"idm": {"time_gap_s": 1.8}})]
    rows = grid(["driver"], [1.2, 1.5], cfgs, LEAD)
    assert [(r.config_index, r.reaction_time_s) for r in rows] == [(0, 1.2), (0, 1.5), (1, 1.2), (1, 1.5)]
    assert not rows[0].collision and rows[1].collision
    for row in rows:
        cfg = cfgs[row.config_index]
        tr = run(constant_scenario(LEAD, row.reaction_time_s), "driver", cfg)
        assert row.collision == tr.collision
        assert row.min_gap_m == pytest.approx(tr["gap_m"].min(), abs=1e-9)


@pytest.mark.parametrize(
    ("controller", "override"),
    [
        ("ftsmc", {"ftsmc": {"literal_surface": True}}),
        ("a-ftsmc", {"ftsmc": {"literal_surface": True}}),
        ("hinf", {"hinf": {"fixed_gain": True}}),
    ],
)
def test_batch_agrees_for_variant_options(controller: str, override: dict[str, dict[str, bool]]) -> None:
    cfg = apply_overrides(CFG, override)
    res = simulate_batch(controller, SHORT, np.array([[1.2], [1.2]]), [CFG, cfg], record=True)
    assert res.traces is not None
    for i, c in enumerate((CFG, cfg)):
        tr = run(constant_scenario(SHORT, 1.2), controller, c)
        assert np.allclose(res.traces["gap_m"][: tr.n, i], tr["gap_m"], atol=1e-9)


def test_boundary_counts_the_runs_of_each_config_apart(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each row's ``runs`` is what that config cost: its coarse grid plus its own refinement points (a config
    without a collision never refines), and the rows add up to every simulation the sweep ran."""
    from control import sweep
    from control.vector import BatchResult

    cfgs = [CFG, apply_overrides(CFG, {"idm": {"time_gap_s": 1.8}})]
    threshold = {id(cfgs[0]): 1.0, id(cfgs[1]): math.inf}  # config 1 never collides
    simulated: list[int] = []

    def fake_batch(controller: str, lead: object, reaction_s: np.ndarray, run_cfgs: list[object]) -> BatchResult:
        r = reaction_s[:, 0]
        hit = np.array([ri >= threshold[id(c)] for ri, c in zip(r, run_cfgs, strict=True)])
        simulated.append(r.size)
        nan = np.full(r.size, np.nan)
        return BatchResult(controller, hit, np.where(hit, 1.0, np.nan), nan, nan, nan, None, None)

    monkeypatch.setattr(sweep, "simulate_batch", fake_batch)
    coarse, points, tol = 5, 3, 0.01
    collides, safe = sweep.boundary("pid", LEAD, cfgs, 0.0, 2.0, coarse, points, tol)
    # config 0: bracket (0.5, 1.0] on the grid, shrunk 4x per round until <= 0.01: 0.125, 0.03125, 0.0078 -> 3
    assert collides.runs == coarse + 3 * points and collides.r_star_s == pytest.approx(1.0, abs=tol)
    assert safe.r_star_s is None and safe.runs == coarse
    assert collides.runs + safe.runs == sum(simulated)


def test_step_kernel_gives_the_same_bits_on_floats_and_arrays() -> None:
    """control.kernel is the engine's (floats) and the batch's (arrays) one set of step equations: on the same
    inputs each function returns exactly the same numbers both ways, but IDM's v**4 (numpy's power and Python's
    differ in the last bit for ~5 % of inputs: 1e-12 relative); and a hand-computed IDM value."""
    from control import kernel as kn

    rng = np.random.default_rng(7)
    x = [rng.uniform(0.5, 30.0, 16) for _ in range(7)]
    vl, dt = 13.25, 0.01
    calls = [
        lambda *a: kn.idm_desired_gap_m(*a[:5]),
        lambda *a: kn.idm_accel_mps2(*a[:4]),
        lambda *a: kn.mirrored_errors(*a[:5], vl),
        lambda *a: kn.machine_request_mps2(*a[:4]),
        lambda *a: kn.blended_mps2(*a[:3]),
        lambda *a: kn.disturbance_chi_e(vl, *a[:5]),
        lambda *a: kn.euler_update(*a[:4], vl, dt, a[4]),
    ]
    for n, f in enumerate(calls):
        arr = np.asarray(f(*x), dtype=np.float64)
        per = np.array([f(*(float(col[i]) for col in x)) for i in range(16)], dtype=np.float64)
        got = arr.T if arr.ndim == 2 else arr
        if n == 1:
            assert np.allclose(got, per, rtol=1e-12, atol=0.0)
        else:
            assert np.array_equal(got, per), n
    # s* = 2 + 10 * 1.5 + 10 * (10 - 8) / (2 * sqrt(1 * 1.5)) = 17 + 20 / 2.449489...
    gap = kn.idm_desired_gap_m(2.0, 1.5, 2.0 * math.sqrt(1.5), 10.0, 8.0)
    assert gap == pytest.approx(17.0 + 20.0 / 2.449489742783178, rel=1e-15)


def test_a_stopped_vehicle_never_accelerates_backwards() -> None:
    """Physical invariant of the plant at standstill, in both paths: the driver-only eq62 run with R = 1.2 s
    stops twice (near 37 s and 77 s) under a braking command; the plant used to alternate a between 0 and
    dt (u - a) / tau = -0.2 m/s^2 on every other step while stopped (the stray marks in the acceleration panel
    and 0.7 m/s^3 of its jerk RMS)."""
    tr = run(constant_scenario(LEAD, 1.2), "driver", CFG)
    stopped = tr["speed_mps"] == 0.0
    assert stopped.sum() > 400  # it does stop, for several seconds
    assert np.all(tr["a_mps2"][stopped] >= 0.0)
    res = simulate_batch("driver", LEAD, np.array([[1.2]]), [CFG], record=True)
    assert res.traces is not None
    v, a = res.traces["speed_mps"][:, 0], res.traces["a_mps2"][:, 0]
    assert np.all(a[v == 0.0] >= 0.0)
