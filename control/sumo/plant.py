"""The Eclipse SUMO plant (``--plant sumo``): the ego is a SUMO vehicle that HM-VFAS commands; everything else on
the road is SUMO's (a lead that follows a scenario's speed profile, or SUMO traffic with SUMO's own models).

* Time: SUMO's step length is the controller's ``sim.dt_s``; the run's t = 0 is the first step the ego is in the
  network. The seed is ``[sumo] seed``; teleporting is off (``--time-to-teleport -1``), collisions are kept
  and reported (``--collision.action warn``, a collision is a negative gap: ``--collision.mingap-factor 0``).
* The ego: SUMO's safety and speed checks off (``setSpeedMode(ego, 0)``: it is commanded), lane changes only
  those its route needs (``setLaneChangeMode(ego, 1)``, strategic; none on one-lane roads). Each step holds the
  engine's actuator acceleration a_k, v_k+1 = max(0, v_k + dt a_k). With ``[sumo] step_method = "euler"``
  (SUMO's default) SUMO moves a vehicle by dt times the speed it is given for the step: the ego is given v_k
  (``setSpeed(ego, v_k)``), the explicit-Euler motion of the built-in plant, and its speed at k+1 is SUMO's
  (v_k) plus dt a_k. With ``"ballistic"`` SUMO moves it by dt (v_k + v_k+1) / 2, the exact motion under the
  held acceleration (``setSpeed(ego, v_k+1)``): the built-in plant's Euler error shows as the difference.
* The lead: SUMO's leader of the ego within ``[sumo] lookahead_m`` (``vehicle.getLeader``; its gap plus the ego's
  minGap, which SUMO subtracts, is the bumper-to-bumper gap). A scripted lead also has its checks off and
  drives the profile's speeds; its acceleration is the profile's (the one it will hold over the step), that of
  a traffic lead SUMO's over the last step. No vehicle within the range: a virtual lead at the range, at the
  speed limit of the ego's lane, lead id "" (the gap law then closes in at its limits, as behind a far lead).
* Traffic keeps SUMO's checks and models (Krauss, IDM, ...) and sees the ego as any other vehicle.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from control.engine import Engine
from control.errors import ControlError
from control.lead import LeadProfile
from control.params import ControlConfig
from control.plant import PlantEnded, Sensed
from control.sumo import api
from control.sumo.net import Edge, Node, Vehicle, VType, World, write_world

EGO_ID = "ego"
LEAD_ID = "lead"
MAX_WAIT_FOR_EGO_S = 3600.0  # a --sumo-config ego that has not departed by then is an error


@dataclass(frozen=True)
class TrafficCollision:
    t_s: float
    collider: str
    victim: str
    kind: str


@dataclass(frozen=True)
class VehicleView:
    """One vehicle near the ego, for the top-down view: SUMO's x, y of the front bumper (m), heading (deg,
    SUMO's: 0 = north, clockwise), length and width (m), speed (m/s)."""

    id: str
    x_m: float
    y_m: float
    angle_deg: float
    length_m: float
    width_m: float
    speed_mps: float


def sumo_args(cfg: ControlConfig, sumocfg: Path) -> list[str]:
    p = cfg.sumo
    args = ["-c", str(sumocfg), "--step-length", repr(cfg.sim.dt_s), "--seed", str(p.seed)]
    if p.step_method == "ballistic":
        args += ["--step-method.ballistic", "true"]
    return args + [
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        "--time-to-teleport",
        "-1",
        "--collision.action",
        "warn",
        "--collision.mingap-factor",
        "0",
        "--begin",
        "0",
    ]


