"""The vehicle's response to the driver states (issue 14): authority raised by the driver's condition, and the
minimum-risk manoeuvre (MRM) for an unresponsive driver. Parameters: :class:`control.params.ResponseParams`
(``[response]``).

Rules (pure functions; :class:`ResponseTracker` adds only the memory between steps, like
:class:`control.watchdog.Watchdog`):

- **Authority** (:func:`authority_floor`): eta = max(eta_c(R), floor). The floor is the largest value the
  driver's condition calls for: its warning level (pre_alert / alert / critical), distraction, its fatigue level
  (drowsy / microsleep / sleep) and unobserved. No condition (a schema-1 source) gives floor 0: R alone decides,
  as in the paper. A condition with an unknown level or an awareness outside [0, 1] gives floor 1 (a defined
  degraded state, never a silent 0).
- **Modes** (:func:`assess_response`), in this order:

  1. In ``mrm`` or ``held_stop`` the controller stays there until the driver has been *responsive* (a condition
     present, not unresponsive, a valid R, no fault such as a stale estimate) for ``release_s`` without a break;
     then ``normal``. A stale or missing estimate during the MRM keeps the MRM (it is the safer state) and
     restarts the release timer. ``mrm`` becomes ``held_stop`` once the speed is at or below ``stop_speed_mps``.
  2. Otherwise an unresponsive driver (``condition.unresponsive``) starts the MRM, whatever R says (an
     unresponsive driver often has no valid R: no face, eyes closed), and also when the estimate that carries
     the flag is reported stale: the last thing known of the driver is that they do not respond.
  3. Otherwise a fault or an invalid R is ``failsafe`` (eta = 1), as before; else ``normal``.

- **MRM command** (:func:`mrm_request`, applied through :meth:`control.engine.Engine.step`'s ``u_cap_mps2``):
  full machine authority (eta = 1) and u = min(u_follow, a_stop), where u_follow is the machine's following law
  (so the car never brakes less than following the lead safely needs) and a_stop the stop target: from the
  command applied when the MRM began it ramps down at ``mrm_jerk_mps3`` to ``-mrm_decel_mps2`` and stays there
  until the car stands; the held stop keeps ``-mrm_decel_mps2`` (brake held, speed 0). The limit bounds the
  MRM's own request: with a lead that brakes harder the following law brakes harder too (safety over comfort).
  The hazard flag is on in ``mrm`` and ``held_stop``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from control.params import ResponseParams
from control.types import FAILSAFE, HELD_STOP, MRM, NORMAL, DriverCondition, Mode, ModeChange

UNRESPONSIVE = "unresponsive driver"
_EPS = 1e-9


def _warning_floors(p: ResponseParams) -> dict[str, float]:
    return {"none": 0.0, "pre_alert": p.eta_pre_alert, "alert": p.eta_alert, "critical": p.eta_critical}


def _fatigue_floors(p: ResponseParams) -> dict[str, float]:
    return {"none": 0.0, "drowsy": p.eta_drowsy, "microsleep": p.eta_microsleep, "sleep": p.eta_sleep}


def authority_floor(condition: DriverCondition | None, p: ResponseParams) -> tuple[float, str | None]:
    """(floor of eta in [0, 1], the state that set it): see the module docstring. Ties name the more specific
    state (unresponsive, fatigue, distraction, unobserved, then the warning level)."""
    if condition is None:
        return 0.0, None
    warning = _warning_floors(p).get(condition.warning_level)
    if warning is None:
        return 1.0, f"unknown warning level {condition.warning_level!r}"
    fatigue = _fatigue_floors(p).get(condition.fatigue_level)
    if fatigue is None:
        return 1.0, f"unknown fatigue level {condition.fatigue_level!r}"
    a = condition.awareness
    if not (isinstance(a, int | float) and math.isfinite(a) and 0.0 <= a <= 1.0):
        return 1.0, f"invalid awareness {a!r}"
    candidates: list[tuple[float, str]] = [
        (1.0 if condition.unresponsive else 0.0, "unresponsive"),
        (fatigue, condition.fatigue_level),
        (p.eta_distracted if condition.distracted else 0.0, "distracted"),
        (p.eta_unobserved if condition.unobserved else 0.0, "unobserved"),
        (warning, f"warning {condition.warning_level}"),
    ]
    best, why = 0.0, None
    for value, reason in candidates:
        if value > best:
            best, why = value, reason
    return best, why


def raised_authority(eta_c: float, floor: float) -> float:
    """eta = max(eta_c(R), floor)."""
    return eta_c if eta_c >= floor else floor


def response_eta(mode: Mode, eta_c: float, condition: DriverCondition | None, p: ResponseParams) -> float:
    """The step's eta in ``mode`` from eta_c (the R-based eta, 1 in fail-safe): 1 in ``mrm`` and
    ``held_stop``, raised to the condition's :func:`authority_floor` in ``normal``, eta_c otherwise."""
    if mode in (MRM, HELD_STOP):
        return 1.0
    if mode == NORMAL:
        return raised_authority(eta_c, authority_floor(condition, p)[0])
    return eta_c


