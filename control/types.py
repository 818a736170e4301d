"""Types the control package hands to other packages (the bridge): one controller step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Mode = Literal["normal", "failsafe", "mrm", "held_stop"]
NORMAL: Mode = "normal"
FAILSAFE: Mode = "failsafe"  # R unknown, stale or invalid: eta = 1, conservative driver delay
MRM: Mode = "mrm"  # minimum-risk manoeuvre: unresponsive driver, bounded deceleration to a stop
HELD_STOP: Mode = "held_stop"  # the minimum-risk manoeuvre has stopped the car; held with the hazard flag
MODES: tuple[Mode, ...] = (NORMAL, FAILSAFE, MRM, HELD_STOP)

# the time origins of a replayed reaction-time trace (``--trace-start`` of simulate and control; control/replay.py)
TRACE_STARTS: tuple[str, ...] = ("first-row", "first-estimate")

FatigueLevel = Literal["none", "drowsy", "microsleep", "sleep"]
WarningLevel = Literal["none", "pre_alert", "alert", "critical"]
FATIGUE_LEVELS: tuple[FatigueLevel, ...] = ("none", "drowsy", "microsleep", "sleep")
WARNING_LEVELS: tuple[WarningLevel, ...] = ("none", "pre_alert", "alert", "critical")


@dataclass(frozen=True)
class ModeChange:
    """A change of the controller's mode at ``t_s`` (sim time, or the watchdog's clock) with its reason; the one
    record of a mode change (the watchdog, the response tracker and the bridge's step driver all keep these).
    ``from_mode`` is "start" for a run's first mode."""

    t_s: float
    from_mode: Mode | Literal["start"]
    to_mode: Mode
    reason: str | None

    @property
    def message(self) -> str:
        """"from -> to (reason)", or "from -> to" without a reason."""
        text = f"{self.from_mode} -> {self.to_mode}"
        return f"{text} ({self.reason})" if self.reason else text


@dataclass(frozen=True)
class DriverCondition:
    """What the controller knows of the driver beyond R: the driver states of one estimate (``driver_state``
    schema 2; a schema-1 source gives none, and the controller then acts on R alone, as the paper does).

    The names are those of ``dms.state.driver_states.DriverStatus`` (the vision side), copied field by field by
    the bridge. eyes_on_road: None = unknown (no face, eyes closed). awareness: [0, 1], 1 = fully attentive.
    """

    distracted: bool
    fatigue_level: FatigueLevel
    unresponsive: bool
    unobserved: bool
    eyes_on_road: bool | None
    awareness: float
    warning_level: WarningLevel
    warning_reason: str | None = None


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
    reason: why the step ran in fail-safe, mrm or held_stop (None in normal mode). In normal mode
    eta = max(eta_c(R), floor of the driver states) (:func:`control.response.authority_floor`).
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
    hazard: bool = False  # hazard flag: set in the minimum-risk manoeuvre and the held stop after it


def gain_names(n: int) -> tuple[str, ...]:
    """Names of ``n`` adaptive gains on the wire, in traces and in Rerun: xi0, xi1, ..."""
    return tuple(f"xi{i}" for i in range(n))