class SumoPlant:
    """A :class:`control.plant.Plant` in SUMO. ``sumocfg``: the scenario; ``ego``: the vehicle HM-VFAS drives;
    ``lead``: with a scripted lead (vehicle :data:`LEAD_ID`), its speed profile. ``workdir``: a temporary
    folder of generated files that :meth:`close` removes."""

    name = "sumo"

    def __init__(
        self,
        cfg: ControlConfig,
        sumocfg: Path,
        ego: str = EGO_ID,
        *,
        lead: LeadProfile | None = None,
        traffic: bool = False,
        workdir: tempfile.TemporaryDirectory[str] | None = None,
        commanded: bool = True,
    ) -> None:
        self.traffic = traffic
        self.ego = ego
        self._dt = cfg.sim.dt_s
        self._range = cfg.sumo.lookahead_m
        self._workdir = workdir
        self._lead_v = lead.v_mps.tolist() if lead is not None else None
        self._lead_a = lead.a_mps2.tolist() if lead is not None else None
        self._euler = cfg.sumo.step_method == "euler"
        self._k = 0
        self._v = 0.0
        self._a_held = 0.0
        self.collisions: list[TrafficCollision] = []
        self.lead_changes: list[tuple[float, str, str]] = []  # (t_s, old lead id, new lead id)
        self._last_lead: str | None = None
        self._logs = tempfile.TemporaryDirectory(prefix="hmvfas-sumo-log-")  # SUMO's messages, off stderr
        try:
            self._api: Any = api.start(
                sumo_args(cfg, sumocfg), use_traci=cfg.sumo.traci, error_log=Path(self._logs.name) / "sumo.log"
            )
            self._t0 = self._wait_for(ego)
            veh = self._api.vehicle
            if commanded:
                veh.setSpeedMode(ego, 0)
                veh.setLaneChangeMode(ego, 1)
            self._min_gap = float(veh.getMinGap(ego))
            if self._lead_v is not None:
                self._wait_for(LEAD_ID)
                veh.setSpeedMode(LEAD_ID, 0)
                veh.setLaneChangeMode(LEAD_ID, 0)
            self._v = float(veh.getSpeed(ego))
        except BaseException:
            self.close()
            raise

    def _wait_for(self, vid: str) -> float:
        sim = self._api.simulation
        while vid not in self._api.vehicle.getIDList():
            if sim.getTime() > MAX_WAIT_FOR_EGO_S or sim.getMinExpectedNumber() == 0 and sim.getTime() > 0:
                raise ControlError(f"SUMO vehicle {vid!r} is not in the simulation (by t = {sim.getTime():g} s)")
            self._api.simulationStep()
        return float(sim.getTime())

    @property
    def time_s(self) -> float:
        """Time since the ego's first step, s."""
        return float(self._api.simulation.getTime()) - self._t0

    @property
    def lead_id(self) -> str:
        """SUMO id of the ego's leader at the last :meth:`sense` ("" = none within the range)."""
        return self._last_lead or ""

    @property
    def api(self) -> Any:
        return self._api

    def sense(self, engine: Engine | None = None) -> Sensed:
        """The ego's reading at the current step (``engine`` unused: the world is SUMO's)."""
        veh = self._api.vehicle
        try:
            v = float(veh.getSpeed(self.ego))
        except Exception:
            raise PlantEnded(f"the ego {self.ego!r} left the SUMO network at t = {self.time_s:.2f} s") from None
        if self._euler:  # SUMO's speed is the one held over the last step: v_k = v_(k-1) + dt a_(k-1)
            v = v + self._dt * self._a_held
            v = v if v > 0.0 else 0.0
        self._v = v
        found = veh.getLeader(self.ego, self._range)
        if found is None or not found[0]:
            lead_id, gap = "", self._range
            vl, al = float(veh.getAllowedSpeed(self.ego)), 0.0
        else:
            lead_id, gap = found[0], float(found[1]) + self._min_gap
            if lead_id == LEAD_ID and self._lead_v is not None and self._lead_a is not None:
                k = self._k
                vl, al = (self._lead_v[k], self._lead_a[k]) if k < len(self._lead_a) else (self._lead_v[-1], 0.0)
            else:
                vl, al = float(veh.getSpeed(lead_id)), float(veh.getAcceleration(lead_id))
        if lead_id != self._last_lead:
            if self._last_lead is not None:
                self.lead_changes.append((self.time_s, self._last_lead, lead_id))
            self._last_lead = lead_id
        return Sensed(gap, v, vl, al, lead_id)

    def advance(self, a_mps2: float) -> None:
        if self._euler:  # SUMO moves by dt x the speed set: v_k, the explicit-Euler motion of the built-in plant
            cmd = self._v
        else:  # SUMO moves by dt (v_k + v_(k+1)) / 2: exact under the held acceleration
            cmd = self._v + self._dt * a_mps2
        self._api.vehicle.setSpeed(self.ego, cmd if cmd > 0.0 else 0.0)
        self._a_held = a_mps2
        self._step_world()

    def step_free(self) -> None:
        """One SUMO step without a command (a peer: SUMO's own model drives the ego)."""
        self._step_world()

    def _step_world(self) -> None:
        if self._lead_v is not None:  # the scripted lead: the profile's speed over the step, as for the ego
            k = self._k if self._euler else self._k + 1
            self._api.vehicle.setSpeed(LEAD_ID, self._lead_v[k] if k < len(self._lead_v) else self._lead_v[-1])
        self._k += 1
        self._api.simulationStep()
        if self._api.simulation.getCollidingVehiclesNumber():
            for c in self._api.simulation.getCollisions():
                self.collisions.append(TrafficCollision(self.time_s, c.collider, c.victim, c.type))

    def ego_accel_mps2(self) -> float:
        return float(self._api.vehicle.getAcceleration(self.ego))

    def nearby(self, radius_m: float) -> list[VehicleView]:
        """Every vehicle within ``radius_m`` of the ego (the ego first)."""
        veh = self._api.vehicle
        ex, ey = veh.getPosition(self.ego)
        out: list[VehicleView] = []
        for vid in veh.getIDList():
            x, y = veh.getPosition(vid)
            if math.hypot(x - ex, y - ey) > radius_m:
                continue
            view = VehicleView(
                vid, float(x), float(y), float(veh.getAngle(vid)), float(veh.getLength(vid)),
                float(veh.getWidth(vid)), float(veh.getSpeed(vid)),
            )
            if vid == self.ego:
                out.insert(0, view)
            else:
                out.append(view)
        return out

    def close(self) -> None:
        """End the simulation and remove the generated files (idempotent)."""
        if hasattr(self, "_api"):
            api.close(self._api)
        self._logs.cleanup()
        if self._workdir is not None:
            self._workdir.cleanup()
            self._workdir = None


