"""The SUMO traffic worlds of ``hmvfas scenarios run --plant sumo``: the ego (vehicle ``ego``, commanded by
HM-VFAS) among SUMO-driven vehicles.

* ``ring``: Sugiyama et al. (2008)'s experiment: 22 vehicles on a 230 m one-lane circle, started evenly spaced
  from rest. Traffic: SUMO's Krauss with its default driver imperfection (``sigma`` = 0.5) and an action step of
  0.5 s (a driver's update interval; SUMO's default would be the 10 ms simulation step, at which the
  imperfection averages out), speed limit 10 m/s (Sugiyama's drivers were asked to cruise at 30 km/h).
  Stop-and-go waves form and travel backwards; the ego follows whichever vehicle is ahead of it.
* ``onramp``: a one-lane highway (25 m/s limit) with a 200 m acceleration lane from an on-ramp; the ego follows a
  lead at ~25 m/s and a ramp vehicle, timed to reach the acceleration lane beside the ego, merges into the gap
  ahead of it (SUMO's LC2013 lane changing: it cuts in).
* ``queue``: a one-lane road; the ego behind a SUMO lead with 6 SUMO vehicles (Krauss, sigma 0.5) following it,
  for the minimum-risk manoeuvre in traffic: when the ego stops, the vehicles behind must stop too.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from control.params import ControlConfig
from control.sumo.net import Connection, Edge, Node, Vehicle, VType, World, ring_nodes_edges, write_world
from control.sumo.plant import EGO_ID, SumoPlant

RING_CIRCUMFERENCE_M = 230.0
RING_VEHICLES = 22
RING_SPEED_MPS = 10.0
TRAFFIC_ACTION_STEP_S = 1.0
WORLDS: tuple[str, ...] = ("ring", "onramp", "queue")
RAMP_PREFIX = "ramp"


def ego_vtype(cfg: ControlConfig, max_speed_mps: float = 60.0) -> VType:
    """The commanded ego's type (its checks are off; the values are what the traffic around it assumes)."""
    return VType(
        EGO_ID,
        length_m=cfg.sumo.vehicle_length_m,
        min_gap_m=cfg.idm.s0_m,
        accel_mps2=cfg.vehicle.a_max_mps2,
        decel_mps2=-cfg.vehicle.a_min_mps2,
        emergency_decel_mps2=-cfg.vehicle.a_min_mps2,
        max_speed_mps=max_speed_mps,
        tau_s=cfg.idm.time_gap_s,
        color="1,0,0",
    )


def traffic_vtype(vid: str = "car", sigma: float = 0.5, max_speed_mps: float = 55.55) -> VType:
    """SUMO's default passenger car (Krauss, 5 m, minGap 2.5 m, 2.6 / 4.5 m/s^2), sigma and a 0.5 s action step."""
    return VType(
        vid,
        max_speed_mps=max_speed_mps,
        params=(("sigma", f"{sigma:g}"), ("actionStepLength", f"{TRAFFIC_ACTION_STEP_S:g}")),
    )


