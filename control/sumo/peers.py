"""SUMO's own car-following models as the ego (no HM-VFAS): the peers of the comparison table.

``sumo-krauss``, ``sumo-idm``, ``sumo-acc`` and ``sumo-cacc`` drive the ego with SUMO's Krauss, IDM and the
ACC / CACC models of Milanes & Shladover (SUMO's ``ACC``, ``CACC``), with SUMO's checks on, in the same world as
HM-VFAS (the scripted lead on the straight road). For a like-for-like comparison each takes the paper's
parameters where the model has them: desired time headway ``tau`` = ``idm.time_gap_s``, standstill gap
``minGap`` = ``idm.s0_m``, ``accel`` = ``idm.a_max_mps2``, ``decel`` = ``idm.b_comfort_mps2`` for IDM (its
comfortable b) and SUMO's passenger default 4.5 m/s^2 for the others (their braking ability),
``emergencyDecel`` = -``vehicle.a_min_mps2``, ``maxSpeed`` = ``idm.v_max_mps`` and no driver imperfection
(``sigma`` = 0 for Krauss and IDM); everything else is SUMO's default. The scripted lead is a CACC vehicle, so
the CACC peer runs in its cooperative mode (SUMO's CACC falls back to ACC behind a vehicle without it). A peer
has no driver and no machine: its trace's driver, authority and law columns are NaN, ``a_mps2`` is SUMO's
acceleration of the ego over the last step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from control.engine import StepOut
from control.errors import ControlError
from control.params import ControlConfig
from control.plant import PlantEnded
from control.scenarios import Scenario
from control.simulate import FIELDS, Trace
from control.sumo.net import VType
from control.sumo.plant import EGO_ID, SumoPlant
from control.types import MODES, NORMAL, ModeChange

SUMO_DECEL_MPS2 = 4.5  # SUMO's default decel of a passenger car
PEERS: dict[str, str] = {"sumo-krauss": "Krauss", "sumo-idm": "IDM", "sumo-acc": "ACC", "sumo-cacc": "CACC"}


def peer_vtype(name: str, cfg: ControlConfig, vtype_id: str = EGO_ID, color: str = "1,0,1") -> VType:
    """The ego's vehicle type for peer ``name`` (one of :data:`PEERS`)."""
    return VType(
        vtype_id,
        car_follow_model=PEERS[name],
        length_m=cfg.sumo.vehicle_length_m,
        min_gap_m=cfg.idm.s0_m,
        accel_mps2=cfg.idm.a_max_mps2,
        decel_mps2=cfg.idm.b_comfort_mps2 if PEERS[name] == "IDM" else SUMO_DECEL_MPS2,
        emergency_decel_mps2=-cfg.vehicle.a_min_mps2,
        max_speed_mps=cfg.idm.v_max_mps,
        tau_s=cfg.idm.time_gap_s,
        color=color,
        params=(("sigma", "0"),) if PEERS[name] in ("Krauss", "IDM") else (),
    )


def run_peer(
    scenario: Scenario, name: str, cfg: ControlConfig, open_world: Callable[[VType], SumoPlant]
) -> Trace:
    """``scenario``'s steps with SUMO's model ``name`` as the ego in the world ``open_world(ego vtype)`` opens;
    stops at a collision (gap <= 0) or when the ego leaves the network."""
    plant = open_world(peer_vtype(name, cfg))
    s0, tg = cfg.idm.s0_m, cfg.idm.time_gap_s
    dt = cfg.sim.dt_s
    nan = math.nan
    rows: list[StepOut] = []
    try:
        for k in range(scenario.lead.n_steps):
            try:
                seen = plant.sense()
            except PlantEnded:
                break
            v, gap = seen.speed_mps, seen.gap_m
            a = plant.ego_accel_mps2() if k else 0.0
            ref = s0 + tg * v
            collision = gap <= 0.0
            rows.append(
                StepOut(
                    k * dt, nan, nan, nan, nan, nan, a, a, v, seen.lead_speed_mps, seen.lead_accel_mps2, gap, ref,
                    gap - ref, seen.lead_speed_mps - v - tg * a, nan, False, False, collision,
                )
            )
            if collision:
                break
            plant.step_free()
    finally:
        plant.close()
    if not rows:
        raise ControlError(f"{scenario.name}: the ego left SUMO's network before the first step")
    arr = np.array(rows, dtype=np.float64)
    n = arr.shape[0]
    modes = np.full(n, MODES.index(NORMAL), dtype=np.int8)
    collided = bool(rows[-1].collision)
    transitions: tuple[ModeChange, ...] = ()
    return Trace(
        scenario=scenario.name,
        label=scenario.label,
        controller=name,
        reaction_time_s=scenario.constant_r_s,
        columns={f: arr[:, i] for i, f in enumerate(FIELDS)},
        reported_r_s=np.full(n, nan),
        failsafe=np.zeros(n, dtype=np.bool_),
        modes=modes,
        hazard=np.zeros(n, dtype=np.bool_),
        transitions=transitions,
        gains=np.zeros((n, 0)),
        collision=collided,
        collision_time_s=rows[-1].sim_time_s if collided else None,
        final_gains=None,
    )
