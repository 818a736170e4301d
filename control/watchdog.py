"""Fail-safe watchdog for the live controller: decides normal vs fail-safe from the freshness of the estimate.

:func:`assess` is a pure function; :class:`Watchdog` adds only the memory needed to report transitions
(e.g. "entered fail-safe: estimate stale 0.62 s")."""

from __future__ import annotations

import math

from control.errors import ControlError
from control.types import FAILSAFE, NORMAL, Mode, ModeChange


def assess(
    now_s: float,
    last_valid_estimate_time_s: float | None,
    reaction_time_s: float | None,
    vision_alive: bool,
    stale_limit_s: float,
) -> tuple[Mode, str | None]:
    """(mode, reason): fail-safe if the vision process is gone, no valid estimate arrived yet, the last one is
    older than ``stale_limit_s``, or R is unknown (None, NaN, negative, infinite); normal otherwise."""
    if not vision_alive:
        return FAILSAFE, "vision process not alive"
    if last_valid_estimate_time_s is None or not math.isfinite(last_valid_estimate_time_s):
        return FAILSAFE, "no valid estimate yet"
    age = now_s - last_valid_estimate_time_s
    if age > stale_limit_s:
        return FAILSAFE, f"estimate stale {age:.2f} s"
    if reaction_time_s is None or not math.isfinite(reaction_time_s) or reaction_time_s < 0.0:
        return FAILSAFE, "reaction time unknown"
    return NORMAL, None


def describe(change: ModeChange) -> str:
    """The watchdog's one line for a change: "entered fail-safe: <reason>" or "left fail-safe: ..."."""
    if change.to_mode == FAILSAFE:
        return f"entered fail-safe: {change.reason}"
    return "left fail-safe: estimate valid again"


class Watchdog:
    """``evaluate`` returns (mode, reason); ``last_transition`` is set when that call changed the mode."""

    def __init__(self, stale_limit_s: float = 0.5, initial_mode: Mode = FAILSAFE) -> None:
        if not (math.isfinite(stale_limit_s) and stale_limit_s > 0.0):
            raise ControlError(f"stale_limit_s must be a positive number, got {stale_limit_s!r}")
        self.stale_limit_s = stale_limit_s
        self.mode: Mode = initial_mode
        self.reason: str | None = None
        self.last_transition: ModeChange | None = None
        self.transitions: list[ModeChange] = []

    def evaluate(
        self,
        now_s: float,
        last_valid_estimate_time_s: float | None,
        reaction_time_s: float | None,
        vision_alive: bool,
    ) -> tuple[Mode, str | None]:
        mode, reason = assess(
            now_s, last_valid_estimate_time_s, reaction_time_s, vision_alive, self.stale_limit_s
        )
        self.last_transition = None
        if mode != self.mode:
            tr = ModeChange(now_s, self.mode, mode, reason)
            self.last_transition = tr
            self.transitions.append(tr)
        self.mode, self.reason = mode, reason
        return mode, reason