def ring_world(cfg: ControlConfig) -> World:
    nodes, edges = ring_nodes_edges(RING_CIRCUMFERENCE_M, speed_mps=RING_SPEED_MPS)
    edge_len = RING_CIRCUMFERENCE_M / len(edges)
    spacing = RING_CIRCUMFERENCE_M / RING_VEHICLES
    vehicles = []
    for i in range(RING_VEHICLES):
        pos = i * spacing + cfg.sumo.vehicle_length_m  # front bumper
        j = int(pos // edge_len) % len(edges)
        route = tuple(edges[(j + m) % len(edges)].id for m in range(len(edges)))
        vid = EGO_ID if i == 0 else f"car{i}"
        vehicles.append(
            Vehicle(vid, EGO_ID if i == 0 else "car", route, 0.0, round(pos - j * edge_len, 3), 0.0, repeat=1000,
                    checks=False)
        )
    return World("ring", nodes, edges, (ego_vtype(cfg), traffic_vtype()), tuple(vehicles))


def onramp_world(cfg: ControlConfig) -> World:
    v = 25.0
    nodes = (
        Node("u", 0.0, 0.0),
        Node("j", 1500.0, 0.0),
        Node("k", 1700.0, 0.0),
        Node("d", 4500.0, 0.0),
        Node("r", 1100.0, -40.0),
    )
    edges = (
        Edge("up", "u", "j", 1, v),
        Edge("acc", "j", "k", 2, v),
        Edge("down", "k", "d", 1, v),
        Edge("ramp", "r", "j", 1, 20.0),
    )
    conns = (
        Connection("up", "acc", 0, 1),
        Connection("ramp", "acc", 0, 0),
        Connection("acc", "down", 1, 0),
    )
    gap0 = cfg.idm.s0_m + cfg.idm.time_gap_s * v
    main = ("up", "acc", "down")
    ego_pos = 200.0
    # the ramp car: 370 m of ramp at ~21 m/s reach the acceleration lane ~17 s after it departs; the ego (at
    # 25 m/s from 200 m) reaches it at ~51 s: departing at 33 s the ramp car runs beside the ego's gap
    ramp_edges = ("ramp", "acc", "down")
    vehicles = (
        Vehicle("lead", "car", main, 0.0, ego_pos + gap0 + cfg.sumo.vehicle_length_m, v, checks=False),
        Vehicle(EGO_ID, EGO_ID, main, 0.0, ego_pos, v, checks=False),
        Vehicle(f"{RAMP_PREFIX}0", "rampcar", ramp_edges, 33.0, "base", 20.0, checks=True),
        Vehicle("follower", "car", main, 0.0, ego_pos - 60.0, v, checks=False),
    )
    return World(
        "onramp",
        nodes,
        edges,
        (ego_vtype(cfg), traffic_vtype("car", sigma=0.0), dataclasses.replace(
            traffic_vtype("rampcar", sigma=0.0), params=(("sigma", "0"), ("lcAssertive", "5")), color="0,1,0"
        )),
        vehicles,
        conns,
    )


def queue_world(cfg: ControlConfig) -> World:
    v = 20.0
    length = 3000.0
    nodes = (Node("a", 0.0, 0.0), Node("b", length, 0.0))
    edges = (Edge("road", "a", "b", 1, 25.0),)
    gap0 = cfg.idm.s0_m + cfg.idm.time_gap_s * v
    ego_pos = 400.0
    vehicles = [
        Vehicle("lead", "leadcar", ("road",), 0.0, ego_pos + gap0 + cfg.sumo.vehicle_length_m, v, checks=False),
        Vehicle(EGO_ID, EGO_ID, ("road",), 0.0, ego_pos, v, checks=False),
    ]
    pos = ego_pos
    for i in range(6):  # Krauss's equilibrium gap at 20 m/s: minGap 2.5 + tau 1 s x 20 = 22.5 m
        pos -= cfg.sumo.vehicle_length_m + 2.5 + 20.0 + 5.0
        vehicles.append(Vehicle(f"car{i + 1}", "car", ("road",), 0.0, round(pos, 3), v, checks=False))
    return World(
        "queue",
        nodes,
        edges,
        (ego_vtype(cfg), traffic_vtype("car"), traffic_vtype("leadcar", sigma=0.0, max_speed_mps=v)),
        tuple(vehicles),
    )


WORLD_DURATION_S = {"ring": 120.0, "onramp": 90.0, "queue": 45.0}  # the length of a run in each world


def open_world(name: str, cfg: ControlConfig, ego_vtype: VType | None = None) -> SumoPlant:
    """The SUMO plant of traffic world ``name`` (one of :data:`WORLDS`), files in a temporary folder.
    ``ego_vtype``: a peer's type (SUMO drives the ego); None: HM-VFAS commands it."""
    build = {"ring": ring_world, "onramp": onramp_world, "queue": queue_world}[name]
    world = build(cfg)
    if ego_vtype is not None:
        world = dataclasses.replace(
            world, vtypes=tuple(ego_vtype if t.id == EGO_ID else t for t in world.vtypes)
        )
    work = tempfile.TemporaryDirectory(prefix=f"hmvfas-sumo-{name}-")
    try:
        path = write_world(world, Path(work.name))
    except BaseException:
        work.cleanup()
        raise
    return SumoPlant(cfg, path, EGO_ID, traffic=True, workdir=work, commanded=ego_vtype is None)

