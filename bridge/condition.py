"""The driver condition each controller step is given: a schema-2 estimate's driver states as
:class:`control.types.DriverCondition`, and the rule that never keeps one from a stale or missing estimate.

The rule (:func:`step_condition`, pure): the condition is that of the **newest accepted message**, and only
while that message is current, i.e. the vision liveliness token exists and the message arrived no more than
the stale limit ago (the watchdog's limit, ``--stale-limit``). Otherwise the step gets None (= the driver's
states are unknown, not "attentive"). Consequences:

- a hung or dead vision process (the watchdog's "estimate stale" / "vision process not alive" fail-safe): None;
- no message yet: None; a payload that failed validation never becomes the newest message (the receiver drops
  it), so its states never reach the loop;
- a fresh message whose R is unknown (no face, calibrating: the watchdog's "reaction time unknown" fail-safe)
  still gives its condition: an unobserved or unresponsive driver is exactly such an estimate;
- a schema-1 message (or a schema-2 one with ``states`` null) gives None: R alone decides, as the paper does.

The last good condition is never held past its estimate: the newest message replaces it, whatever it says.
"""

from __future__ import annotations

import math

from bridge.errors import BridgeError
from bridge.schema import DriverStateMsg
from bridge.wire import WireStatus
from control.types import WARNING_LEVELS, DriverCondition, WarningLevel


def warning_level_of(text: str) -> WarningLevel:
    """``text`` as a warning level of :data:`control.types.WARNING_LEVELS` (BridgeError otherwise)."""
    for level in WARNING_LEVELS:
        if level == text:
            return level
    raise BridgeError(f"warning level {text!r} is not one of {WARNING_LEVELS}")


def driver_condition(status: WireStatus) -> DriverCondition:
    """The control side's view of the driver states a message carries (the vision side's DriverStatus; same
    names; ``eyes_on_road`` is ``not eyes_off_road``, None staying unknown)."""
    return DriverCondition(
        distracted=status.distracted,
        fatigue_level=status.fatigue_level,
        unresponsive=status.unresponsive,
        unobserved=status.unobserved,
        eyes_on_road=None if status.eyes_off_road is None else not status.eyes_off_road,
        awareness=status.awareness,
        warning_level=warning_level_of(status.warning_level),
        warning_reason=status.warning_reason,
    )


def message_condition(msg: DriverStateMsg) -> DriverCondition | None:
    """The condition a validated message carries: None for schema 1 or ``states`` null."""
    return None if msg.states is None else driver_condition(msg.states)


def step_condition(
    latest: DriverStateMsg | None,
    latest_recv_s: float | None,
    now_s: float,
    vision_alive: bool,
    stale_limit_s: float,
) -> DriverCondition | None:
    """The condition for the step at ``now_s`` (the module's rule): the newest message's, while it is current."""
    if latest is None or latest_recv_s is None or not vision_alive or not math.isfinite(latest_recv_s):
        return None
    if now_s - latest_recv_s > stale_limit_s:
        return None
    return message_condition(latest)
