"""Synthetic driver-state traces for the scenario suite: what the driver does (look at the road, look away, close
the eyes, leave the camera's view) becomes, step by step, the :class:`~control.types.DriverCondition` the vision
side would send for it.

:class:`SyntheticDriver` restates the rules of ``dms.state.driver_states.DriverStatesTracker`` and
``dms.state.awareness`` (control may not import dms) with the defaults of ``dms/state/states_config.py``
(``[states]``), collected in :class:`DmsTimings`; ``tests/test_scenario_suite.py`` checks that the two agree,
both the numbers and the warning levels on the same behaviour. What it does not model: drowsiness (it needs
minutes of PERCLOS, blink durations or yawns), head movement (a closed-eyed or absent driver is still), and the
frame rate (one sample per control step).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

from control.types import WARNING_LEVELS, DriverCondition, FatigueLevel

Look = Literal["road", "away", "closed", "no_face"]
LOOKS: tuple[Look, ...] = ("road", "away", "closed", "no_face")
_EPS = 1e-9


@dataclass(frozen=True)
class DmsTimings:
    """The dms thresholds the generator uses: the defaults of ``dms/state/states_config.py`` and
    ``[temporal] long_closure_s``, with their sources as named there."""

    glance_min_s: float = 0.3  # shorter off-road stretches are saccades (chosen in dms)
    long_glance_s: float = 3.0  # Euro NCAP: a single glance away >= 3 s is a distraction
    vats_window_s: float = 30.0  # Euro NCAP: visual attention time-sharing window
    vats_away_s: float = 10.0  # Euro NCAP: > 10 s of glances away within the window
    long_closure_s: float = 0.5  # dms [temporal]: a closure this long is no blink: microsleep while < sleep_s
    sleep_s: float = 3.0  # Euro NCAP: eyes closed > 3 s is sleep
    unobserved_s: float = 1.0  # no face this long: unobserved (chosen in dms)
    unresponsive_s: float = 6.0  # no face or eyes closed without head movement this long (chosen in dms)
    distracted_drain_per_s: float = 1.0 / 11.0  # openpilot: awareness drains over 11 s
    fatigue_drain_per_s: float = 1.0 / 6.0  # chosen in dms: microsleep/sleep drain faster
    recovery_min: float = 1.25  # openpilot recovery factor at awareness 1
    recovery_max: float = 5.0  # openpilot recovery factor at awareness 0
    pre_alert_awareness: float = 8.0 / 11.0  # openpilot: 8 s before terminal of 11
    alert_awareness: float = 6.0 / 11.0  # openpilot: 6 s before terminal of 11
    critical_awareness: float = 0.0  # openpilot: terminal
    warning_hysteresis: float = 0.1  # chosen in dms
    warning_min_s: float = 1.0  # chosen in dms: a level is held at least this long


class SyntheticDriver:
    """One :meth:`step` per control step: the :class:`DriverCondition` after the driver did ``look`` at ``t_s``.

    Rules (those of the dms tracker): a glance away starts at the first off-road sample and ends at the first
    on-road sample or without a face (closed eyes hold it); distraction = the glance in progress lasts
    ``long_glance_s`` or the glances (each >= ``glance_min_s``) in the last ``vats_window_s`` sum to more than
    ``vats_away_s``; an eye closure is a microsleep from ``long_closure_s`` and sleep from ``sleep_s``;
    unobserved after ``unobserved_s`` without a face; unresponsive after ``unresponsive_s`` of closed eyes or
    no face; the awareness changes over each interval by what the earlier sample showed (off road: drains
    1/11 per s, microsleep or sleep: 1/6 per s, on road: recovers, otherwise held); the warning level is the
    highest awareness threshold reached (with hysteresis) or the floor of a state (unresponsive critical,
    sleep alert, microsleep pre_alert), held at least ``warning_min_s``."""

    def __init__(self, timings: DmsTimings | None = None) -> None:
        self.k = timings or DmsTimings()
        self._last_t: float | None = None
        self._glance_onset: float | None = None
        self._glances: deque[tuple[float, float]] = deque()
        self._closed_since: float | None = None
        self._no_face_since: float | None = None
        self._still_since: float | None = None
        self.awareness = 1.0
        self._drive: Literal["distracted", "fatigued", "attentive", "hold"] = "hold"
        self._drain_reason = "eyes_off_road"
        self._level = 0
        self._aw_level = 0
        self._level_since = 0.0
        self._reason: str | None = None

    def _awareness_step(self, dt: float) -> None:
        k, a = self.k, self.awareness
        if self._drive == "distracted":
            a -= k.distracted_drain_per_s * dt
        elif self._drive == "fatigued":
            a -= k.fatigue_drain_per_s * dt
        elif self._drive == "attentive":
            a += ((k.recovery_max - k.recovery_min) * (1.0 - a) + k.recovery_min) * k.distracted_drain_per_s * dt
        self.awareness = min(1.0, max(0.0, a))

    def _awareness_level(self) -> int:
        k, a = self.k, self.awareness
        entered = kept = 0
        for i, thr in enumerate((k.pre_alert_awareness, k.alert_awareness, k.critical_awareness), start=1):
            if a <= thr + 1e-12:
                entered = i
            if a <= thr + k.warning_hysteresis + 1e-12:
                kept = i
        return max(entered, min(self._aw_level, kept))

    def _distracted(self, t_s: float, face: bool, away: bool | None) -> bool:
        """Glances and time-sharing: a long glance, or too much glance-away time within the window."""
        k = self.k
        if self._glance_onset is not None and (not face or away is False):
            if t_s - self._glance_onset >= k.glance_min_s - _EPS:
                self._glances.append((self._glance_onset, t_s))
            self._glance_onset = None
        if face and away is True and self._glance_onset is None:
            self._glance_onset = t_s
        while self._glances and self._glances[0][1] < t_s - k.vats_window_s:
            self._glances.popleft()
        away_s = 0.0 if self._glance_onset is None else t_s - self._glance_onset
        lo = t_s - k.vats_window_s
        window_s = sum(max(0.0, min(b, t_s) - max(a, lo)) for a, b in self._glances)
        if away_s >= k.glance_min_s - _EPS:
            window_s += min(away_s, k.vats_window_s)
        return away_s >= k.long_glance_s - _EPS or window_s > k.vats_away_s + _EPS

    def _fatigue(self, t_s: float, look: Look) -> tuple[bool, bool, FatigueLevel]:
        """(sleep, microsleep, fatigue level) from how long the eyes have been closed."""
        k = self.k
        if look == "closed":
            self._closed_since = t_s if self._closed_since is None else self._closed_since
        else:
            self._closed_since = None
        closed_s = 0.0 if self._closed_since is None else t_s - self._closed_since
        sleep = look == "closed" and closed_s >= k.sleep_s - _EPS
        microsleep = look == "closed" and closed_s >= k.long_closure_s - _EPS and not sleep
        fatigue: FatigueLevel = "sleep" if sleep else "microsleep" if microsleep else "none"
        return sleep, microsleep, fatigue

    def _observed(self, t_s: float, face: bool, look: Look) -> tuple[bool, bool]:
        """(unobserved, unresponsive): no face for long; eyes closed or no face, and still, for long."""
        k = self.k
        if face:
            self._no_face_since = None
        elif self._no_face_since is None:
            self._no_face_since = t_s
        unobserved = self._no_face_since is not None and t_s - self._no_face_since >= k.unobserved_s - _EPS
        if look in ("closed", "no_face"):
            self._still_since = t_s if self._still_since is None else self._still_since
        else:
            self._still_since = None
        unresponsive = self._still_since is not None and t_s - self._still_since >= k.unresponsive_s - _EPS
        return unobserved, unresponsive

    def _warning(
        self, t_s: float, dt: float, away: bool | None, sleep: bool, microsleep: bool, unresponsive: bool
    ) -> None:
        """Awareness over the interval since the last sample, by what that sample showed; then the level."""
        k = self.k
        self._awareness_step(dt)
        if self._drive == "fatigued":
            self._drain_reason = "eyes_closed"
        elif self._drive == "distracted":
            self._drain_reason = "eyes_off_road"
        self._drive = (
            "fatigued"
            if sleep or microsleep
            else "distracted"
            if away is True
            else "attentive"
            if away is False
            else "hold"
        )
        floor, floor_reason = (
            (3, "unresponsive")
            if unresponsive
            else (2, "sleep")
            if sleep
            else (1, "microsleep")
            if microsleep
            else (0, None)
        )
        aw = self._awareness_level()
        level = max(aw, floor)
        if level < self._level and t_s - self._level_since < k.warning_min_s - _EPS:
            level = self._level
        self._aw_level = aw
        if level != self._level:
            self._reason = None
            if level > 0:
                self._reason = floor_reason if floor >= aw and floor_reason is not None else self._drain_reason
            self._level, self._level_since = level, t_s

    def step(self, t_s: float, look: Look) -> DriverCondition:
        """The driver's condition after a sample at ``t_s`` showing ``look``: attention, fatigue, observation,
        then awareness and the warning level from them (the order of dms.state.driver_states)."""
        if look not in LOOKS:
            raise ValueError(f"unknown look {look!r} (one of {', '.join(LOOKS)})")
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        face = look != "no_face"
        away: bool | None = True if look == "away" else False if look == "road" else None
        distracted = self._distracted(t_s, face, away)
        sleep, microsleep, fatigue = self._fatigue(t_s, look)
        unobserved, unresponsive = self._observed(t_s, face, look)
        self._warning(t_s, dt, away, sleep, microsleep, unresponsive)
        return DriverCondition(
            distracted=distracted,
            fatigue_level=fatigue,
            unresponsive=unresponsive,
            unobserved=unobserved,
            eyes_on_road=None if away is None else not away,
            awareness=self.awareness,
            warning_level=WARNING_LEVELS[self._level],
            warning_reason=self._reason,
        )
