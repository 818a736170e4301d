"""Types the control package hands to other packages (the bridge): one controller step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Mode = Literal["normal", "failsafe"]
NORMAL: Mode = "normal"
FAILSAFE: Mode = "failsafe"


@dataclass(frozen=True)
class ControlState:
    """One step of the shared controller (SI units). Values are those at ``t_s``, before the Euler update.

    reaction_time_s: the R the step used (None in fail-safe, where the driver model runs with the configured
    conservative delay). eta: machine authority in [0, 1]. a_machine_mps2: the machine request h (after the
    request limit); u_mps2: the blended, clipped command; a_mps2: the actuator state (follower acceleration).
    e1_m = gap - desired gap; e2_mps its rate (vL - v - T a). adaptive_gains: A-FTSMC's xi_hat, () otherwise.
    """

    t_s: float
    reaction_time_s: float | None
    eta: float
    a_driver_mps2: float
    a_machine_mps2: float
    u_mps2: float
    a_mps2: float
    v_mps: float
    v_lead_mps: float
    gap_m: float
    desired_gap_m: float
    e1_m: float
    e2_mps: float
    adaptive_gains: tuple[float, ...]
    mode: Mode
    mode_reason: str | None
    collision: bool
