"""Offline runs: a scenario through the shared :class:`~control.engine.Engine` step, recorded as arrays.

Each step goes through the same response rules as the live loop (:class:`control.loop.SharedControlLoop`,
:mod:`control.response`): with the scenario's driver conditions (a trace with driver states) eta is raised by
the condition and an unresponsive driver starts the minimum-risk manoeuvre; without them R alone decides."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.controllers import make_controller
from control.engine import Engine, StepOut, resolve_reaction
from control.errors import ControlError
from control.lead import LeadProfile
from control.metrics import RunMetrics, compute
from control.params import ControlConfig
from control.plant import Plant, PlantEnded, plant_step
from control.response import ResponseTracker, response_eta
from control.scenarios import Scenario
from control.types import FAILSAFE, HELD_STOP, MODES, MRM, NORMAL, Mode, ModeChange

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
    failsafe: NDArray[np.bool_]  # mode == failsafe
    modes: NDArray[np.int8]  # the step's mode, an index into control.types.MODES
    hazard: NDArray[np.bool_]  # hazard flag (mrm, held_stop)
    transitions: tuple[ModeChange, ...]  # every mode change (sim time, from, to, reason)
    gains: NDArray[np.float64]  # (n, m) adaptive gains read at each step, m = 0 if none
    collision: bool
    collision_time_s: float | None
    final_gains: tuple[float, ...] | None  # adaptive gains after the last step, None if the law has none

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.columns[name]

    @property
    def n(self) -> int:
        return int(self.columns["sim_time_s"].shape[0])


def run(scenario: Scenario, controller: str, cfg: ControlConfig, plant: Plant | None = None) -> Trace:
    """Simulate ``scenario`` with ``controller``; stops at the first gap <= 0. ``plant``: the vehicle and the
    world (:mod:`control.plant`; default the built-in point mass behind the scenario's lead); a plant whose ego
    leaves its world (:class:`control.plant.PlantEnded`) ends the run there. The caller closes the plant."""
    ctl = make_controller(controller, cfg)
    lead = scenario.lead
    v_lead = lead.v_mps.tolist()
    a_lead = lead.a_mps2.tolist()
    r_sched = scenario.reaction_s.tolist()
    eng = Engine(cfg, ctl, v_lead[0])
    driver_only = eng.driver_only
    tracker = ResponseTracker(cfg.response, cfg.sim.dt_s)
    rp = cfg.response
    conds = scenario.conditions if rp.enabled and not driver_only else None
    rows: list[StepOut] = []
    gains: list[tuple[float, ...]] = []
    modes: list[int] = []
    has_gains = len(ctl.gains()) > 0
    step = eng.step
    dt = cfg.sim.dt_s
    applied = 0.0
    mode: Mode
    cap: float | None
    last_fail: bool | None = None
    for k in range(lead.n_steps):
        r = r_sched[k]
        r_drv, eta, fail = resolve_reaction(None if math.isnan(r) else r, cfg, driver_only)
        if conds is None:
            # no driver states: the response rules reduce to R alone (fail-safe iff R unknown, eta_c, no cap),
            # so the tracker is asked only when that changes (the same transitions, at a fraction of the cost)
            if fail != last_fail:
                tracker.update(k * dt, not fail, None, None, eng.v, applied)
                last_fail = fail
            mode, cap = (FAILSAFE if fail else NORMAL), None
        else:
            cond = conds[k]
            mode = tracker.update(k * dt, not fail, None, cond, eng.v, applied).mode
            eta = response_eta(mode, eta, cond, rp)
            cap = tracker.stop_target_mps2
        if has_gains:
            gains.append(ctl.gains())
        if plant is None:  # the built-in plant (control.plant.ProfilePlant) inline: the engine's own update
            out = step(r_drv, eta, v_lead[k], a_lead[k], cap)
        else:
            try:
                out, _ = plant_step(eng, plant, r_drv, eta, cap)
            except PlantEnded:
                if has_gains:
                    gains.pop()
                break
        applied = out.a_applied_mps2
        rows.append(out)
        modes.append(MODES.index(mode))
        if out.collision:
            break
    if not rows:
        raise ControlError(f"{scenario.name}: the plant ended before the first step")
    arr = np.array(rows, dtype=np.float64)
    columns = {name: arr[:, i] for i, name in enumerate(FIELDS)}
    n = arr.shape[0]
    collided = bool(rows[-1].collision)
    mode_arr = np.array(modes, dtype=np.int8)
    return Trace(
        scenario=scenario.name,
        label=scenario.label,
        controller=controller,
        reaction_time_s=scenario.constant_r_s,
        columns=columns,
        reported_r_s=scenario.reaction_s[:n].copy(),
        failsafe=mode_arr == MODES.index(FAILSAFE),
        modes=mode_arr,
        hazard=(mode_arr == MODES.index(MRM)) | (mode_arr == MODES.index(HELD_STOP)),
        transitions=tuple(tracker.transitions),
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
