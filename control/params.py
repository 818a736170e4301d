"""Typed parameters of the vehicle-following core (one frozen dataclass per group, SI units).

Every field is an :func:`control.infra.tomlconfig.setting`: default, description, unit and valid range, in one place
(the TOML loader in :mod:`control.config` and ``--print-config`` read them). :func:`validate` adds the
cross-field constraints. Defaults: control-spec.md section 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from control.errors import ControlError
from control.infra.tomlconfig import check, section, setting


@dataclass(frozen=True)
class SimParams:
    """Simulation clock."""

    dt_s: float = setting(0.01, "integration step (explicit Euler)", "s", lo=0.0, hi=1.0, lo_open=True)
    duration_s: float = setting(100.0, "length of the eq62/sudden/constant-R runs", "s", lo=0.0, hi=1e6, lo_open=True)
    max_delay_s: float = setting(10.0, "ring-buffer length; longer R are clamped", "s", lo=0.0, hi=600.0, lo_open=True)


@dataclass(frozen=True)
class IdmParams:
    """Driver model (IDM on the delayed state) and the constant-time-gap reference s* = s0 + T v."""

    s0_m: float = setting(3.0, "standstill gap", "m", lo=0.0, hi=100.0)
    time_gap_s: float = setting(1.5, "desired time gap T", "s", lo=0.0, hi=10.0, lo_open=True)
    a_max_mps2: float = setting(3.0, "IDM maximum acceleration", "m/s^2", lo=0.0, hi=20.0, lo_open=True)
    b_comfort_mps2: float = setting(1.5, "IDM comfortable deceleration", "m/s^2", lo=0.0, hi=20.0, lo_open=True)
    v_max_mps: float = setting(35.0, "IDM desired speed", "m/s", lo=0.0, hi=200.0, lo_open=True)
    s_min_m: float = setting(0.1, "floor of the delayed gap inside the IDM", "m", lo=0.0, hi=10.0, lo_open=True)


@dataclass(frozen=True)
class VehicleParams:
    """Follower plant: first-order actuator lag and limits."""

    tau_s: float = setting(0.3, "actuator time constant", "s", lo=0.0, hi=10.0, lo_open=True)
    a_min_mps2: float = setting(-6.0, "lower acceleration limit", "m/s^2", lo=-50.0, hi=0.0, hi_open=True)
    a_max_mps2: float = setting(3.0, "upper acceleration limit", "m/s^2", lo=0.0, hi=50.0, lo_open=True)
    limit_request: bool = setting(True, "clip the machine request h to the limits (D13); false = unbounded")


@dataclass(frozen=True)
class AllocationParams:
    """Authority allocation eta_c(R) = 0 | k1 (1 + tanh(k2 (R - r_mid))) | 1 (paper eq 11), Km normalisation."""

    k1: float = setting(0.5, "tanh amplitude", "1", lo=0.0, hi=1.0, lo_open=True)
    k2: float = setting(3.0, "tanh slope", "1/s", lo=0.0, hi=100.0, lo_open=True)
    r_min_s: float = setting(0.1, "below this R the driver has full authority", "s", lo=0.0, hi=10.0)
    r_mid_s: float = setting(1.0, "midpoint of the transition", "s", lo=0.0, hi=10.0)
    r_max_s: float = setting(2.0, "above this R the machine has full authority", "s", lo=0.0, hi=10.0, lo_open=True)
    eta_floor: float = setting(
        0.05, "Km floor; below it adaptation is held (anti-windup)", "1", lo=0.0, hi=1.0, lo_open=True
    )
    kappa: float = setting(1.0, "Km = kappa max(eta, eta_floor)", "1", lo=0.0, hi=10.0, lo_open=True)
    continuity_tol: float = setting(
        0.01, "largest jump of eta accepted at r_min_s/r_max_s", "1", lo=0.0, hi=0.5, lo_open=True
    )


@dataclass(frozen=True)
class FtsmcParams:
    """NTSM surface psi = E1 + beta |E2|^q sgn(E2) (eq 21, D7, D8); shared by FTSMC and A-FTSMC."""

    beta: float = setting(1.5, "surface weight", "s^q/m^(q-1)", lo=0.0, hi=100.0, lo_open=True)
    delta: float = setting(1.25, "q = delta + (1-delta) sgn(|E2| - eps)", "1", lo=1.0, hi=1.5, hi_open=True)
    eps: float = setting(1.0, "q switching threshold on |E2|", "m/s", lo=0.0, hi=100.0, lo_open=True)
    alpha1: float = setting(1.0, "switching gain", "m/s^2", lo=0.0, hi=100.0)
    alpha2: float = setting(1.0, "proportional surface gain", "1/s^2", lo=0.0, hi=100.0)
    b1: float = setting(1.0, "A(t) = b1 + b2 exp(-decay_per_s t): constant part", "1", lo=0.0, hi=100.0)
    b2: float = setting(2.0, "A(t): declining part", "1", lo=0.0, hi=100.0)
    decay_per_s: float = setting(0.5, "decay rate of A(t) (the paper's 'a')", "1/s", lo=0.0, hi=100.0)
    phi: float = setting(
        0.3, "boundary layer of sat(psi) and sat(sigma) in A-FTSMC", "1", lo=0.0, hi=100.0, lo_open=True
    )
    literal_surface: bool = setting(False, "the paper's literal psi = E2 + beta |E2|^q sgn(E2) (D7; e1 uncontrolled)")


@dataclass(frozen=True)
class AftsmcParams:
    """Adaptive integral sliding mode layer of A-FTSMC (eq 44-61, D9-D12)."""

    theta_per_s: float = setting(2.0, "ISM decay rate", "1/s", lo=0.0, hi=100.0, lo_open=True)
    k3: float = setting(1.0, "linear reaching gain", "1/s", lo=0.0, hi=100.0)
    k4: float = setting(0.5, "power reaching gain", "1", lo=0.0, hi=100.0)
    p2: float = setting(0.5, "power of the reaching term", "1", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    rate: tuple[float, float, float] = setting((0.5, 0.05, 0.2), "adaptation rates k0, k1, k2", lo=0.0, hi=1e3)
    kbar: tuple[float, float, float] = setting((0.05, 0.005, 0.02), "push-up rates below alpha_xi", lo=0.0, hi=1e3)
    alpha_xi: tuple[float, float, float] = setting((0.05, 0.005, 0.02), "projection floors of xi_hat", lo=0.0, hi=1e3)
    xi_init: tuple[float, float, float] = setting((0.1, 0.01, 0.05), "initial xi_hat", lo=0.0, hi=1e3)
    ism_layer: bool = setting(True, "false: ablation without the adaptive ISM layer")


@dataclass(frozen=True)
class PidParams:
    """PID on the mirrored distance error: w = -(kp E1 + ki int E1 + kd E2) / Km."""

    kp: float = setting(0.6, "proportional gain", "1/s^2", lo=0.0, hi=100.0)
    ki: float = setting(0.05, "integral gain", "1/s^3", lo=0.0, hi=100.0)
    kd: float = setting(1.6, "gain on E2", "1/s", lo=0.0, hi=100.0)


@dataclass(frozen=True)
class HinfParams:
    """H-infinity state feedback on [int E1, E1, E2] from the game Riccati equation."""

    q: tuple[float, float, float] = setting((0.05, 0.6, 0.5), "state weights diag(Q)", lo=0.0, hi=1e6, lo_open=True)
    r: float = setting(1.0, "control weight", "1", lo=0.0, hi=1e6, lo_open=True)
    g_factor: float = setting(1.5, "g = g_factor * bisected minimum g", "1", lo=1.0, hi=100.0)
    g_lo: float = setting(0.01, "bisection bracket, lower end", "1", lo=0.0, hi=1e6, lo_open=True)
    g_hi: float = setting(100.0, "bisection bracket, upper end", "1", lo=0.0, hi=1e6, lo_open=True)
    iterations: int = setting(60, "geometric bisection iterations", lo=1, hi=1000)
    fixed_gain: bool = setting(False, "fixed-gain variant designed for eta = 1: w = -K x, no 1/Km normalisation")


@dataclass(frozen=True)
class FailsafeParams:
    """What the simulated driver does while R is unknown (the staleness limit is the bridge's, [bridge])."""

    reaction_time_s: float = setting(
        2.0, "driver delay assumed while R is unknown (eta = 1 then); default Rmax", "s", lo=0.0, hi=10.0
    )


@dataclass(frozen=True)
class ResponseParams:
    """The vehicle's response to the driver states: eta floors and the minimum-risk manoeuvre (control/response.py).

    Authority: eta = max(eta_c(R), floor), the floor being the largest of the values below that the driver's
    condition calls for (warning level, distraction, fatigue level, unobserved). An unresponsive driver starts the
    minimum-risk manoeuvre (MRM). The floors are chosen here: each raises eta to at least the eta_c(R) of a
    slower driver (eta_c = 0.3 at R ~ 0.86 s, 0.5 at Rmid = 1 s, 0.7 at R ~ 1.14 s); a driver who cannot respond
    (sleep, critical, unobserved) gets eta = 1, as in fail-safe.
    """

    enabled: bool = setting(True, "false: R alone sets eta and an unresponsive driver starts no MRM (the paper)")
    eta_pre_alert: float = setting(0.3, "eta floor at warning level pre_alert (chosen)", "1", lo=0.0, hi=1.0)
    eta_alert: float = setting(0.6, "eta floor at warning level alert (chosen)", "1", lo=0.0, hi=1.0)
    eta_critical: float = setting(1.0, "eta floor at warning level critical (chosen: as fail-safe)", "1", lo=0, hi=1)
    eta_distracted: float = setting(
        0.5, "eta floor while distracted (long glance or time-sharing; chosen: eta_c at Rmid)", "1", lo=0.0, hi=1.0
    )
    eta_drowsy: float = setting(0.3, "eta floor at fatigue level drowsy (chosen)", "1", lo=0.0, hi=1.0)
    eta_microsleep: float = setting(0.7, "eta floor at fatigue level microsleep (chosen)", "1", lo=0.0, hi=1.0)
    eta_sleep: float = setting(1.0, "eta floor at fatigue level sleep (chosen: eyes closed)", "1", lo=0.0, hi=1.0)
    eta_unobserved: float = setting(
        1.0, "eta floor while the driver is unobserved (no face; chosen: as fail-safe)", "1", lo=0.0, hi=1.0
    )
    mrm_decel_mps2: float = setting(
        2.0,
        "MRM deceleration: the stop target's limit (chosen: a comfortable stop, below ISO 15622's ACC mean"
        " deceleration limit of 3.5 m/s^2; the following law may brake harder when the lead demands it)",
        "m/s^2",
        lo=0.0,
        hi=10.0,
        lo_open=True,
    )
    mrm_jerk_mps3: float = setting(
        1.0,
        "MRM jerk: the stop target ramps to -mrm_decel_mps2 at this rate (chosen: below ISO 15622's ACC"
        " jerk limit of 2.5 m/s^3)",
        "m/s^3",
        lo=0.0,
        hi=100.0,
        lo_open=True,
    )
    stop_speed_mps: float = setting(
        0.1, "MRM: at or below this speed the car is stopped: held stop (chosen)", "m/s", lo=0.0, hi=5.0, lo_open=True
    )
    release_s: float = setting(
        3.0,
        "MRM / held stop end only after the driver was responsive (states present, not unresponsive, valid R)"
        " this long without a break (chosen)",
        "s",
        lo=0.0,
        hi=600.0,
    )


@dataclass(frozen=True)
class SumoParams:
    """[sumo]: the Eclipse SUMO plant (``--plant sumo``, the ``hmvfas[sumo]`` extra; control/sumo/)."""

    seed: int = setting(42, "SUMO's random seed (--seed): the same seed, the same traffic", lo=0, hi=2**31 - 1)
    step_method: str = setting(
        "euler",
        "SUMO's position update: euler (SUMO's default; the ego moves as the built-in plant's explicit Euler) or"
        " ballistic (exact under the held acceleration)",
        choices=("euler", "ballistic"),
    )
    lookahead_m: float = setting(
        200.0,
        "range of the ego's leader search (a radar's); no vehicle within it: a virtual lead at this range",
        "m",
        lo=1.0,
        hi=5000.0,
    )
    view_radius_m: float = setting(200.0, "Rerun's top-down view: vehicles within this distance", "m", lo=1.0, hi=5e3)
    vehicle_length_m: float = setting(
        5.0, "length of the ego and the scripted lead (SUMO's passenger car)", "m", lo=0.5, hi=30.0
    )
    traci: bool = setting(False, "true: TraCI (a sumo process over a socket) instead of libsumo in-process")


@dataclass(frozen=True)
class ControlConfig:
    """All parameter groups; TOML section names are the attribute names."""

    sim: SimParams = section(SimParams)
    idm: IdmParams = section(IdmParams)
    vehicle: VehicleParams = section(VehicleParams)
    allocation: AllocationParams = section(AllocationParams)
    ftsmc: FtsmcParams = section(FtsmcParams)
    aftsmc: AftsmcParams = section(AftsmcParams)
    pid: PidParams = section(PidParams)
    hinf: HinfParams = section(HinfParams)
    failsafe: FailsafeParams = section(FailsafeParams)
    response: ResponseParams = section(ResponseParams)
    sumo: SumoParams = section(SumoParams)


def eta_jumps(p: AllocationParams) -> tuple[float, float]:
    """Discontinuities of eta_c at Rmin and Rmax: (eta(Rmin) - 0, 1 - eta(Rmax))."""
    at_min = p.k1 * (1.0 + math.tanh(p.k2 * (p.r_min_s - p.r_mid_s)))
    at_max = p.k1 * (1.0 + math.tanh(p.k2 * (p.r_max_s - p.r_mid_s)))
    return at_min, 1.0 - at_max


def validate(cfg: ControlConfig) -> ControlConfig:
    """Range checks of every field plus the cross-field constraints; returns cfg unchanged when valid."""
    check(cfg, ControlError)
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
    rp = cfg.response
    if not rp.eta_pre_alert <= rp.eta_alert <= rp.eta_critical:
        raise ControlError("response: need eta_pre_alert <= eta_alert <= eta_critical")
    if not rp.eta_drowsy <= rp.eta_microsleep <= rp.eta_sleep:
        raise ControlError("response: need eta_drowsy <= eta_microsleep <= eta_sleep")
    if rp.mrm_decel_mps2 > -cfg.vehicle.a_min_mps2:
        raise ControlError(
            f"response.mrm_decel_mps2 = {rp.mrm_decel_mps2} exceeds the vehicle's braking limit "
            f"-vehicle.a_min_mps2 = {-cfg.vehicle.a_min_mps2}"
        )
    return cfg