def straight_world(cfg: ControlConfig, lead: LeadProfile, gap0_m: float, ego_vtype: VType | None = None) -> World:
    """The ego behind a scripted lead on a straight one-lane road long enough for the profile."""
    length = cfg.sumo.vehicle_length_m
    travel = float(sum(lead.v_mps)) * lead.dt_s
    start = 50.0
    road = start + gap0_m + length + travel + 500.0
    v_top = max(float(lead.v_mps.max()), cfg.idm.v_max_mps) * 2.0
    ego_t = ego_vtype or VType(
        EGO_ID,
        length_m=length,
        min_gap_m=cfg.idm.s0_m,
        accel_mps2=cfg.vehicle.a_max_mps2,
        decel_mps2=-cfg.vehicle.a_min_mps2,
        emergency_decel_mps2=-cfg.vehicle.a_min_mps2,
        max_speed_mps=v_top,
        tau_s=cfg.idm.time_gap_s,
        color="1,0,0",
    )
    # the lead is scripted (checks off): its type's decel is what followers' models assume it can brake with
    brake = max(1.0, -float(lead.a_mps2.min()))
    lead_t = VType(
        "leadtype",
        car_follow_model="CACC",
        length_m=length,
        min_gap_m=cfg.idm.s0_m,
        accel_mps2=max(1.0, float(lead.a_mps2.max())),
        decel_mps2=brake,
        emergency_decel_mps2=brake,
        max_speed_mps=v_top,
        color="0,0,1",
    )
    v0 = float(lead.v_mps[0])
    return World(
        name="straight",
        nodes=(Node("a", 0.0, 0.0), Node("b", road, 0.0)),
        edges=(Edge("road", "a", "b", speed_mps=v_top),),
        vtypes=(ego_t, lead_t),
        vehicles=(
            Vehicle(LEAD_ID, "leadtype", ("road",), 0.0, start + gap0_m + length, v0, checks=False),
            Vehicle(EGO_ID, ego_t.id, ("road",), 0.0, start, v0, checks=False),
        ),
    )


def scripted_plant(
    cfg: ControlConfig, lead: LeadProfile, gap0_m: float | None = None, ego_vtype: VType | None = None
) -> SumoPlant:
    """The paper's setting in SUMO: ego and a scripted lead on a generated straight road, the gap at the
    start the desired gap s0 + T v0 (as the built-in plant's). ``ego_vtype``: a peer's type (SUMO drives the
    ego, :mod:`control.sumo.peers`); None: HM-VFAS commands it."""
    gap = cfg.idm.s0_m + cfg.idm.time_gap_s * float(lead.v_mps[0]) if gap0_m is None else gap0_m
    work = tempfile.TemporaryDirectory(prefix="hmvfas-sumo-")
    try:
        path = write_world(straight_world(cfg, lead, gap, ego_vtype), Path(work.name))
    except BaseException:
        work.cleanup()
        raise
    return SumoPlant(cfg, path, EGO_ID, lead=lead, workdir=work, commanded=ego_vtype is None)
