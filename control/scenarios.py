"""Scenarios: a lead profile plus a reaction-time schedule R(t_k) on the step grid (NaN = unknown) and, from a
trace with driver states, the driver condition of each step."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from control.csvio import ReactionTrace, read_lead_csv, read_reaction_trace
from control.errors import ControlError
from control.lead import LeadProfile, eq62_lead, resample_lead
from control.params import ControlConfig
from control.replay import (
    DEFAULT_STALE_LIMIT_S,
    replay_schedule,
    shortfall_warning,
    start_trace,
    step_conditions,
)
from control.types import DriverCondition

SCENARIO_NAMES = ("eq62", "sudden")


def sudden_reaction(t_s: float) -> float:
    """Sudden-change R(t): 0.2 s until 40 s, cosine ramp to 2.0 s over 40-50 s, then 2.0 s."""
    if t_s < 40.0:
        return 0.2
    if t_s < 50.0:
        return 0.2 + 1.8 * (1.0 - math.cos(math.pi * (t_s - 40.0) / 10.0)) / 2.0
    return 2.0


def check_reaction_time(r_s: float) -> float:
    if not math.isfinite(r_s) or r_s < 0.0:
        raise ControlError(f"reaction time must be a finite number >= 0 s, got {r_s!r}")
    return float(r_s)


@dataclass(frozen=True)
class Scenario:
    """``reaction_s[k]`` is R at step k (NaN = unknown -> fail-safe); ``label`` names the R schedule."""

    name: str
    lead: LeadProfile
    reaction_s: NDArray[np.float64]
    label: str
    constant_r_s: float | None = None
    warning: str | None = None  # e.g. the reaction trace ends before the scenario
    # the driver condition at step k (a trace with driver states); None: R alone decides (schema-1 behaviour)
    conditions: tuple[DriverCondition | None, ...] | None = None


def constant_scenario(lead: LeadProfile, r_s: float, name: str | None = None) -> Scenario:
    r = check_reaction_time(r_s)
    return Scenario(
        name=name or lead.name, lead=lead, reaction_s=np.full(lead.n_steps, r), label=f"{r:g}", constant_r_s=r
    )


def sudden_scenario(cfg: ControlConfig) -> Scenario:
    lead = eq62_lead(cfg.sim.dt_s, cfg.sim.duration_s)
    r = np.array([sudden_reaction(t) for t in lead.times()])
    return Scenario(name="sudden", lead=lead, reaction_s=r, label="sudden")


def trace_scenario(
    lead: LeadProfile,
    trace: ReactionTrace,
    name: str | None = None,
    stale_limit_s: float = DEFAULT_STALE_LIMIT_S,
) -> Scenario:
    """R on the step grid by the replay rules of :mod:`control.replay` (the same as ``control
    --reaction-trace``): t = 0 at the first row, unknown past the end or when stale; the trace's driver
    states, if any, by the same rules."""
    sched = replay_schedule(trace, lead.times(), stale_limit_s=stale_limit_s)
    conds = step_conditions(trace, sched)
    return Scenario(
        name=name or lead.name,
        lead=lead,
        reaction_s=sched.reaction_s,
        label=f"trace:{Path(trace.source).name}",
        warning=shortfall_warning(sched, trace.source),
        conditions=None if conds is None else tuple(conds),
    )


def load_lead(scenario: str, cfg: ControlConfig) -> tuple[LeadProfile, ReactionTrace | None]:
    """Lead profile of ``eq62``/``sudden`` or a CSV path; returns the CSV's own R trace too, if any."""
    if scenario in SCENARIO_NAMES:
        return eq62_lead(cfg.sim.dt_s, cfg.sim.duration_s), None
    if not scenario.lower().endswith(".csv"):
        raise ControlError(f"unknown scenario {scenario!r} (choose eq62, sudden or a PATH.csv lead profile)")
    data = read_lead_csv(scenario)
    return resample_lead(Path(scenario).stem, data.t_s, data.lead_speed_mps, cfg.sim.dt_s), data.reaction


def build_scenarios(
    scenario: str,
    cfg: ControlConfig,
    reaction_times: list[float] | None = None,
    reaction_trace: str | Path | None = None,
    stale_limit_s: float = DEFAULT_STALE_LIMIT_S,
    trace_start: str = "first-row",
) -> list[Scenario]:
    """The runs one CLI invocation asks for (one per reaction time, or one with the trace/sudden schedule)."""
    if reaction_times and reaction_trace is not None:
        raise ControlError("give either --reaction-time or --reaction-trace, not both")
    for r in reaction_times or []:
        check_reaction_time(r)
    if scenario == "sudden":
        if reaction_times or reaction_trace is not None:
            raise ControlError(
                "the sudden scenario defines its own R(t); do not pass --reaction-time/--reaction-trace"
            )
        return [sudden_scenario(cfg)]
    lead, own = load_lead(scenario, cfg)
    if reaction_trace is not None:
        trace = start_trace(read_reaction_trace(reaction_trace), trace_start)
        return [trace_scenario(lead, trace, stale_limit_s=stale_limit_s)]
    if reaction_times:
        return [constant_scenario(lead, r) for r in reaction_times]
    if own is not None:
        return [trace_scenario(lead, own, stale_limit_s=stale_limit_s)]
    return [constant_scenario(lead, r) for r in (0.2, 1.2, 2.0)]
