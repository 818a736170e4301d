"""The plant interface: the vehicle and the world around it, as the controller sees them each step.

A :class:`Plant` is read (:meth:`Plant.sense`: gap to the vehicle ahead, own speed, the lead's speed and
acceleration at t_k) and commanded (:meth:`Plant.advance`: the ego's acceleration a_k, held for one dt). The
controller, allocation, watchdog, response (MRM) and recording see only :class:`~control.engine.StepOut`, so they
do not know which plant runs. :func:`plant_step` is the one place a step meets a plant.

Two plants implement it:

* :class:`ProfilePlant` (``--plant builtin``, the default): the paper's point mass behind a scripted lead. The
  ego's kinematics are the engine's own explicit-Euler update (:meth:`control.engine.Engine.step`), so sensing
  reads the engine back and advancing does nothing more.
* :class:`control.sumo.plant.SumoPlant` (``--plant sumo``, the ``hmvfas[sumo]`` extra): the ego and the lead
  (scripted or SUMO traffic) are SUMO vehicles; SUMO moves them and the step reads the gap and speeds back.

The actuator lag (a' = (u - a) / tau) stays the engine's in both: it is the ego's powertrain, which SUMO does not
model; SUMO integrates the ego's position and speed under the acceleration a_k the engine reached.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from control.engine import Engine, StepOut
from control.errors import ControlError
from control.lead import LeadProfile

PLANTS: tuple[str, ...] = ("builtin", "sumo")
# SUMO's own car-following models as the ego (control/sumo/peers.py): rows of the table beside the controllers
PEER_NAMES: tuple[str, ...] = ("sumo-krauss", "sumo-idm", "sumo-acc", "sumo-cacc")


class PlantEnded(ControlError):
    """The ego left the plant's world (a SUMO route ended): the run ends at that step."""


class Sensed(NamedTuple):
    """What the ego reads at step k (SI units): bumper-to-bumper gap to the vehicle ahead, its own speed, the
    lead's speed and acceleration, and the lead's name (SUMO's vehicle id; "lead" for the scripted lead)."""

    gap_m: float
    speed_mps: float
    lead_speed_mps: float
    lead_accel_mps2: float
    lead_id: str


class Plant(Protocol):
    """The vehicle and its surroundings, advanced one dt at a time by :func:`plant_step`."""

    @property
    def name(self) -> str:
        """"builtin" or "sumo"."""
        ...

    @property
    def traffic(self) -> bool:
        """True when vehicles other than the ego and a scripted lead drive (SUMO traffic)."""
        ...

    def sense(self, engine: Engine) -> Sensed:
        """The state at the engine's current step k."""
        ...

    def advance(self, a_mps2: float) -> None:
        """Hold the ego's acceleration ``a_mps2`` (the actuator state a_k) for one dt from the speed last
        sensed (a stopped ego stays at 0: no reversing)."""
        ...

    def close(self) -> None: ...


class ProfilePlant:
    """The built-in plant: the engine's point mass behind a lead that follows ``lead`` (after its end the lead
    keeps its last speed, a_lead = 0)."""

    name = "builtin"
    traffic = False

    def __init__(self, lead: LeadProfile) -> None:
        self._v = lead.v_mps.tolist()
        self._a = lead.a_mps2.tolist()

    def sense(self, engine: Engine) -> Sensed:
        k = engine.k
        if k < len(self._a):
            return Sensed(engine.s, engine.v, self._v[k], self._a[k], "lead")
        return Sensed(engine.s, engine.v, self._v[-1], 0.0, "lead")

    def advance(self, a_mps2: float) -> None:
        """Nothing to do: the engine's Euler update of the step is this plant's motion."""

    def close(self) -> None:
        """Nothing to release."""


def plant_step(
    engine: Engine,
    plant: Plant,
    r_driver_s: float,
    eta: float,
    u_cap_mps2: float | None = None,
) -> tuple[StepOut, Sensed]:
    """One step against ``plant``: read it into the engine's state, run :meth:`Engine.step` (unchanged: its
    equations are the paper's), then command the plant with the step's actuator acceleration. Returns the step
    and what was sensed (the lead's id among it)."""
    seen = plant.sense(engine)
    engine.s = seen.gap_m
    engine.v = seen.speed_mps
    out = engine.step(r_driver_s, eta, seen.lead_speed_mps, seen.lead_accel_mps2, u_cap_mps2)
    if not out.collision:
        plant.advance(out.a_mps2)
    return out, seen

