"""Typed parameters of the vehicle-following core (one frozen dataclass per group, SI units).

Every field carries its valid range in ``metadata`` (``lo``/``hi`` with ``lo_open``/``hi_open``), used by
:func:`validate` and by the TOML loader in :mod:`control.config`. Defaults: control-spec.md section 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from control.errors import ControlError


def _p(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    doc: str = "",
) -> Any:
    return field(
        default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "doc": doc}
    )


@dataclass(frozen=True)
class SimParams:
    """Simulation clock."""

    dt_s: float = _p(0.01, 0.0, 1.0, lo_open=True, doc="integration step, s")
    duration_s: float = _p(
        100.0, 0.0, 1e6, lo_open=True, doc="scenario length of eq62/sudden/constant runs, s"
    )
    max_delay_s: float = _p(10.0, 0.0, 600.0, lo_open=True, doc="ring-buffer length; longer R are clamped, s")


@dataclass(frozen=True)
class IdmParams:
    """Driver model (IDM on the delayed state) and the constant-time-gap reference s* = s0 + T v."""

    s0_m: float = _p(3.0, 0.0, 100.0, doc="standstill gap, m")
    time_gap_s: float = _p(1.5, 0.0, 10.0, lo_open=True, doc="desired time gap T, s")
    a_max_mps2: float = _p(3.0, 0.0, 20.0, lo_open=True, doc="IDM maximum acceleration, m/s^2")
    b_comfort_mps2: float = _p(1.5, 0.0, 20.0, lo_open=True, doc="IDM comfortable deceleration, m/s^2")
    v_max_mps: float = _p(35.0, 0.0, 200.0, lo_open=True, doc="IDM desired speed, m/s")
    s_min_m: float = _p(0.1, 0.0, 10.0, lo_open=True, doc="floor of the delayed gap inside the IDM, m")


@dataclass(frozen=True)
class VehicleParams:
    """Follower plant: first-order actuator lag and limits."""

    tau_s: float = _p(0.3, 0.0, 10.0, lo_open=True, doc="actuator time constant, s")
    a_min_mps2: float = _p(-6.0, -50.0, 0.0, hi_open=True, doc="lower acceleration limit, m/s^2")
    a_max_mps2: float = _p(3.0, 0.0, 50.0, lo_open=True, doc="upper acceleration limit, m/s^2")
    limit_request: bool = field(
        default=True, metadata={"doc": "clip the machine request h to the limits (D13)"}
    )


@dataclass(frozen=True)
class AllocationParams:
    """Authority allocation eta_c(R) (paper eq 11) and the Km normalisation (D6)."""

    k1: float = _p(0.5, 0.0, 1.0, lo_open=True, doc="tanh amplitude, 1")
    k2: float = _p(3.0, 0.0, 100.0, lo_open=True, doc="tanh slope, 1/s")
    r_min_s: float = _p(0.1, 0.0, 10.0, doc="below this R the driver has full authority, s")
    r_mid_s: float = _p(1.0, 0.0, 10.0, doc="midpoint of the transition, s")
    r_max_s: float = _p(2.0, 0.0, 10.0, lo_open=True, doc="above this R the machine has full authority, s")
    eta_floor: float = _p(0.05, 0.0, 1.0, lo_open=True, doc="Km floor and anti-windup threshold, 1")
    kappa: float = _p(1.0, 0.0, 10.0, lo_open=True, doc="Km = kappa max(eta, eta_floor), 1")
    continuity_tol: float = _p(
        0.01, 0.0, 0.5, lo_open=True, doc="largest allowed jump of eta at Rmin/Rmax, 1"
    )


@dataclass(frozen=True)
class FtsmcParams:
    """Fast non-singular terminal sliding mode (eq 21, D7, D8); shared by FTSMC and A-FTSMC."""

    beta: float = _p(1.5, 0.0, 100.0, lo_open=True, doc="surface weight, s^q / m^(q-1)")
    delta: float = _p(1.25, 1.0, 1.5, hi_open=True, doc="q = delta + (1-delta) sgn(|E2| - eps), 1")
    eps: float = _p(1.0, 0.0, 100.0, lo_open=True, doc="q switching threshold on |E2|, m/s")
    alpha1: float = _p(1.0, 0.0, 100.0, doc="switching gain, m/s^2")
    alpha2: float = _p(1.0, 0.0, 100.0, doc="proportional surface gain, 1/s^2")
    b1: float = _p(1.0, 0.0, 100.0, doc="A(t) = b1 + b2 exp(-decay t): constant part, 1")
    b2: float = _p(2.0, 0.0, 100.0, doc="A(t) declining part, 1")
    decay_per_s: float = _p(0.5, 0.0, 100.0, doc="decay rate of A(t) (the paper's 'a'), 1/s")
    phi: float = _p(0.3, 0.0, 100.0, lo_open=True, doc="boundary layer of sat(psi) and sat(sigma) in A-FTSMC")
    literal_surface: bool = field(
        default=False,
        metadata={"doc": "paper's literal surface psi = E2 + beta |E2|^q sgn(E2) (D7; e1 uncontrolled)"},
    )


def _triple(default: tuple[float, float, float], doc: str) -> Any:
    return field(
        default=default,
        metadata={"lo": 0.0, "hi": 1e3, "lo_open": False, "hi_open": False, "doc": doc, "length": 3},
    )


@dataclass(frozen=True)
class AftsmcParams:
    """Adaptive integral sliding mode layer of A-FTSMC (eq 44-61, D9-D12)."""

    theta_per_s: float = _p(2.0, 0.0, 100.0, lo_open=True, doc="ISM decay rate, 1/s")
    k3: float = _p(1.0, 0.0, 100.0, doc="linear reaching gain, 1/s")
    k4: float = _p(0.5, 0.0, 100.0, doc="power reaching gain")
    p2: float = _p(0.5, 0.0, 1.0, lo_open=True, hi_open=True, doc="power of the reaching term, 1")
    rate: tuple[float, float, float] = _triple((0.5, 0.05, 0.2), "adaptation rates k0, k1, k2")
    kbar: tuple[float, float, float] = _triple((0.05, 0.005, 0.02), "push-up rates below alpha_xi")
    alpha_xi: tuple[float, float, float] = _triple((0.05, 0.005, 0.02), "projection floors of xi_hat")
    xi_init: tuple[float, float, float] = _triple((0.1, 0.01, 0.05), "initial xi_hat")
    ism_layer: bool = field(default=True, metadata={"doc": "false: ablation without the adaptive ISM layer"})


@dataclass(frozen=True)
class PidParams:
    """PID on the mirrored distance error (gains divided by Km)."""

    kp: float = _p(0.6, 0.0, 100.0, doc="proportional gain, 1/s^2")
    ki: float = _p(0.05, 0.0, 100.0, doc="integral gain, 1/s^3")
    kd: float = _p(1.6, 0.0, 100.0, doc="gain on E2, 1/s")


@dataclass(frozen=True)
class HinfParams:
    """H-infinity state feedback on [int E1, E1, E2] from the game Riccati equation."""

    q: tuple[float, float, float] = field(
        default=(0.05, 0.6, 0.5),
        metadata={
            "lo": 0.0,
            "hi": 1e6,
            "lo_open": True,
            "hi_open": False,
            "doc": "state weights diag(Q)",
            "length": 3,
        },
    )
    r: float = _p(1.0, 0.0, 1e6, lo_open=True, doc="control weight")
    g_factor: float = _p(1.5, 1.0, 100.0, hi_open=False, doc="g = g_factor * bisected minimum g, 1")
    g_lo: float = _p(0.01, 0.0, 1e6, lo_open=True, doc="bisection bracket, lower end")
    g_hi: float = _p(100.0, 0.0, 1e6, lo_open=True, doc="bisection bracket, upper end")
    iterations: int = _p(60, 1, 1000, doc="geometric bisection iterations")
    fixed_gain: bool = field(
        default=False,
        metadata={"doc": "fixed-gain variant designed for eta = 1: w = -K x, no 1/Km normalisation"},
    )


@dataclass(frozen=True)
class FailsafeParams:
    """What the live loop does when R is unknown."""

    reaction_time_s: float = _p(
        2.0, 0.0, 10.0, doc="conservative driver delay used in fail-safe (default Rmax), s"
    )
    stale_limit_s: float = _p(0.5, 0.0, 60.0, lo_open=True, doc="estimate age beyond which it is stale, s")


@dataclass(frozen=True)
class ControlConfig:
    """All parameter groups; TOML section names are the attribute names."""

    sim: SimParams = field(default_factory=SimParams)
    idm: IdmParams = field(default_factory=IdmParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    allocation: AllocationParams = field(default_factory=AllocationParams)
    ftsmc: FtsmcParams = field(default_factory=FtsmcParams)
    aftsmc: AftsmcParams = field(default_factory=AftsmcParams)
    pid: PidParams = field(default_factory=PidParams)
    hinf: HinfParams = field(default_factory=HinfParams)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)


SECTIONS: tuple[str, ...] = tuple(f.name for f in fields(ControlConfig))


def _check_number(key: str, value: float, meta: Any) -> None:
    if not math.isfinite(value):
        raise ControlError(f"{key} = {value!r} is not a finite number")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else ">="
        raise ControlError(f"{key} = {value!r} out of range: must be {op} {lo}")
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        op = "<" if meta.get("hi_open") else "<="
        raise ControlError(f"{key} = {value!r} out of range: must be {op} {hi}")


def validate_group(section: str, group: Any) -> None:
    """Check each field of one parameter group against its range; raise ControlError naming the key."""
    for f in fields(group):
        key = f"{section}.{f.name}"
        value = getattr(group, f.name)
        if isinstance(value, bool):
            continue
        if isinstance(value, tuple):
            if len(value) != f.metadata.get("length", len(value)):
                raise ControlError(f"{key} must have {f.metadata['length']} values, got {len(value)}")
            for i, item in enumerate(value):
                _check_number(f"{key}[{i}]", float(item), f.metadata)
        else:
            _check_number(key, float(value), f.metadata)


def eta_jumps(p: AllocationParams) -> tuple[float, float]:
    """Discontinuities of eta_c at Rmin and Rmax: (eta(Rmin) - 0, 1 - eta(Rmax))."""
    at_min = p.k1 * (1.0 + math.tanh(p.k2 * (p.r_min_s - p.r_mid_s)))
    at_max = p.k1 * (1.0 + math.tanh(p.k2 * (p.r_max_s - p.r_mid_s)))
    return at_min, 1.0 - at_max


def validate(cfg: ControlConfig) -> ControlConfig:
    """Range checks of every field plus the cross-field constraints; returns cfg unchanged when valid."""
    for name in SECTIONS:
        validate_group(name, getattr(cfg, name))
    a = cfg.allocation
    if not a.r_min_s < a.r_mid_s < a.r_max_s:
        raise ControlError(
            f"allocation.r_mid_s = {a.r_mid_s} must lie strictly between r_min_s = {a.r_min_s} "
            f"and r_max_s = {a.r_max_s}"
        )
    j_min, j_max = eta_jumps(a)
    if abs(j_min) > a.continuity_tol or abs(j_max) > a.continuity_tol:
        raise ControlError(
            f"allocation.k1 = {a.k1} (with k2 = {a.k2}) breaks the continuity of eta_c: "
            f"jump {j_min:.4f} at r_min_s, "
            f"{j_max:.4f} at r_max_s (allowed {a.continuity_tol})"
        )
    if cfg.sim.duration_s < 2 * cfg.sim.dt_s:
        raise ControlError(f"sim.duration_s = {cfg.sim.duration_s} must be at least two steps of sim.dt_s")
    if cfg.hinf.g_lo >= cfg.hinf.g_hi:
        raise ControlError(f"hinf.g_lo = {cfg.hinf.g_lo} must be below hinf.g_hi = {cfg.hinf.g_hi}")
    if cfg.failsafe.reaction_time_s > cfg.sim.max_delay_s:
        raise ControlError("failsafe.reaction_time_s exceeds sim.max_delay_s")
    return cfg
