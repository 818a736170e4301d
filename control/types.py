"""Types the control package hands to other packages (the bridge): one controller step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Mode = Literal["normal", "failsafe"]
NORMAL: Mode = "normal"
FAILSAFE: Mode = "failsafe"


@dataclass(frozen=True)
class ControlState:
    """One step of the shared controller (SI units). Values are those at ``sim_time_s``, before the Euler update.

    The field names are the vocabulary of the whole system: the engine's :class:`~control.engine.StepOut`, the
    wire message ``control_state`` (``bridge.schema.ControlStateMsg``), ``control_trace.csv`` and the Rerun
    entities use the same name for the same quantity.

    reaction_time_s: the R the step used (None in fail-safe, where the driver model runs with the configured
    conservative delay). eta: machine authority in [0, 1]. a_machine_mps2: the machine request h (after the
    request limit); a_applied_mps2: the blended, clipped command u; a_mps2: the actuator state (follower
    acceleration). speed_mps / lead_speed_mps: follower and lead speed. e1_m = gap - desired gap; e2_mps its
    rate (vL - v - T a). gains: A-FTSMC's adaptive gains xi_hat (named by :func:`gain_names`), () otherwise.
    reason: why the step ran in fail-safe (None in normal mode).
    """

    sim_time_s: float
    reaction_time_s: float | None
    eta: float
    a_driver_mps2: float
    a_machine_mps2: float
    a_applied_mps2: float
    a_mps2: float
    speed_mps: float
    lead_speed_mps: float
    gap_m: float
    desired_gap_m: float
    e1_m: float
    e2_mps: float
    gains: tuple[float, ...]
    mode: Mode
    reason: str | None
    collision: bool


def gain_names(n: int) -> tuple[str, ...]:
    """Names of ``n`` adaptive gains on the wire, in traces and in Rerun: xi0, xi1, ..."""
    return tuple(f"xi{i}" for i in range(n))