def responsive(r_valid: bool, fault: str | None, condition: DriverCondition | None) -> bool:
    """The driver counts as responsive: a condition present, not unresponsive, a valid R and no fault."""
    return r_valid and fault is None and condition is not None and not condition.unresponsive


@dataclass(frozen=True)
class Decision:
    """One step's mode, the reason it is not normal (None in normal) and the release timer's start."""

    mode: Mode
    reason: str | None
    responsive_since_s: float | None = None


def assess_response(
    mode: Mode,
    responsive_since_s: float | None,
    now_s: float,
    r_valid: bool,
    fault: str | None,
    condition: DriverCondition | None,
    speed_mps: float,
    p: ResponseParams,
) -> Decision:
    """The mode of this step from the previous ``mode`` and release timer (see the module docstring).

    ``r_valid``: R is a finite number >= 0; ``fault``: why the estimate cannot be used though it may hold a
    number (stale, vision gone), None when it can; ``speed_mps``: the follower's speed at this step."""
    if mode in (MRM, HELD_STOP):
        if responsive(r_valid, fault, condition):
            since = now_s if responsive_since_s is None else responsive_since_s
            if now_s - since >= p.release_s - _EPS:
                return Decision(NORMAL, None, None)
            stay = f"{UNRESPONSIVE}; responsive again, release after {p.release_s:g} s"
        else:
            since = None
            if fault is not None:
                stay = f"{UNRESPONSIVE}; {fault}: staying in {mode}"
            elif condition is None:
                stay = f"{UNRESPONSIVE}; no driver states: staying in {mode}"
            elif condition.unresponsive:
                stay = UNRESPONSIVE
            else:
                stay = f"{UNRESPONSIVE}; reaction time unknown: staying in {mode}"
        stopped = mode == HELD_STOP or speed_mps <= p.stop_speed_mps + _EPS
        return Decision(HELD_STOP if stopped else MRM, stay, since)
    if condition is not None and condition.unresponsive:
        return Decision(MRM, UNRESPONSIVE, None)
    if fault is not None or not r_valid:
        return Decision(FAILSAFE, fault or "reaction time unknown", None)
    return Decision(NORMAL, None, None)


def mrm_request(mode: Mode, previous_mps2: float, dt_s: float, p: ResponseParams) -> float:
    """The stop target a_stop of this step, m/s^2: in ``mrm`` one jerk-limited step from ``previous_mps2``
    towards -mrm_decel_mps2 (never above ``previous_mps2``), in ``held_stop`` -mrm_decel_mps2."""
    floor = -p.mrm_decel_mps2
    if mode == HELD_STOP:
        return floor
    target = previous_mps2 - p.mrm_jerk_mps3 * dt_s
    return floor if target < floor else target


class ResponseTracker:
    """The memory of :func:`assess_response` and :func:`mrm_request` between steps: ``update`` once per step
    returns the :class:`Decision`; ``stop_target_mps2`` the MRM's stop target (None outside the MRM);
    ``transitions`` every mode change, ``last_transition`` the one of the last ``update`` (or None)."""

    def __init__(self, p: ResponseParams, dt_s: float, initial_mode: Mode = NORMAL) -> None:
        self.p = p
        self.dt_s = dt_s
        self.mode: Mode = initial_mode
        self.reason: str | None = None
        self.responsive_since_s: float | None = None
        self.stop_target_mps2: float | None = None
        self.transitions: list[ModeChange] = []
        self.last_transition: ModeChange | None = None

    def update(
        self,
        now_s: float,
        r_valid: bool,
        fault: str | None,
        condition: DriverCondition | None,
        speed_mps: float,
        applied_mps2: float,
        failsafe_reason: str | None = None,
    ) -> Decision:
        """``applied_mps2``: the command applied at the previous step (where the stop target starts);
        ``failsafe_reason``: the reason to report in fail-safe when more precise than ``fault`` (an invalid R)."""
        d = assess_response(self.mode, self.responsive_since_s, now_s, r_valid, fault, condition, speed_mps, self.p)
        if d.mode == FAILSAFE and failsafe_reason is not None:
            d = replace(d, reason=failsafe_reason)
        self.last_transition = None
        if d.mode != self.mode:
            why = d.reason
            if d.mode == NORMAL and self.mode in (MRM, HELD_STOP):
                why = f"driver responsive for {self.p.release_s:g} s"
            elif d.mode == NORMAL:
                why = "estimate valid again"
            tr = ModeChange(now_s, self.mode, d.mode, why)
            self.transitions.append(tr)
            self.last_transition = tr
        if d.mode in (MRM, HELD_STOP):
            start = self.stop_target_mps2
            if start is None:
                start = max(applied_mps2, -self.p.mrm_decel_mps2) if math.isfinite(applied_mps2) else 0.0
            self.stop_target_mps2 = mrm_request(d.mode, start, self.dt_s, self.p)
        else:
            self.stop_target_mps2 = None
        self.mode, self.reason, self.responsive_since_s = d.mode, d.reason, d.responsive_since_s
        return d
