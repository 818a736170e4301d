"""Vectorised simulation of many runs at once (numpy across runs): the step equations of
:class:`control.engine.Engine` (one kernel, :mod:`control.kernel`) and the laws of :mod:`control.controllers`,
elementwise, with the same operation order, so that the batch agrees with the scalar path (tests check it to
1e-9). Parameters may differ per run."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.controllers import check_name, hinf_gain
from control.engine import resolve_reaction
from control.errors import ControlError
from control.kernel import (
    blended_mps2,
    disturbance_chi_e,
    euler_update,
    idm_accel_mps2,
    idm_desired_gap_m,
    machine_request_mps2,
    mirrored_errors,
)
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
        raise ControlError("reaction schedule too large for a batch; use constant R per run or one shared schedule")
    for i in range(rows):
        cfg = cfg_rows[i]
        for j, value in enumerate(r[i].tolist()):
            rd, e, _ = resolve_reaction(None if math.isnan(value) else value, cfg, driver_only)
            r_drv[i, j] = rd
            eta[i, j] = e
    return r_drv, eta


def _check_batch(
    controller: str, lead: LeadProfile, reaction_s: F64, cfgs: list[ControlConfig]
) -> tuple[F64, int, float]:
    """(the 2-D schedule, N runs, dt) of a valid batch request; ControlError names what does not fit."""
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
    if r_in.shape[1] not in (1, lead.n_steps):
        raise ControlError(f"reaction_s has {r_in.shape[1]} columns, expected 1 or {lead.n_steps}")
    return r_in, n_runs, dt


class _Columns:
    """One configuration value per run: ``c(section, name)`` -> (N,) array."""

    def __init__(self, cfgs: list[ControlConfig], n_runs: int) -> None:
        self.cfgs, self.n_runs = cfgs, n_runs

    def __call__(self, section: str, name: str) -> F64:
        return _col(self.cfgs, self.n_runs, section, name)


class _Plant:
    """The plant, the delayed driver and the step's shared equations (:mod:`control.kernel`) for N runs; the
    delay history is a ring buffer of ``cap`` steps per run (the scalar engine's DelayBuffer)."""

    def __init__(self, c: _Columns, cfgs: list[ControlConfig], dt: float, v0: float) -> None:
        n = c.n_runs
        self.dt = dt
        self.s0, self.tg = c("idm", "s0_m"), c("idm", "time_gap_s")
        self.idm_a = c("idm", "a_max_mps2")
        self.idm_v4 = c("idm", "v_max_mps") ** 4
        self.bnorm = 2.0 * np.sqrt(self.idm_a * c("idm", "b_comfort_mps2"))
        self.smin = c("idm", "s_min_m")
        self.tau, self.amin, self.amax = c("vehicle", "tau_s"), c("vehicle", "a_min_mps2"), c("vehicle", "a_max_mps2")
        self.limit_req = c("vehicle", "limit_request") > 0.5
        self.floor, self.kappa = c("allocation", "eta_floor"), c("allocation", "kappa")
        self.cap = max(int(math.ceil(cfg.sim.max_delay_s / dt)) + 2 for cfg in cfgs)
        self.s = self.s0 + self.tg * v0
        self.v = np.full(n, v0)
        self.a = np.zeros(n)
        self.hist = np.zeros((3, self.cap, n))  # v, vL, s
        self.runs = np.arange(n)

    def driver(self, k: int, v_lead: float, r_drv: F64) -> F64:
        """Push this step's state, then the clipped IDM on the state ``r_drv`` ago (eq 3-6)."""
        slot = k % self.cap
        self.hist[0, slot], self.hist[1, slot], self.hist[2, slot] = self.v, v_lead, self.s
        d = np.clip(np.rint(r_drv / self.dt), 0, min(k, self.cap - 1)).astype(np.int64)
        idx = (slot - d) % self.cap
        vd: F64 = self.hist[0, idx, self.runs]
        vld: F64 = self.hist[1, idx, self.runs]
        sd: F64 = self.hist[2, idx, self.runs]
        s_star = np.maximum(idm_desired_gap_m(self.s0, self.tg, self.bnorm, vd, vld), self.s0)
        ratio = s_star / np.maximum(sd, self.smin)
        a_drv: F64 = np.clip(idm_accel_mps2(self.idm_a, self.idm_v4, vd, ratio), self.amin, self.amax)
        return a_drv

    def request(self, w: F64, eta: F64, a_drv: F64) -> tuple[F64, F64, NDArray[np.bool_]]:
        """(h, u, raw h saturated) for the law output w: request, request limit, blend, actuator limits."""
        h_raw = machine_request_mps2(self.a, self.tau, self.tg, w)
        sat_now = (h_raw < self.amin) | (h_raw > self.amax)
        h = np.where(self.limit_req, np.clip(h_raw, self.amin, self.amax), h_raw)
        u = np.clip(blended_mps2(eta, a_drv, h), self.amin, self.amax)
        return h, u, sat_now

    def advance(self, u: F64, v_lead: float, alive: NDArray[np.bool_]) -> None:
        """Euler step of the runs still alive (the stop clamp as the engine's)."""
        s_new, v_new, a_new = euler_update(self.s, self.v, self.a, u, v_lead, self.dt, self.tau)
        neg = (v_new < 0.0) | ((v_new == 0.0) & (a_new < 0.0))  # stopped: no backward acceleration
        v_new = np.where(neg, 0.0, v_new)
        a_new = np.where(neg & (a_new < 0.0), 0.0, a_new)
        self.s = np.where(alive, s_new, self.s)
        self.v = np.where(alive, v_new, self.v)
        self.a = np.where(alive, a_new, self.a)


class _SlidingModeBatch:
    """FTSMC / A-FTSMC (with or without the integral sliding-mode layer) for N runs: the equations of
    :class:`control.controllers.SlidingMode`, elementwise, in its operation order."""

    def __init__(self, c: _Columns, kind: str, dt: float) -> None:
        n = c.n_runs
        self.dt = dt
        self.beta, self.delta, self.eps = c("ftsmc", "beta"), c("ftsmc", "delta"), c("ftsmc", "eps")
        self.a1, self.a2, self.b1, self.b2 = (
            c("ftsmc", "alpha1"),
            c("ftsmc", "alpha2"),
            c("ftsmc", "b1"),
            c("ftsmc", "b2"),
        )
        self.decay, self.phi = c("ftsmc", "decay_per_s"), c("ftsmc", "phi")
        self.smooth = kind != "ftsmc"
        self.literal = c("ftsmc", "literal_surface") > 0.5
        self.ism = (c("aftsmc", "ism_layer") > 0.5) if kind == "a-ftsmc" else np.zeros(n, dtype=bool)
        self.theta, self.k3, self.k4, self.p2 = (
            c("aftsmc", "theta_per_s"),
            c("aftsmc", "k3"),
            c("aftsmc", "k4"),
            c("aftsmc", "p2"),
        )
        self.rate, self.kbar, self.xfloor = c("aftsmc", "rate").T, c("aftsmc", "kbar").T, c("aftsmc", "alpha_xi").T
        self.xi = c("aftsmc", "xi_init").T.copy()  # (3, N)
        self.z = np.zeros(n)
        self.c0 = np.zeros(n)
        self.holding = np.zeros(n, dtype=bool)
        self.sigma_held = np.zeros(n)
        self.sigma_last = np.zeros(n)
        self.gains_kept = kind == "a-ftsmc"

    def command(
        self,
        k: int,
        t: float,
        e1m: F64,
        e2m: F64,
        km: F64,
        hold: NDArray[np.bool_],
        upd: NDArray[np.bool_],
        alive: NDArray[np.bool_],
    ) -> F64:
        ae2 = np.abs(e2m)
        s2 = np.sign(e2m)
        q = self.delta + (1.0 - self.delta) * np.sign(ae2 - self.eps)
        psi = np.where(self.literal, e2m, e1m) + self.beta * ae2**q * s2
        sw = np.clip(psi / self.phi, -1.0, 1.0) if self.smooth else np.sign(psi)
        gain_t = self.b1 + self.b2 * np.exp(-self.decay * t)
        hn: F64 = -(self.a2 * psi + gain_t * self.a1 * sw + ae2 ** (2.0 - q) * s2 / (self.beta * q)) / km
        if not np.any(self.ism):
            return hn
        return np.where(self.ism, self._ism(k, t, e1m, e2m, ae2, km, hn, hold, upd, alive) + hn, hn)

    def _ism(
        self,
        k: int,
        t: float,
        e1m: F64,
        e2m: F64,
        ae2: F64,
        km: F64,
        hn: F64,
        hold: NDArray[np.bool_],
        upd: NDArray[np.bool_],
        alive: NDArray[np.bool_],
    ) -> F64:
        """The integral sliding-mode layer's command h_a, its state (z, sigma) and the adaptive gains xi."""
        if k == 0:
            self.c0 = e2m + self.z
        ex = np.exp(-self.theta * t)
        c0, phi = self.c0, self.phi
        newly = hold & ~self.holding
        self.sigma_held = np.where(newly, self.sigma_last, self.sigma_held)
        self.holding = hold
        sigma = np.where(hold, self.sigma_held, e2m + self.z - ex * c0)
        self.z = np.where(hold, self.sigma_held - e2m + ex * c0, self.z)
        ss = np.clip(sigma / phi, -1.0, 1.0)
        asig = np.abs(sigma)
        ae1 = np.abs(e1m)
        xi = self.xi
        robust = xi[0] + xi[1] * ae1 + xi[2] * ae2
        ha: F64 = (
            -(self.k3 * sigma + self.k4 * asig**self.p2 * ss + np.abs(self.theta * ex * c0) * ss + robust * ss) / km
        )
        sd_ = np.sign(asig - phi)
        reg = np.stack([np.ones(len(e1m)), ae1, ae2])
        grown = np.where(xi > self.xfloor, xi + self.dt * self.rate * asig * reg * sd_, xi + self.dt * self.kbar)
        u_ism = upd & self.ism
        self.xi = np.where(u_ism, grown, xi)
        self.z = np.where(u_ism, self.z + self.dt * (-km * hn), self.z)
        self.sigma_last = np.where(alive, sigma, self.sigma_last)
        return ha

    def final_gains(self) -> F64 | None:
        return self.xi.T.copy() if self.gains_kept else None


class _LinearBatch:
    """PID or H-infinity state feedback on (integral of e1, e1, e2) for N runs (:class:`control.controllers.Pid`,
    :class:`~control.controllers.Hinf`)."""

    def __init__(self, c: _Columns, kind: str, cfgs: list[ControlConfig], dt: float) -> None:
        n = c.n_runs
        self.dt, self.pid = dt, kind == "pid"
        self.integ = np.zeros(n)
        self.fixed = np.zeros(n, dtype=bool)
        if self.pid:
            self.g0, self.g1, self.g2 = c("pid", "ki"), c("pid", "kp"), c("pid", "kd")
        else:
            gains = np.array([hinf_gain(cfg) for cfg in cfgs], dtype=np.float64)
            if gains.shape[0] == 1:
                gains = np.repeat(gains, n, axis=0)
            self.g0, self.g1, self.g2 = gains[:, 0], gains[:, 1], gains[:, 2]
            self.fixed = c("hinf", "fixed_gain") > 0.5

    def command(
        self,
        k: int,
        t: float,
        e1m: F64,
        e2m: F64,
        km: F64,
        hold: NDArray[np.bool_],
        upd: NDArray[np.bool_],
        alive: NDArray[np.bool_],
    ) -> F64:
        if self.pid:
            w: F64 = -(self.g1 * e1m + self.g0 * self.integ + self.g2 * e2m) / km
        else:
            w = -(self.g0 * self.integ + self.g1 * e1m + self.g2 * e2m) / np.where(self.fixed, 1.0, km)
        self.integ = np.where(upd, self.integ + self.dt * e1m, self.integ)
        return w

    def final_gains(self) -> F64 | None:
        return None


class _Metrics:
    """Running collision time, minimum gap, max |e1| and the jerk of the logged (alive) steps."""

    def __init__(self, n: int) -> None:
        self.alive = np.ones(n, dtype=bool)
        self.coll_t = np.full(n, np.nan)
        self.min_gap = np.full(n, np.inf)
        self.max_e1 = np.zeros(n)
        self.jerk_sq = np.zeros(n)
        self.jerk_n = np.zeros(n)
        self.prev_a = np.zeros(n)

    def add(self, k: int, t: float, dt: float, s: F64, e1m: F64, a: F64) -> None:
        """Count step k, then mark the runs whose gap reached 0 as collided (no longer alive)."""
        alive = self.alive
        self.min_gap = np.where(alive, np.minimum(self.min_gap, s), self.min_gap)
        self.max_e1 = np.where(alive, np.maximum(self.max_e1, np.abs(e1m)), self.max_e1)
        if k > 0:
            da = (a - self.prev_a) / dt
            self.jerk_sq = np.where(alive, self.jerk_sq + da * da, self.jerk_sq)
            self.jerk_n = np.where(alive, self.jerk_n + 1.0, self.jerk_n)
        self.prev_a = a
        hit = alive & (s <= 0.0)
        self.coll_t = np.where(hit, t, self.coll_t)
        self.alive = alive & ~hit


def simulate_batch(
    controller: str, lead: LeadProfile, reaction_s: F64, cfgs: list[ControlConfig], record: bool = False
) -> BatchResult:
    """Run N copies of the system with ``controller`` on one lead profile.

    ``reaction_s``: shape (N, 1) for a constant R per run, (1, n_steps) for one shared schedule, or
    (N, n_steps); NaN = unknown (fail-safe). ``cfgs``: one config for all runs, or one per run (same dt).
    Each step is :class:`control.engine.Engine`'s (the equations of :mod:`control.kernel`), elementwise.
    """
    r_in, n_runs, dt = _check_batch(controller, lead, reaction_s, cfgs)
    n_steps = lead.n_steps
    driver_only = controller == "driver"
    r_tab, eta_tab = _reaction_tables(r_in, cfgs, driver_only)
    per_step = r_tab.shape[1] > 1
    c = _Columns(cfgs, n_runs)
    plant = _Plant(c, cfgs, dt, float(lead.v_mps[0]))
    law: _SlidingModeBatch | _LinearBatch | None = None
    if controller in ("pid", "hinf"):
        law = _LinearBatch(c, controller, cfgs, dt)
    elif not driver_only:
        law = _SlidingModeBatch(c, controller, dt)
    m = _Metrics(n_runs)
    prev_sat = np.zeros(n_runs, dtype=bool)
    zero = np.zeros(n_runs)
    traces = {name: np.full((n_steps, n_runs), np.nan) for name in RECORDED} if record else None
    v_lead, a_lead = lead.v_mps.tolist(), lead.a_mps2.tolist()
    for k in range(n_steps):
        t, vl, al = k * dt, v_lead[k], a_lead[k]
        j = k if per_step else 0
        r_drv = np.broadcast_to(r_tab[:, j], (n_runs,))
        eta = np.broadcast_to(eta_tab[:, j], (n_runs,))
        a_drv = plant.driver(k, vl, r_drv)
        s, v, a = plant.s, plant.v, plant.a
        _, e1m, e2m = mirrored_errors(plant.s0, plant.tg, s, v, a, vl)
        if law is None:
            w = h = zero
            u = a_drv
            sat_now = np.zeros(n_runs, dtype=bool)
        else:
            km = plant.kappa * np.maximum(eta, plant.floor)
            hold = (eta < plant.floor) | prev_sat
            w = law.command(k, t, e1m, e2m, km, hold, ~hold & m.alive, m.alive)
            h, u, sat_now = plant.request(w, eta, a_drv)
        if traces is not None:
            chi_e = disturbance_chi_e(al, a, plant.tg, plant.tau, eta, a_drv)
            row = (t, eta, a_drv, w, h, u, a, v, vl, al, s, -e1m, -e2m, chi_e)
            for name, val in zip(RECORDED, row, strict=True):
                traces[name][k] = np.where(m.alive, val, np.nan)
        m.add(k, t, dt, s, e1m, a)
        prev_sat = np.where(m.alive, sat_now, prev_sat)
        plant.advance(u, vl, m.alive)
        if not m.alive.any():
            break
    return BatchResult(
        controller=controller,
        collision=~np.isnan(m.coll_t),
        collision_time_s=m.coll_t,
        min_gap_m=m.min_gap,
        max_abs_e1_m=m.max_e1,
        rms_jerk_mps3=np.sqrt(m.jerk_sq / np.maximum(m.jerk_n, 1.0)),
        final_gains=None if law is None else law.final_gains(),
        traces=traces,
    )
