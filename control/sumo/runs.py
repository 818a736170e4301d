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
from control.lead import LeadProfile, constant_lead
from control.params import ControlConfig
from control.plant import PEER_NAMES
from control.replay import start_trace
from control.scenarios import Scenario, constant_scenario, load_lead, trace_scenario
from control.simulate import Trace, run
from control.sumo.net import VType
from control.sumo.peers import run_peer
from control.sumo.plant import SumoPlant, scripted_plant
from control.sumo.traffic import WORLD_DURATION_S, open_world

# where a SUMO run happens: None = the generated straight road behind the scripted lead; a traffic world's name;
# (ego id, FILE.sumocfg) = a user's scenario
SumoWorld = tuple[str, Path] | str | None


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


def world_scenarios(name: str, cfg: ControlConfig, reaction_times: list[float] | None) -> list[Scenario]:
    """``simulate --plant sumo --scenario ring|onramp|queue``: one run per R in a traffic world (its length
    :data:`~control.sumo.traffic.WORLD_DURATION_S`; the lead profile a placeholder, the lead SUMO's)."""
    lead = constant_lead(0.0, cfg.sim.dt_s, WORLD_DURATION_S[name])
    lead = dataclasses.replace(lead, name=name)
    return [constant_scenario(lead, r) for r in (reaction_times or [0.2, 1.2, 2.0])]


def open_sumo_plant(
    cfg: ControlConfig, lead: LeadProfile, world: SumoWorld, ego_vtype: VType | None = None
) -> SumoPlant:
    """The SUMO plant of a run: ``world`` None = ``lead`` scripted on the straight road, a name of
    :data:`~control.sumo.traffic.WORLDS` = that traffic world, (ego, FILE.sumocfg) = the user's scenario.
    ``ego_vtype``: a peer's type (not for a user's scenario)."""
    if world is None:
        return scripted_plant(cfg, lead, ego_vtype=ego_vtype)
    if isinstance(world, str):
        return open_world(world, cfg, ego_vtype)
    return SumoPlant(cfg, world[1], world[0], traffic=True)


def run_sumo(scenario: Scenario, controller: str, cfg: ControlConfig, world: SumoWorld) -> Trace:
    """``scenario`` on the SUMO plant: ``controller`` is HM-VFAS's (driver, a-ftsmc, ...) or a peer (sumo-idm,
    ...); ``world`` as :func:`open_sumo_plant`'s."""
    if controller in PEER_NAMES:

        def opener(vtype: VType) -> SumoPlant:
            return open_sumo_plant(cfg, scenario.lead, world, vtype)

        return run_peer(scenario, controller, cfg, opener)
    plant = open_sumo_plant(cfg, scenario.lead, world)
    try:
        return run(scenario, controller, cfg, plant)
    finally:
        plant.close()


def live_parts(cfg: ControlConfig, scenario: str, world: tuple[str, Path] | None) -> tuple[LeadProfile, SumoPlant]:
    """The lead profile and SUMO plant of ``hmvfas control --plant sumo``: ``--sumo-config`` (``world``), a
    traffic world (``--scenario ring|onramp|queue``) or the scenario's scripted lead on the straight road; the
    run lasts ``sim.duration_s`` (``--duration``) in each."""
    if world is not None or scenario in WORLD_DURATION_S:
        name = world[1].stem if world is not None else scenario
        lead = dataclasses.replace(constant_lead(0.0, cfg.sim.dt_s, cfg.sim.duration_s), name=name)
        return lead, open_sumo_plant(cfg, lead, world if world is not None else scenario)
    lead, _ = load_lead(scenario, cfg)
    return lead, scripted_plant(cfg, lead)
