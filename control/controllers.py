"""Scalar controllers on the mirrored error E = -e (D5): one interface, floats and ``math`` only (fast).

``command(t, E1, E2, Km, hold)`` returns the normalised law output w (the engine turns it into the request
h = a + (tau/T) w). Gains and integrators are read before their update in the same step; ``hold`` (eta below
eta_floor or the previous request saturated) freezes adaptation and integrators (anti-windup, D12).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Protocol

from control.errors import ControlError
from control.hinf import design
from control.params import ControlConfig, HinfParams

CONTROLLERS = ("driver", "a-ftsmc", "ftsmc", "pid", "hinf")
ABLATIONS = ("a-ftsmc-no-ism",)
ALL_NAMES = CONTROLLERS + ABLATIONS


def sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def sat(x: float, phi: float) -> float:
    """x/phi inside |x| <= phi, else sgn(x)."""
    if x > phi:
        return 1.0
    if x < -phi:
        return -1.0
    return x / phi


class Controller(Protocol):
    name: str

    def command(self, t_s: float, e1: float, e2: float, km: float, hold: bool) -> float: ...

    def gains(self) -> tuple[float, ...]: ...


class NullController:
    """'driver': no machine (eta is 0, w unused)."""

    name = "driver"

    def command(self, t_s: float, e1: float, e2: float, km: float, hold: bool) -> float:
        return 0.0

    def gains(self) -> tuple[float, ...]:
        return ()


class SlidingMode:
    """NTSM (FTSMC eq 21) with optional adaptive ISM layer (A-FTSMC eq 57-61).

    ``smooth``: sat(psi, phi) instead of sgn(psi); ``ism``: add h_a with the projected adaptive laws.
    """

    __slots__ = (
        "literal",
        "_alpha_xi",
        "_c0",
        "_dt",
        "_holding",
        "_kbar",
        "_rate",
        "_sigma_held",
        "_sigma_last",
        "_started",
        "_t0",
        "_xi",
        "_z",
        "a1",
        "a2",
        "b1",
        "b2",
        "beta",
        "decay",
        "delta",
        "eps",
        "ism",
        "literal",
        "k3",
        "k4",
        "name",
        "p2",
        "phi",
        "smooth",
        "theta",
    )

    def __init__(self, cfg: ControlConfig, name: str, smooth: bool, ism: bool) -> None:
        f, m = cfg.ftsmc, cfg.aftsmc
        self.name = name
        self.smooth, self.ism = smooth, ism
        self.literal = f.literal_surface
        self.beta, self.delta, self.eps = f.beta, f.delta, f.eps
        self.a1, self.a2, self.b1, self.b2, self.decay, self.phi = (
            f.alpha1,
            f.alpha2,
            f.b1,
            f.b2,
            f.decay_per_s,
            f.phi,
        )
        self.theta, self.k3, self.k4, self.p2 = m.theta_per_s, m.k3, m.k4, m.p2
        self._rate, self._kbar, self._alpha_xi = m.rate, m.kbar, m.alpha_xi
        self._xi = list(m.xi_init)
        self._dt = cfg.sim.dt_s
        self._z = 0.0
        self._c0 = 0.0
        self._t0 = 0.0
        self._started = False
        self._holding = False
        self._sigma_held = 0.0
        self._sigma_last = 0.0

    def gains(self) -> tuple[float, ...]:
        return tuple(self._xi) if self.ism else ()

    def command(self, t_s: float, e1: float, e2: float, km: float, hold: bool) -> float:
        ae2 = abs(e2)
        s2 = 1.0 if e2 > 0.0 else (-1.0 if e2 < 0.0 else 0.0)
        d = ae2 - self.eps
        q = self.delta + (1.0 - self.delta) * (1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0))
        psi = (e2 if self.literal else e1) + self.beta * ae2**q * s2
        if self.smooth:
            phi = self.phi
            sw = 1.0 if psi > phi else (-1.0 if psi < -phi else psi / phi)
        else:
            sw = 1.0 if psi > 0.0 else (-1.0 if psi < 0.0 else 0.0)
        gain_t = self.b1 + self.b2 * math.exp(-self.decay * t_s)
        hn: float = -(self.a2 * psi + gain_t * self.a1 * sw + ae2 ** (2.0 - q) * s2 / (self.beta * q)) / km
        if not self.ism:
            return hn
        if not self._started:
            self._started = True
            self._c0 = e2 + self._z
            self._t0 = t_s
        ex = math.exp(-self.theta * (t_s - self._t0))
        c0 = self._c0
        if hold:
            if not self._holding:
                self._holding = True
                self._sigma_held = self._sigma_last
            sigma = self._sigma_held
            self._z = sigma - e2 + ex * c0
        else:
            self._holding = False
            sigma = e2 + self._z - ex * c0
        phi = self.phi
        ss = 1.0 if sigma > phi else (-1.0 if sigma < -phi else sigma / phi)
        asig = abs(sigma)
        xi = self._xi
        ae1 = abs(e1)
        robust = xi[0] + xi[1] * ae1 + xi[2] * ae2
        ha: float = (
            -(self.k3 * sigma + self.k4 * asig**self.p2 * ss + abs(self.theta * ex * c0) * ss + robust * ss)
            / km
        )
        if not hold:
            dt = self._dt
            ds = asig - phi
            sd = 1.0 if ds > 0.0 else (-1.0 if ds < 0.0 else 0.0)
            rate, kbar, floor = self._rate, self._kbar, self._alpha_xi
            reg = (1.0, ae1, ae2)
            for i in range(3):
                if xi[i] > floor[i]:
                    xi[i] += dt * rate[i] * asig * reg[i] * sd
                else:
                    xi[i] += dt * kbar[i]
            self._z += dt * (-km * hn)
        self._sigma_last = sigma
        return ha + hn


class Pid:
    """w = -(Kp E1 + Ki I + Kd E2) / Km with conditional integration."""

    __slots__ = ("_dt", "_i", "kd", "ki", "kp", "name")

    def __init__(self, cfg: ControlConfig) -> None:
        self.name = "pid"
        self.kp, self.ki, self.kd = cfg.pid.kp, cfg.pid.ki, cfg.pid.kd
        self._dt = cfg.sim.dt_s
        self._i = 0.0

    def gains(self) -> tuple[float, ...]:
        return ()

    def command(self, t_s: float, e1: float, e2: float, km: float, hold: bool) -> float:
        w = -(self.kp * e1 + self.ki * self._i + self.kd * e2) / km
        if not hold:
            self._i += self._dt * e1
        return w


class Hinf:
    """w = -(K [I, E1, E2]) / Km with K from the game Riccati design; conditional integration of I."""

    __slots__ = ("_dt", "_i", "fixed", "k0", "k1", "k2", "name")

    def __init__(self, cfg: ControlConfig, gain: tuple[float, float, float] | None = None) -> None:
        self.name = "hinf"
        self.k0, self.k1, self.k2 = gain if gain is not None else hinf_gain(cfg)
        self.fixed = cfg.hinf.fixed_gain
        self._dt = cfg.sim.dt_s
        self._i = 0.0

    def gains(self) -> tuple[float, ...]:
        return ()

    def command(self, t_s: float, e1: float, e2: float, km: float, hold: bool) -> float:
        w = -(self.k0 * self._i + self.k1 * e1 + self.k2 * e2) / (1.0 if self.fixed else km)
        if not hold:
            self._i += self._dt * e1
        return w


@lru_cache(maxsize=64)
def _design_gain(p: HinfParams) -> tuple[float, float, float]:
    return design(p).gain


def hinf_gain(cfg: ControlConfig) -> tuple[float, float, float]:
    """K of the H-inf design (memoised on the frozen H-inf parameters; a pure function of them)."""
    return _design_gain(cfg.hinf)


def check_name(name: str) -> str:
    if name not in ALL_NAMES:
        raise ControlError(f"unknown controller {name!r} (choose {', '.join(ALL_NAMES)} or all)")
    return name


def make_controller(name: str, cfg: ControlConfig) -> Controller:
    check_name(name)
    if name == "driver":
        return NullController()
    if name == "a-ftsmc":
        return SlidingMode(cfg, name, smooth=True, ism=cfg.aftsmc.ism_layer)
    if name == "a-ftsmc-no-ism":
        return SlidingMode(cfg, name, smooth=True, ism=False)
    if name == "ftsmc":
        return SlidingMode(cfg, name, smooth=False, ism=False)
    if name == "pid":
        return Pid(cfg)
    return Hinf(cfg)
