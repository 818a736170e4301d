"""Offline runs: a scenario through the shared :class:`~control.engine.Engine` step, recorded as arrays."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.controllers import make_controller
from control.engine import Engine, StepOut, resolve_reaction
from control.lead import LeadProfile
from control.metrics import RunMetrics, compute
from control.params import ControlConfig
from control.scenarios import Scenario

FIELDS = StepOut._fields


@dataclass(frozen=True)
class Trace:
    """Per-step arrays of one run (``columns[name]`` for each StepOut field), stopped at a collision."""

    scenario: str
    label: str
    controller: str
    reaction_time_s: float | None  # the constant R of the run, None for a schedule
    columns: dict[str, NDArray[np.float64]]
    reported_r_s: NDArray[np.float64]  # R given to the step (NaN = unknown)
    failsafe: NDArray[np.bool_]
    gains: NDArray[np.float64]  # (n, m) adaptive gains read at each step, m = 0 if none
    collision: bool
    collision_time_s: float | None
    final_gains: tuple[float, ...] | None  # adaptive gains after the last step, None if the law has none

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.columns[name]

    @property
    def n(self) -> int:
        return int(self.columns["sim_time_s"].shape[0])


def run(scenario: Scenario, controller: str, cfg: ControlConfig) -> Trace:
    """Simulate ``scenario`` with ``controller``; stops at the first gap <= 0."""
    ctl = make_controller(controller, cfg)
    lead = scenario.lead
    v_lead = lead.v_mps.tolist()
    a_lead = lead.a_mps2.tolist()
    r_sched = scenario.reaction_s.tolist()
    eng = Engine(cfg, ctl, v_lead[0])
    driver_only = eng.driver_only
    rows: list[StepOut] = []
    gains: list[tuple[float, ...]] = []
    fails: list[bool] = []
    has_gains = len(ctl.gains()) > 0
    step = eng.step
    for k in range(lead.n_steps):
        r = r_sched[k]
        r_drv, eta, fail = resolve_reaction(None if math.isnan(r) else r, cfg, driver_only)
        if has_gains:
            gains.append(ctl.gains())
        out = step(r_drv, eta, v_lead[k], a_lead[k])
        rows.append(out)
        fails.append(fail)
        if out.collision:
            break
    arr = np.array(rows, dtype=np.float64)
    columns = {name: arr[:, i] for i, name in enumerate(FIELDS)}
    n = arr.shape[0]
    collided = bool(rows[-1].collision)
    return Trace(
        scenario=scenario.name,
        label=scenario.label,
        controller=controller,
        reaction_time_s=scenario.constant_r_s,
        columns=columns,
        reported_r_s=scenario.reaction_s[:n].copy(),
        failsafe=np.array(fails, dtype=bool),
        gains=np.array(gains, dtype=np.float64) if has_gains else np.zeros((n, 0)),
        collision=collided,
        collision_time_s=rows[-1].sim_time_s if collided else None,
        final_gains=ctl.gains() if has_gains else None,
    )


def trace_metrics(trace: Trace, lead: LeadProfile) -> RunMetrics:
    """Section-4 metrics of an offline run."""
    return compute(
        trace["sim_time_s"],
        trace["gap_m"],
        trace["e1_m"],
        trace["a_mps2"],
        trace["a_lead_mps2"],
        lead,
        scenario=trace.scenario,
        controller=trace.controller,
        reaction_time_s=trace.reaction_time_s,
        collision=trace.collision,
        final_gains=trace.final_gains,
        label=trace.label,
    )


def run_with_metrics(scenario: Scenario, controller: str, cfg: ControlConfig) -> tuple[Trace, RunMetrics]:
    trace = run(scenario, controller, cfg)
    return trace, trace_metrics(trace, scenario.lead)
