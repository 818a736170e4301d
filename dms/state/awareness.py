"""Awareness budget and warning levels (pure functions; openpilot's driver-monitoring scheme).

Awareness a in [0, 1] starts at 1. Over the dt seconds from one frame to the next, by what the earlier frame showed:

- eyes off road: a -= ``distracted_drain_per_s`` dt (openpilot: 1/11 per s, so from 1 the pre-alert threshold
  8/11 is reached after 3 s of looking away, the Euro NCAP long-distraction limit, the alert 6/11 after 5 s and
  critical 0 after 11 s);
- microsleep or sleep (eyes closed past the long-closure limit): a -= ``fatigue_drain_per_s`` dt (1/6 per s);
- attentive (face, eyes open, on road): a += ((recovery_max - recovery_min)(1 - a) + recovery_min)
  ``distracted_drain_per_s`` dt (openpilot's recovery: fast when low, 1.25x the drain rate near 1);
- otherwise (no face, eyes closed in a blink, gaze unknown): a is held.

Warning level, 0 none .. 3 critical: the highest level whose threshold a is at or below (``pre_alert_awareness``,
``alert_awareness``, ``critical_awareness``) or a state's floor (drowsy and microsleep: pre_alert; sleep: alert;
unresponsive: critical). Hysteresis: a level entered through awareness is left only when a is above its threshold
plus ``warning_hysteresis``, and no level drops before it was held ``warning_min_s``.
"""

from __future__ import annotations

from typing import Literal

from dms.state.states_config import DriverStatesConfig

WarningLevel = Literal["none", "pre_alert", "alert", "critical"]
WARNING_LEVELS: tuple[WarningLevel, ...] = ("none", "pre_alert", "alert", "critical")
Drive = Literal["distracted", "fatigued", "attentive", "hold"]


def awareness_step(a: float, drive: Drive, dt_s: float, cfg: DriverStatesConfig) -> float:
    """Awareness after ``dt_s`` seconds of ``drive`` (see the module docstring), clipped to [0, 1]."""
    if drive == "distracted":
        a -= cfg.distracted_drain_per_s * dt_s
    elif drive == "fatigued":
        a -= cfg.fatigue_drain_per_s * dt_s
    elif drive == "attentive":
        factor = (cfg.recovery_max - cfg.recovery_min) * (1.0 - a) + cfg.recovery_min
        a += factor * cfg.distracted_drain_per_s * dt_s
    return min(1.0, max(0.0, a))


def awareness_drive(eyes_closed_long: bool, eyes_open: bool, off_road: bool | None) -> Drive:
    """What a frame does to the awareness: a microsleep or sleep drains it (``fatigued``), open eyes off the road
    drain it (``distracted``), open eyes on the road recover it (``attentive``), anything else holds it."""
    if eyes_closed_long:
        return "fatigued"
    if eyes_open and off_road is True:
        return "distracted"
    if eyes_open and off_road is False:
        return "attentive"
    return "hold"


def warning_floor(unresponsive: bool, fatigue_level: str) -> tuple[int, str | None]:
    """(lowest warning level, reason) a state demands: unresponsive critical, sleep alert, microsleep and drowsy
    pre_alert."""
    if unresponsive:
        return 3, "unresponsive"
    if fatigue_level == "sleep":
        return 2, "sleep"
    if fatigue_level in ("microsleep", "drowsy"):
        return 1, fatigue_level
    return 0, None


def _thresholds(cfg: DriverStatesConfig) -> tuple[float, float, float]:
    return cfg.pre_alert_awareness, cfg.alert_awareness, cfg.critical_awareness


def awareness_level(a: float, held: int, cfg: DriverStatesConfig) -> int:
    """The awareness part of the warning level (0..3) with hysteresis, given the level ``held`` so far."""
    entered = 0
    kept = 0
    for k, thr in enumerate(_thresholds(cfg), start=1):
        if a <= thr + 1e-12:
            entered = k
        if a <= thr + cfg.warning_hysteresis + 1e-12:
            kept = k
    return max(entered, min(held, kept))


def warning_level(
    a: float, floor: int, prev: int, prev_awareness_level: int, held_s: float, cfg: DriverStatesConfig
) -> tuple[int, int]:
    """(warning level 0..3, its awareness part) from awareness ``a``, the states' ``floor``, the previous level
    ``prev`` (held ``held_s`` s) and the previous awareness part."""
    aw = awareness_level(a, prev_awareness_level, cfg)
    level = max(aw, floor)
    if level < prev and held_s < cfg.warning_min_s - 1e-9:
        level = prev
    return level, aw
