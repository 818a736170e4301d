"""The one scalar step of the shared-control system (spec section 2 and 2c), used by the offline simulation
and by the live loop alike. Floats and ``math`` only, for speed; the equations are :mod:`control.kernel`'s,
which the vectorised batch (:mod:`control.vector`) runs on arrays."""

from __future__ import annotations

import math
from typing import NamedTuple

from control.allocation import authority
from control.controllers import Controller, NullController
from control.delay import DelayBuffer, delay_steps
from control.kernel import (
    blended_mps2,
    disturbance_chi_e,
    euler_update,
    idm_accel_mps2,
    idm_desired_gap_m,
    machine_request_mps2,
    mirrored_errors,
)
from control.params import ControlConfig


class StepOut(NamedTuple):
    """Values of one step k, all computed from the state at t_k (before the Euler update)."""

    sim_time_s: float
    r_driver_s: float  # delay the simulated driver used, s
    eta: float
    a_driver_mps2: float  # clipped IDM on the delayed state
    w_mps2: float  # normalised law output
    a_machine_mps2: float  # machine request (after the request limit)
    a_applied_mps2: float  # blended, clipped command
    a_mps2: float  # actuator state
    speed_mps: float
    lead_speed_mps: float
    a_lead_mps2: float
    gap_m: float
    desired_gap_m: float  # s0 + T v
    e1_m: float  # s - s*
    e2_mps: float  # vL - v - T a
    chi_e: float  # disturbance of the mirrored error model, m/s^2
    saturated: bool  # raw h outside the limits
    hold: bool  # adaptation frozen this step
    collision: bool


def resolve_reaction(r_s: float | None, cfg: ControlConfig, driver_only: bool) -> tuple[float, float, bool]:
    """(driver delay R, eta, failsafe) for a reported R; None/NaN/negative/inf = unknown -> fail-safe:
    eta = 1 (eta = 0 for the driver-only run, which has no machine) and the conservative delay."""
    if r_s is None or not math.isfinite(r_s) or r_s < 0.0:
        return cfg.failsafe.reaction_time_s, (0.0 if driver_only else 1.0), True
    return r_s, (0.0 if driver_only else authority(r_s, cfg.allocation)), False


class Engine:
    """Plant state, delay buffer and controller; :meth:`step` advances one dt."""

    __slots__ = (
        "_buf",
        "_ctl",
        "_floor",
        "_kappa",
        "_prev_sat",
        "_s0",
        "_tg",
        "a",
        "amax",
        "amin",
        "bnorm",
        "collided",
        "dt",
        "driver_only",
        "idm_a",
        "idm_v4",
        "k",
        "limit_req",
        "s",
        "smin",
        "tau",
        "v",
    )

    def __init__(
        self, cfg: ControlConfig, controller: Controller, v0_mps: float, gap0_m: float | None = None
    ) -> None:
        p, veh = cfg.idm, cfg.vehicle
        self.dt = cfg.sim.dt_s
        self._s0, self._tg = p.s0_m, p.time_gap_s
        self.idm_a, self.idm_v4 = p.a_max_mps2, p.v_max_mps**4
        self.bnorm = 2.0 * math.sqrt(p.a_max_mps2 * p.b_comfort_mps2)
        self.smin = p.s_min_m
        self.tau, self.amin, self.amax, self.limit_req = (
            veh.tau_s,
            veh.a_min_mps2,
            veh.a_max_mps2,
            veh.limit_request,
        )
        self._floor, self._kappa = cfg.allocation.eta_floor, cfg.allocation.kappa
        self._ctl = controller
        self.driver_only = isinstance(controller, NullController)
        self._buf = DelayBuffer.for_delay(cfg.sim.max_delay_s, self.dt)
        self.s = p.s0_m + p.time_gap_s * v0_mps if gap0_m is None else gap0_m
        self.v = v0_mps
        self.a = 0.0
        self.k = 0
        self._prev_sat = False
        self.collided = False

    @property
    def controller(self) -> Controller:
        return self._ctl

    def step(
        self, r_driver_s: float, eta: float, v_lead: float, a_lead: float, u_cap_mps2: float | None = None
    ) -> StepOut:
        """One step at t_k = k dt: buffer, delayed IDM, errors, law, request, blend, log, collision, Euler.

        ``u_cap_mps2``: an upper bound on the blended command (the minimum-risk manoeuvre's stop target,
        :mod:`control.response`): u = min(u, cap), so never less braking than the following law asks for; a
        step it bounds holds the adaptation at the next step, as saturation does (anti-windup)."""
        k, dt = self.k, self.dt
        t = k * dt
        s, v, a = self.s, self.v, self.a
        buf = self._buf
        buf.push(v, v_lead, s)
        vd, vld, sd = buf.get(delay_steps(r_driver_s, dt, k))
        # IDM on the delayed state (eq 3-6), clipped
        s_star = idm_desired_gap_m(self._s0, self._tg, self.bnorm, vd, vld)
        if s_star < self._s0:
            s_star = self._s0
        ratio = s_star / (sd if sd > self.smin else self.smin)
        a_drv = idm_accel_mps2(self.idm_a, self.idm_v4, vd, ratio)
        amin, amax = self.amin, self.amax
        a_drv = amin if a_drv < amin else (amax if a_drv > amax else a_drv)
        # mirrored errors and Km
        ref, e1m, e2m = mirrored_errors(self._s0, self._tg, s, v, a, v_lead)
        tau = self.tau
        capped = False
        if self.driver_only:
            w = h = 0.0
            u = a_drv
            sat_now = hold = False
        else:
            km = self._kappa * (eta if eta > self._floor else self._floor)
            hold = eta < self._floor or self._prev_sat
            w = self._ctl.command(t, e1m, e2m, km, hold)
            h = machine_request_mps2(a, tau, self._tg, w)
            sat_now = h < amin or h > amax
            if self.limit_req:
                h = amin if h < amin else (amax if h > amax else h)
            u = blended_mps2(eta, a_drv, h)
            u = amin if u < amin else (amax if u > amax else u)
            if u_cap_mps2 is not None and u > u_cap_mps2:
                u = u_cap_mps2
                capped = True
        chi_e = disturbance_chi_e(a_lead, a, self._tg, tau, eta, a_drv)
        collision = s <= 0.0
        out = StepOut(
            t,
            r_driver_s,
            eta,
            a_drv,
            w,
            h,
            u,
            a,
            v,
            v_lead,
            a_lead,
            s,
            ref,
            -e1m,
            -e2m,
            chi_e,
            sat_now,
            hold,
            collision,
        )
        if collision:
            self.collided = True
            return out
        self._prev_sat = sat_now or capped
        self.s, v_new, a_new = euler_update(s, v, a, u, v_lead, dt, tau)
        if v_new < 0.0 or (v_new == 0.0 and a_new < 0.0):  # stopped: no backward acceleration
            v_new = 0.0
            if a_new < 0.0:
                a_new = 0.0
        self.v, self.a = v_new, a_new
        self.k = k + 1
        return out
