"""``hmvfas simulate --plant sumo``: one run of a scenario on the SUMO plant, HM-VFAS or a SUMO peer as the ego.

Without ``--sumo-config`` the world is the scripted lead on a generated straight road
(:func:`control.sumo.plant.scripted_plant`); with it, the user's scenario, whose traffic SUMO drives. A
``--sumo-config`` run's lead profile is a placeholder of the run's length (constant 0 m/s, named after the file):
the lead is whichever SUMO vehicle is ahead of the ego, and the metrics read its sensed speed and acceleration.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from control.csvio import read_reaction_trace
from control.lead import constant_lead
from control.params import ControlConfig
from control.plant import PEER_NAMES
from control.replay import start_trace
from control.scenarios import Scenario, constant_scenario, trace_scenario
from control.simulate import Trace, run
from control.sumo.net import VType
from control.sumo.peers import run_peer
from control.sumo.plant import SumoPlant, scripted_plant


def sumocfg_scenarios(
    path: Path,
    cfg: ControlConfig,
    reaction_times: list[float] | None,
    reaction_trace: str | None,
    stale_limit_s: float,
    trace_start: str,
) -> list[Scenario]:
    """The runs of ``--sumo-config``: one per reaction time (default 0.2 1.2 2.0 s) or one on the trace."""
    lead = dataclasses.replace(constant_lead(0.0, cfg.sim.dt_s, cfg.sim.duration_s), name=path.stem)
    if reaction_trace is not None:
        trace = start_trace(read_reaction_trace(reaction_trace), trace_start)
        return [trace_scenario(lead, trace, stale_limit_s=stale_limit_s)]
    return [constant_scenario(lead, r) for r in (reaction_times or [0.2, 1.2, 2.0])]


def run_sumo(scenario: Scenario, controller: str, cfg: ControlConfig, world: tuple[str, Path] | None) -> Trace:
    """``scenario`` on the SUMO plant: ``controller`` is HM-VFAS's (driver, a-ftsmc, ...) or a peer (sumo-idm,
    ...); ``world`` (ego, FILE.sumocfg) or None for the generated straight road."""
    if controller in PEER_NAMES:

        def open_world(vtype: VType) -> SumoPlant:
            return scripted_plant(cfg, scenario.lead, ego_vtype=vtype)

        return run_peer(scenario, controller, cfg, open_world)
    plant = (
        scripted_plant(cfg, scenario.lead)
        if world is None
        else SumoPlant(cfg, world[1], world[0], traffic=True)
    )
    try:
        return run(scenario, controller, cfg, plant)
    finally:
        plant.close()
