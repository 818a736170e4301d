"""Run a :class:`~control.suite.catalogue.DriveScenario` through the live controller
(:class:`control.loop.SharedControlLoop`, the code the controller process runs) and check its expectations."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from control.lead import LeadProfile, constant_lead, eq62_lead, from_speeds
from control.loop import SharedControlLoop
from control.params import ControlConfig
from control.plant import Plant
from control.response import authority_floor
from control.suite.catalogue import DriveScenario, Expect, Never
from control.suite.driver import LOOKS, SyntheticDriver
from control.types import MODES, WARNING_LEVELS, DriverCondition, Mode, ModeChange

V = TypeVar("V")
STATES = ("distracted", "microsleep", "sleep", "unobserved", "unresponsive")
DECEL_TOL_MPS2 = 1e-9
STALE_REASON = "estimate stale"


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class Timeline:
    """Per-step values of one scenario run (arrays of equal length)."""

    t_s: NDArray[np.float64]
    look: NDArray[np.int8]  # index into LOOKS
    reaction_s: NDArray[np.float64]  # NaN = unknown or stale
    warning: NDArray[np.int8]  # index into WARNING_LEVELS
    states: dict[str, NDArray[np.bool_]]
    awareness: NDArray[np.float64]  # NaN = no states sent
    eta: NDArray[np.float64]
    eta_floor: NDArray[np.float64]
    mode: NDArray[np.int8]  # index into MODES
    hazard: NDArray[np.bool_]
    speed_mps: NDArray[np.float64]
    lead_speed_mps: NDArray[np.float64]
    gap_m: NDArray[np.float64]
    a_applied_mps2: NDArray[np.float64]
    a_mps2: NDArray[np.float64]
    collision: bool


@dataclass
class ScenarioResult:
    scenario: DriveScenario
    timeline: Timeline
    checks: list[Check]
    transitions: list[ModeChange]
    first_s: dict[str, float | None] = field(default_factory=dict)  # first time of each warning/state/mode
    plant: str = "builtin"  # the plant it ran on (control/plant.py)
    traffic: bool = False  # driven among SUMO traffic (control/suite/traffic.py)
    extra: dict[str, object] = field(default_factory=dict)  # a traffic scenario's measurements

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


def piecewise(schedule: tuple[tuple[float, V], ...], t_s: float) -> V:
    """The value of a (start_s, value) schedule at ``t_s`` (the first value before the first start)."""
    value = schedule[0][1]
    for start, v in schedule:
        if t_s + 1e-9 >= start:
            value = v
        else:
            break
    return value


def lead_for(sc: DriveScenario, cfg: ControlConfig) -> LeadProfile:
    if sc.lead == "eq62":
        return eq62_lead(cfg.sim.dt_s, sc.duration_s)
    if sc.lead == "brake":
        n = int(round(sc.duration_s / cfg.sim.dt_s)) + 1
        t = np.arange(n + 1, dtype=np.float64) * cfg.sim.dt_s
        v = sc.lead_speed_mps - sc.lead_brake_mps2 * np.clip(t - sc.lead_brake_at_s, 0.0, None)
        return from_speeds("brake", cfg.sim.dt_s, np.clip(v, 0.0, None))
    return constant_lead(sc.lead_speed_mps, cfg.sim.dt_s, sc.duration_s)


def simulate(
    sc: DriveScenario, cfg: ControlConfig, controller: str = "a-ftsmc", plant: Plant | None = None
) -> tuple[Timeline, list[ModeChange]]:
    """One run: the synthetic driver's condition and the scheduled R each step, through the loop's step.
    ``plant``: the world (default the built-in point mass behind the scenario's lead); the caller closes it."""
    lead = lead_for(sc, cfg)
    loop = SharedControlLoop(lead, controller, cfg, plant=plant)
    driver = SyntheticDriver()
    n = lead.n_steps
    dt = cfg.sim.dt_s
    cols: dict[str, list[float]] = {
        k: [] for k in ("t", "look", "r", "w", "aw", "eta", "fl", "m", "hz", "v", "vl", "gap", "u", "a")
    }
    st: dict[str, list[bool]] = {k: [] for k in STATES}
    collision = False
    for k in range(n):
        t = k * dt
        look = piecewise(sc.looks, t)
        cond: DriverCondition | None = driver.step(t, look)
        r = piecewise(sc.reaction, t)
        reason = None
        r_s: float | None = None
        if isinstance(r, str):  # STALE
            reason, cond = STALE_REASON, None
        elif r is not None:
            r_s = float(r)
        if sc.schema1:
            cond = None
        s = loop.step(r_s, reason, cond)
        floor = authority_floor(cond, cfg.response)[0] if cfg.response.enabled else 0.0
        cols["t"].append(s.sim_time_s)
        cols["look"].append(LOOKS.index(look))
        cols["r"].append(math.nan if r_s is None else r_s)
        cols["w"].append(0 if cond is None else WARNING_LEVELS.index(cond.warning_level))
        cols["aw"].append(math.nan if cond is None else cond.awareness)
        cols["eta"].append(s.eta)
        cols["fl"].append(floor)
        cols["m"].append(MODES.index(s.mode))
        cols["hz"].append(float(s.hazard))
        cols["v"].append(s.speed_mps)
        cols["vl"].append(s.lead_speed_mps)
        cols["gap"].append(s.gap_m)
        cols["u"].append(s.a_applied_mps2)
        cols["a"].append(s.a_mps2)
        st["distracted"].append(cond is not None and cond.distracted)
        st["microsleep"].append(cond is not None and cond.fatigue_level == "microsleep")
        st["sleep"].append(cond is not None and cond.fatigue_level == "sleep")
        st["unobserved"].append(cond is not None and cond.unobserved)
        st["unresponsive"].append(cond is not None and cond.unresponsive)
        if s.collision:
            collision = True
            break
        if loop.finished:
            break
    f = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
    tl = Timeline(
        t_s=f["t"],
        look=f["look"].astype(np.int8),
        reaction_s=f["r"],
        warning=f["w"].astype(np.int8),
        states={k: np.asarray(v, dtype=np.bool_) for k, v in st.items()},
        awareness=f["aw"],
        eta=f["eta"],
        eta_floor=f["fl"],
        mode=f["m"].astype(np.int8),
        hazard=f["hz"].astype(np.bool_),
        speed_mps=f["v"],
        lead_speed_mps=f["vl"],
        gap_m=f["gap"],
        a_applied_mps2=f["u"],
        a_mps2=f["a"],
        collision=collision,
    )
    return tl, list(loop.transitions)


def holds(tl: Timeline, kind: str, value: str) -> NDArray[np.bool_]:
    """Per step: does ``value`` of ``kind`` hold (see :class:`~control.suite.catalogue.Expect`)?"""
    if kind == "warning":
        if value not in WARNING_LEVELS:
            raise ValueError(f"unknown warning level {value!r}")
        out: NDArray[np.bool_] = tl.warning >= WARNING_LEVELS.index(value)
        return out
    if kind == "mode":
        if value not in MODES:
            raise ValueError(f"unknown mode {value!r}")
        out = tl.mode == MODES.index(value)
        return out
    if value not in tl.states:
        raise ValueError(f"unknown driver state {value!r} (one of {', '.join(STATES)})")
    return tl.states[value]


def _window(tl: Timeline, lo: float, hi: float) -> NDArray[np.bool_]:
    out: NDArray[np.bool_] = (tl.t_s >= lo - 1e-9) & (tl.t_s <= hi + 1e-9)
    return out


def _first(tl: Timeline, mask: NDArray[np.bool_]) -> float | None:
    idx = np.flatnonzero(mask)
    return float(tl.t_s[idx[0]]) if idx.size else None


def check_expect(tl: Timeline, e: Expect) -> Check:
    t = _first(tl, holds(tl, e.kind, e.value) & _window(tl, e.after_s, math.inf))
    ok = t is not None and t <= e.by_s + 1e-9
    got = "never" if t is None else f"at {t:.2f} s"
    after = f" after {e.after_s:g} s" if e.after_s else ""
    return Check(f"{e.kind} {e.value} by {e.by_s:g} s", ok, f"first{after} {got}")


def check_never(tl: Timeline, e: Never) -> Check:
    t = _first(tl, holds(tl, e.kind, e.value) & _window(tl, e.from_s, e.until_s))
    span = (
        ""
        if (e.from_s == 0.0 and math.isinf(e.until_s))
        else (f" in [{e.from_s:g}, {'end' if math.isinf(e.until_s) else format(e.until_s, 'g')}] s")
    )
    return Check(f"no {e.kind} {e.value}{span}", t is None, "none" if t is None else f"at {t:.2f} s")


def first_times(tl: Timeline) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for w in WARNING_LEVELS[1:]:
        out[w] = _first(tl, holds(tl, "warning", w))
    for s in STATES:
        out[s] = _first(tl, tl.states[s])
    for m in MODES:
        out[m] = _first(tl, holds(tl, "mode", m))
    return out


def mrm_max_decel_mps2(tl: Timeline) -> float:
    """Largest deceleration commanded and reached while in mrm or held_stop (0 when never), m/s^2."""
    mask = (tl.mode == MODES.index("mrm")) | (tl.mode == MODES.index("held_stop"))
    if not mask.any():
        return 0.0
    return float(max(0.0, -min(tl.a_applied_mps2[mask].min(), tl.a_mps2[mask].min())))


def evaluate(
    sc: DriveScenario, cfg: ControlConfig, controller: str = "a-ftsmc", plant: Plant | None = None
) -> ScenarioResult:
    """Run ``sc`` (on ``plant``, default the built-in one) and check every expectation, no collision, the end
    state and (where asked) the MRM's deceleration limit ``response.mrm_decel_mps2``."""
    tl, transitions = simulate(sc, cfg, controller, plant)
    checks = [check_expect(tl, e) for e in sc.expects] + [check_never(tl, e) for e in sc.nevers]
    for e in sc.etas:
        k = int(round(e.t_s / cfg.sim.dt_s))
        got = float(tl.eta[k]) if k < tl.eta.shape[0] else math.nan
        checks.append(Check(f"eta >= {e.eta:g} at {e.t_s:g} s", got >= e.eta - 1e-9, f"eta {got:.3f}"))
    checks.append(Check("no collision", not tl.collision, f"min gap {float(tl.gap_m.min()):.2f} m"))
    s0 = cfg.idm.s0_m
    checks.append(Check(f"gap >= s0 = {s0:g} m", float(tl.gap_m.min()) >= s0, f"min gap {float(tl.gap_m.min()):.2f} m"))
    end_mode: Mode = MODES[int(tl.mode[-1])]
    if sc.end_mode is not None:
        checks.append(Check(f"ends in {sc.end_mode}", end_mode == sc.end_mode, f"ends in {end_mode}"))
    if sc.end_stopped:
        v, hz = float(tl.speed_mps[-1]), bool(tl.hazard[-1])
        checks.append(Check("ends stopped, hazard on", v == 0.0 and hz, f"speed {v:.3f} m/s, hazard {hz}"))
    if sc.check_decel_limit:
        lim = cfg.response.mrm_decel_mps2
        got = mrm_max_decel_mps2(tl)
        checks.append(Check(f"MRM deceleration <= {lim:g} m/s^2", got <= lim + DECEL_TOL_MPS2, f"max {got:.3f}"))
    name = plant.name if plant is not None else "builtin"
    return ScenarioResult(sc, tl, checks, transitions, first_times(tl), name, plant.traffic if plant else False)


def to_dict(res: ScenarioResult) -> dict[str, object]:
    """JSON-ready summary of one result."""
    tl = res.timeline
    return {
        "name": res.scenario.name,
        "description": res.scenario.description,
        "passed": res.passed,
        "lead": res.scenario.lead,
        "duration_s": res.scenario.duration_s,
        "checks": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in res.checks],
        "first_s": res.first_s,
        "transitions": [
            {"t_s": round(t.t_s, 6), "from": t.from_mode, "to": t.to_mode, "reason": t.reason} for t in res.transitions
        ],
        "collision": tl.collision,
        "min_gap_m": float(tl.gap_m.min()),
        "mrm_max_decel_mps2": mrm_max_decel_mps2(tl),
        "end_mode": MODES[int(tl.mode[-1])],
        "end_speed_mps": float(tl.speed_mps[-1]),
        "end_hazard": bool(tl.hazard[-1]),
        "plant": res.plant,
        "traffic": res.traffic,
        **res.extra,
    }
