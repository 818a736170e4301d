"""Vectorised simulation of many runs at once (numpy across runs): the same equations as
:class:`control.engine.Engine` and :mod:`control.controllers`, elementwise, with the same operation order so
that the batch agrees with the scalar path (tests check it). Parameters may differ per run."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.controllers import check_name, hinf_gain
from control.engine import resolve_reaction
from control.errors import ControlError
from control.lead import LeadProfile
from control.params import ControlConfig

F64 = NDArray[np.float64]
RECORDED = (
    "sim_time_s",
    "eta",
    "a_driver_mps2",
    "w_mps2",
    "a_machine_mps2",
    "a_applied_mps2",
    "a_mps2",
    "speed_mps",
    "lead_speed_mps",
    "a_lead_mps2",
    "gap_m",
    "e1_m",
    "e2_mps",
    "chi_e",
)


@dataclass(frozen=True)
class BatchResult:
    """Per-run summary of a batch; ``traces[name]``: (n_steps, N) when recorded (NaN after a collision)."""

    controller: str
    collision: NDArray[np.bool_]
    collision_time_s: F64  # NaN where no collision
    min_gap_m: F64
    max_abs_e1_m: F64
    rms_jerk_mps3: F64
    final_gains: F64 | None  # (N, 3) for A-FTSMC
    traces: dict[str, F64] | None


def _col(cfgs: list[ControlConfig], n: int, section: str, name: str) -> F64:
    vals = [getattr(getattr(c, section), name) for c in cfgs]
    arr = np.asarray(vals, dtype=np.float64)
    if arr.shape[0] == 1 and n > 1:
        arr = np.repeat(arr, n, axis=0)
    return arr


def _reaction_tables(reaction_s: F64, cfgs: list[ControlConfig], driver_only: bool) -> tuple[F64, F64]:
    """Driver delay and eta for each entry of the schedule, via the scalar :func:`resolve_reaction`."""
    r = np.asarray(reaction_s, dtype=np.float64)
    rows = r.shape[0]
    r_drv = np.empty_like(r)
    eta = np.empty_like(r)
    cfg_rows = cfgs if len(cfgs) == rows else [cfgs[0]] * rows
    if r.size > 400_000:
        raise ControlError(
            "reaction schedule too large for a batch; use constant R per run or one shared schedule"
        )
    for i in range(rows):
        cfg = cfg_rows[i]
        for j, value in enumerate(r[i].tolist()):
            rd, e, _ = resolve_reaction(None if math.isnan(value) else value, cfg, driver_only)
            r_drv[i, j] = rd
            eta[i, j] = e
    return r_drv, eta


def simulate_batch(
    controller: str, lead: LeadProfile, reaction_s: F64, cfgs: list[ControlConfig], record: bool = False
) -> BatchResult:
    """Run N copies of the system with ``controller`` on one lead profile.

    ``reaction_s``: shape (N, 1) for a constant R per run, (1, n_steps) for one shared schedule, or
    (N, n_steps); NaN = unknown (fail-safe). ``cfgs``: one config for all runs, or one per run (same dt).
    """
    check_name(controller)
    r_in = np.asarray(reaction_s, dtype=np.float64)
    if r_in.ndim != 2:
        raise ControlError("reaction_s must be 2-D: (N, 1), (1, n_steps) or (N, n_steps)")
    n_runs = max(r_in.shape[0], len(cfgs))
    if len(cfgs) not in (1, n_runs) or r_in.shape[0] not in (1, n_runs):
        raise ControlError("reaction_s rows and cfgs must have 1 or N entries")
    dt = cfgs[0].sim.dt_s
    if any(c.sim.dt_s != dt for c in cfgs) or lead.dt_s != dt:
        raise ControlError("all runs of a batch must share dt and the lead profile's dt")
    n_steps = lead.n_steps
    if r_in.shape[1] not in (1, n_steps):
        raise ControlError(f"reaction_s has {r_in.shape[1]} columns, expected 1 or {n_steps}")
    driver_only = controller == "driver"
    r_tab, eta_tab = _reaction_tables(r_in, cfgs, driver_only)
    per_step = r_tab.shape[1] > 1
    col = r_tab.shape[0] == 1

    def c(section: str, name: str) -> F64:
        return _col(cfgs, n_runs, section, name)

    s0, tg = c("idm", "s0_m"), c("idm", "time_gap_s")
    idm_a = c("idm", "a_max_mps2")
    idm_v4 = c("idm", "v_max_mps") ** 4
    bnorm = 2.0 * np.sqrt(idm_a * c("idm", "b_comfort_mps2"))
    smin = c("idm", "s_min_m")
    tau, amin, amax = c("vehicle", "tau_s"), c("vehicle", "a_min_mps2"), c("vehicle", "a_max_mps2")
    limit_req = c("vehicle", "limit_request") > 0.5
    floor, kappa = c("allocation", "eta_floor"), c("allocation", "kappa")
    cap = max(int(math.ceil(cfg.sim.max_delay_s / dt)) + 2 for cfg in cfgs)

    v0 = float(lead.v_mps[0])
    s = s0 + tg * v0
    v = np.full(n_runs, v0)
    a = np.zeros(n_runs)
    hist_v = np.zeros((cap, n_runs))
    hist_vl = np.zeros((cap, n_runs))
    hist_s = np.zeros((cap, n_runs))
    runs = np.arange(n_runs)
    alive = np.ones(n_runs, dtype=bool)
    prev_sat = np.zeros(n_runs, dtype=bool)
    coll_t = np.full(n_runs, np.nan)
    min_gap = np.full(n_runs, np.inf)
    max_e1 = np.zeros(n_runs)
    jerk_sq = np.zeros(n_runs)
    jerk_n = np.zeros(n_runs)
    prev_a = np.zeros(n_runs)

    # controller parameters and state
    kind = controller
    if kind in ("a-ftsmc", "a-ftsmc-no-ism", "ftsmc"):
        beta, delta, eps = c("ftsmc", "beta"), c("ftsmc", "delta"), c("ftsmc", "eps")
        a1, a2, b1, b2 = c("ftsmc", "alpha1"), c("ftsmc", "alpha2"), c("ftsmc", "b1"), c("ftsmc", "b2")
        decay, phi = c("ftsmc", "decay_per_s"), c("ftsmc", "phi")
        smooth = kind != "ftsmc"
        literal = c("ftsmc", "literal_surface") > 0.5
        ism = (c("aftsmc", "ism_layer") > 0.5) if kind == "a-ftsmc" else np.zeros(n_runs, dtype=bool)
        theta, k3, k4, p2 = (
            c("aftsmc", "theta_per_s"),
            c("aftsmc", "k3"),
            c("aftsmc", "k4"),
            c("aftsmc", "p2"),
        )
        rate, kbar, xfloor = c("aftsmc", "rate").T, c("aftsmc", "kbar").T, c("aftsmc", "alpha_xi").T
        xi = c("aftsmc", "xi_init").T.copy()  # (3, N)
        z = np.zeros(n_runs)
        c0 = np.zeros(n_runs)
        holding = np.zeros(n_runs, dtype=bool)
        sigma_held = np.zeros(n_runs)
        sigma_last = np.zeros(n_runs)
    if kind in ("pid", "hinf"):
        integ = np.zeros(n_runs)
        if kind == "pid":
            g0, g1, g2 = c("pid", "ki"), c("pid", "kp"), c("pid", "kd")
        else:
            gains = np.array([hinf_gain(cfg) for cfg in cfgs], dtype=np.float64)
            if gains.shape[0] == 1:
                gains = np.repeat(gains, n_runs, axis=0)
            g0, g1, g2 = gains[:, 0], gains[:, 1], gains[:, 2]
            fixed = c("hinf", "fixed_gain") > 0.5

    traces = {name: np.full((n_steps, n_runs), np.nan) for name in RECORDED} if record else None
    v_lead = lead.v_mps.tolist()
    a_lead = lead.a_mps2.tolist()
    for k in range(n_steps):
        t = k * dt
        vl = v_lead[k]
        al = a_lead[k]
        j = k if per_step else 0
        r_drv = r_tab[:, j]
        eta = eta_tab[:, j]
        if col:
            r_drv = np.broadcast_to(r_drv, (n_runs,))
            eta = np.broadcast_to(eta, (n_runs,))
        slot = k % cap
        hist_v[slot] = v
        hist_vl[slot] = vl
        hist_s[slot] = s
        d = np.clip(np.rint(r_drv / dt), 0, min(k, cap - 1)).astype(np.int64)
        idx = (slot - d) % cap
        vd, vld, sd = hist_v[idx, runs], hist_vl[idx, runs], hist_s[idx, runs]
        s_star = np.maximum(s0 + vd * tg + vd * (vd - vld) / bnorm, s0)
        ratio = s_star / np.maximum(sd, smin)
        a_drv = np.clip(idm_a * (1.0 - vd**4 / idm_v4 - ratio * ratio), amin, amax)
        ref = s0 + tg * v
        e1m = ref - s
        e2m = v + tg * a - vl
        if driver_only:
            w = h = np.zeros(n_runs)
            u = a_drv
            sat_now = np.zeros(n_runs, dtype=bool)
        else:
            km = kappa * np.maximum(eta, floor)
            hold = (eta < floor) | prev_sat
            upd = ~hold & alive
            if kind in ("pid", "hinf"):
                if kind == "pid":
                    w = -(g1 * e1m + g0 * integ + g2 * e2m) / km
                else:
                    w = -(g0 * integ + g1 * e1m + g2 * e2m) / np.where(fixed, 1.0, km)
                integ = np.where(upd, integ + dt * e1m, integ)
            else:
                ae2 = np.abs(e2m)
                s2 = np.sign(e2m)
                q = delta + (1.0 - delta) * np.sign(ae2 - eps)
                psi = np.where(literal, e2m, e1m) + beta * ae2**q * s2
                sw = np.clip(psi / phi, -1.0, 1.0) if smooth else np.sign(psi)
                gain_t = b1 + b2 * np.exp(-decay * t)
                hn = -(a2 * psi + gain_t * a1 * sw + ae2 ** (2.0 - q) * s2 / (beta * q)) / km
                w = hn
                if np.any(ism):
                    if k == 0:
                        c0 = e2m + z
                    ex = np.exp(-theta * t)
                    newly = hold & ~holding
                    sigma_held = np.where(newly, sigma_last, sigma_held)
                    holding = hold
                    sigma = np.where(hold, sigma_held, e2m + z - ex * c0)
                    z = np.where(hold, sigma_held - e2m + ex * c0, z)
                    ss = np.clip(sigma / phi, -1.0, 1.0)
                    asig = np.abs(sigma)
                    ae1 = np.abs(e1m)
                    robust = xi[0] + xi[1] * ae1 + xi[2] * ae2
                    ha = -(k3 * sigma + k4 * asig**p2 * ss + np.abs(theta * ex * c0) * ss + robust * ss) / km
                    sd_ = np.sign(asig - phi)
                    reg = np.stack([np.ones(n_runs), ae1, ae2])
                    grown = np.where(xi > xfloor, xi + dt * rate * asig * reg * sd_, xi + dt * kbar)
                    u_ism = upd & ism
                    xi = np.where(u_ism, grown, xi)
                    z = np.where(u_ism, z + dt * (-km * hn), z)
                    sigma_last = np.where(alive, sigma, sigma_last)
                    w = np.where(ism, ha + hn, hn)
            h_raw = a + (tau / tg) * w
            sat_now = (h_raw < amin) | (h_raw > amax)
            h = np.where(limit_req, np.clip(h_raw, amin, amax), h_raw)
            u = np.clip((1.0 - eta) * a_drv + eta * h, amin, amax)
        if traces is not None:
            chi_e = -(al - a - (tg / tau) * (1.0 - eta) * (a_drv - a))
            vals = {
                "sim_time_s": np.full(n_runs, t),
                "eta": eta,
                "a_driver_mps2": a_drv,
                "w_mps2": w,
                "a_machine_mps2": h,
                "a_applied_mps2": u,
                "a_mps2": a,
                "speed_mps": v,
                "lead_speed_mps": np.full(n_runs, vl),
                "a_lead_mps2": np.full(n_runs, al),
                "gap_m": s,
                "e1_m": -e1m,
                "e2_mps": -e2m,
                "chi_e": chi_e,
            }
            for name, val in vals.items():
                traces[name][k] = np.where(alive, val, np.nan)
        # running metrics of the logged (alive) steps
        min_gap = np.where(alive, np.minimum(min_gap, s), min_gap)
        max_e1 = np.where(alive, np.maximum(max_e1, np.abs(e1m)), max_e1)
        if k > 0:
            da = (a - prev_a) / dt
            jerk_sq = np.where(alive, jerk_sq + da * da, jerk_sq)
            jerk_n = np.where(alive, jerk_n + 1.0, jerk_n)
        prev_a = a
        hit = alive & (s <= 0.0)
        coll_t = np.where(hit, t, coll_t)
        alive = alive & ~hit
        prev_sat = np.where(alive, sat_now, prev_sat)
        s = np.where(alive, s + dt * (vl - v), s)
        v_new = v + dt * a
        a_new = a + dt * (u - a) / tau
        neg = (v_new < 0.0) | ((v_new == 0.0) & (a_new < 0.0))  # stopped: no backward acceleration
        v_new = np.where(neg, 0.0, v_new)
        a_new = np.where(neg & (a_new < 0.0), 0.0, a_new)
        v = np.where(alive, v_new, v)
        a = np.where(alive, a_new, a)
        if not alive.any():
            break
    has_gains = kind == "a-ftsmc"
    return BatchResult(
        controller=controller,
        collision=~np.isnan(coll_t),
        collision_time_s=coll_t,
        min_gap_m=min_gap,
        max_abs_e1_m=max_e1,
        rms_jerk_mps3=np.sqrt(jerk_sq / np.maximum(jerk_n, 1.0)),
        final_gains=xi.T.copy() if has_gains else None,
        traces=traces,
    )
