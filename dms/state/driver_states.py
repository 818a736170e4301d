"""Driver states with timing: distraction, fatigue levels, unobserved, unresponsive, awareness and warnings.

:class:`DriverStatesTracker` runs after :class:`dms.state.temporal.DriverMonitor` on every frame and turns its
:class:`~dms.state.temporal.TemporalState`, the frame's gaze (:mod:`dms.gaze`) and the completed eye events into one
:class:`DriverStatus` per frame (a frozen record a bus message can copy field by field) and :class:`StateEvent` s
with onset and offset. Thresholds: :class:`dms.state.states_config.DriverStatesConfig` (``[states]``).

States (each an event in ``events.json`` from the frame it was entered to the first frame it no longer held):

- ``glance_away``: a glance off the road zone of at least ``glance_min_s`` (:mod:`dms.state.attention`).
- ``distraction``: a glance away in progress for ``long_glance_s`` (reason ``long_glance``; Euro NCAP 3 s) or
  more than ``vats_away_s`` of glances within ``vats_window_s`` (reason ``time_sharing``; Euro NCAP 10 s in 30 s).
- fatigue, ``fatigue_level`` none < drowsy < microsleep < sleep: ``drowsy`` once at least ``drowsy_min_covered_s``
  is observed and PERCLOS >= ``drowsy_perclos``, the mean blink duration >= ``drowsy_blink_s`` or the yawns in
  the yawn window >= ``drowsy_yawns`` (reason ``perclos``, ``blink_duration``, ``yawns``); ``microsleep``: a long
  closure (the temporal stage's, >= 0.5 s mostly closed) that reopens before ``sleep_s`` (the event is the
  closure itself, onset to reopening; the column is set while it runs); ``sleep``: the eyes mostly closed for
  ``sleep_s`` (event from that moment to the reopening).
- ``unobserved``: no face (or no valid features) for ``unobserved_s``: a covered camera or a driver out of view.
  It is neither distraction nor sleep; awareness is held.
- ``unresponsive``: no face or eyes closed, and no head movement faster than ``head_motion_deg_s``, for
  ``unresponsive_s``.
- ``warning``: a warning level above none (:mod:`dms.state.awareness`), with ``level`` and ``reason``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal, NamedTuple

from dms.errors import DmsError
from dms.gaze import Gaze
from dms.state.attention import UNKNOWN_NEUTRAL, Glance, GlanceTracker, NeutralPose, RoadZone, off_road, road_zone
from dms.state.awareness import (
    WARNING_LEVELS,
    Drive,
    awareness_drive,
    awareness_step,
    warning_floor,
    warning_level,
)
from dms.state.events import DriverEvent
from dms.state.head import head_from_neutral_deg
from dms.state.states_config import DriverStatesConfig
from dms.state.temporal import TemporalState

StateKind = Literal[
    "glance_away", "distraction", "drowsy", "microsleep", "sleep", "unobserved", "unresponsive", "warning"
]
FatigueLevel = Literal["none", "drowsy", "microsleep", "sleep"]
FATIGUE_LEVELS: tuple[FatigueLevel, ...] = ("none", "drowsy", "microsleep", "sleep")
# warning reason codes: the state that set the level (a floor) or what drained the awareness
WARNING_REASONS: tuple[str, ...] = ("eyes_off_road", "eyes_closed", "drowsy", "microsleep", "sleep", "unresponsive")


def drowsy_reason(
    perclos: float, covered_s: float, blink_durations_s: list[float], yawns: int, cfg: DriverStatesConfig
) -> str | None:
    """Why the driver is drowsy (``perclos``, ``blink_duration``, ``yawns``), or None: only once at least
    ``drowsy_min_covered_s`` of valid time is observed."""
    if covered_s < cfg.drowsy_min_covered_s - 1e-9:
        return None
    if perclos >= cfg.drowsy_perclos:
        return "perclos"
    n = len(blink_durations_s)
    if n >= cfg.drowsy_blink_min_count and sum(blink_durations_s) / n >= cfg.drowsy_blink_s:
        return "blink_duration"
    if yawns >= cfg.drowsy_yawns:
        return "yawns"
    return None


def fatigue_level(sleep: bool, microsleep: bool, drowsy: str | None) -> FatigueLevel:
    """The most severe fatigue state that holds."""
    return "sleep" if sleep else "microsleep" if microsleep else "drowsy" if drowsy is not None else "none"


@dataclass(frozen=True)
class StateEvent:
    """A completed driver-state event over the frames ``onset_frame`` .. ``last_frame`` (as :class:`DriverEvent`:
    ``offset_s`` is the time of the first frame after it, ``duration_s = offset_s - onset_s``)."""

    kind: StateKind
    onset_s: float
    offset_s: float
    duration_s: float
    onset_frame: int | None = None
    last_frame: int | None = None
    level: str | None = None  # warning: pre_alert | alert | critical
    reason: str | None = None  # distraction: long_glance | time_sharing; drowsy: perclos | ...; warning: a code


@dataclass(frozen=True)
class DriverStatus:
    """The driver's state after one frame (a frozen record; ``frames.csv`` has the same names as columns)."""

    timestamp_s: float
    gaze_yaw_deg: float | None  # head yaw + eye-in-head yaw, deg (None = unknown)
    gaze_pitch_deg: float | None
    gaze_source: str  # iris | head | none
    road_yaw_deg: float  # centre of the road zone, deg
    road_pitch_deg: float
    road_zone_learnt: bool
    eyes_off_road: bool | None  # None = unknown (no face, eyes closed)
    eyes_off_road_s: float  # duration of the glance away in progress, s
    glance_away_window_s: float  # glance-away time within vats_window_s, s
    distracted: bool
    distraction_reason: str | None  # long_glance | time_sharing
    fatigue_level: FatigueLevel
    drowsy_reason: str | None  # perclos | blink_duration | yawns
    no_face_s: float  # duration of the no-face stretch in progress, s
    unobserved: bool
    unresponsive_s: float  # time without a face or with the eyes closed and no head movement, s
    unresponsive: bool
    awareness: float  # [0, 1]
    warning_level: str  # none | pre_alert | alert | critical
    warning_reason: str | None  # a code of WARNING_REASONS (None at level none)
    # head pose relative to the driver's neutral pose (dms.state.attention.NeutralPose), deg (None = unknown);
    # from the first frames on with the running estimate, calibrated once neutral_calibrated
    yaw_from_neutral_deg: float | None = None
    pitch_from_neutral_deg: float | None = None
    neutral_calibrated: bool = False


class _Attention(NamedTuple):
    zone: RoadZone
    away: bool | None  # eyes off the road zone (None = unknown: eyes closed, no face)
    away_s: float
    window_s: float
    distracted: bool
    reason: str  # long_glance | time_sharing (used when distracted)
    discarded: bool  # a glance off the default zone undone when the zone was learnt


class _Fatigue(NamedTuple):
    sleep: bool
    microsleep: bool
    drowsy: str | None
    fatigue: FatigueLevel


class _Observation(NamedTuple):
    no_face_s: float
    unobserved: bool
    unresp_s: float
    unresponsive: bool


class _Open:
    """An open state event."""

    __slots__ = ("onset_s", "onset_frame", "last_frame", "reason", "level")

    def __init__(self, t: float, frame: int | None, reason: str | None, level: str | None = None) -> None:
        self.onset_s, self.onset_frame, self.last_frame, self.reason, self.level = t, frame, frame, reason, level

    def event(self, kind: StateKind, offset_s: float) -> StateEvent:
        return StateEvent(
            kind,
            self.onset_s,
            offset_s,
            offset_s - self.onset_s,
            self.onset_frame,
            self.last_frame,
            self.level,
            self.reason,
        )


class DriverStatesTracker:
    """Per-driver state stage: ``update`` once per frame after the temporal monitor; ``finish`` at the end."""

    def __init__(self, cfg: DriverStatesConfig | None = None, long_closure_s: float = 0.5, max_gap_s: float = 0.5):
        self.cfg = cfg or DriverStatesConfig()
        if not long_closure_s < self.cfg.sleep_s:
            raise DmsError("states config: need sleep_s > temporal.long_closure_s")
        self.max_gap_s = max_gap_s
        self.long_closure_s = long_closure_s
        self._neutral = UNKNOWN_NEUTRAL  # of the last frame (the temporal stage learns it)
        self._glances = GlanceTracker(self.cfg)
        self._open: dict[StateKind, _Open] = {}
        self._blinks: deque[tuple[float, float]] = deque()  # (onset_s, duration_s) of closures in blink_window_s
        self._slept = False  # a sleep was flagged since the last long-closure event (no microsleep then)
        self._last_t: float | None = None
        self._last_dt = 0.0
        self._last_frame: int | None = None
        self._no_face_since: float | None = None
        self._unresp_since: float | None = None
        self._prev_pose: tuple[float, float, float] | None = None  # (t, yaw, pitch) of the last valid frame
        self.awareness = 1.0
        self._level = 0
        self._aw_level = 0
        self._level_since = 0.0
        self._drain_reason = "eyes_off_road"
        self._drive: Drive = "hold"  # what the last frame showed: applies until the next one
        self._aw_at_glance_onset = 1.0  # awareness when the glance in progress began
        self.last: DriverStatus | None = None

    @property
    def neutral(self) -> NeutralPose:
        """The driver's neutral head pose and gaze of the last frame (learnt by the temporal stage,
        :attr:`dms.state.temporal.DriverMonitor.neutral`, and handed over with each frame)."""
        return self._neutral

    # ---------------------------------------------------------------- helpers
    def _set(
        self, kind: StateKind, on: bool, t: float, frame: int | None, out: list[StateEvent], reason: str | None = None
    ) -> None:
        ev = self._open.get(kind)
        if on and ev is None:
            self._open[kind] = _Open(t, frame, reason)
        elif on and ev is not None:
            ev.last_frame = frame
        elif not on and ev is not None:
            out.append(ev.event(kind, t))
            del self._open[kind]

    @staticmethod
    def _glance_ended(glance: Glance | None, out: list[StateEvent]) -> None:
        """A finished glance (the tracker's step returns it once) as a ``glance_away`` event."""
        if glance is not None:
            duration_s = glance.offset_s - glance.onset_s
            out.append(
                StateEvent(
                    "glance_away", glance.onset_s, glance.offset_s, duration_s, glance.onset_frame, glance.last_frame
                )
            )

    def _closures(self, events: list[DriverEvent], out: list[StateEvent]) -> None:
        """Blink durations for drowsiness; long closures that did not become sleep are microsleeps."""
        for ev in events:
            if ev.kind not in ("blink", "long_closure"):
                continue
            self._blinks.append((ev.onset_s, ev.duration_s))
            if ev.kind == "long_closure":
                if self._slept:
                    self._slept = False
                elif self.long_closure_s - 1e-9 <= ev.duration_s < self.cfg.sleep_s:
                    out.append(
                        StateEvent("microsleep", ev.onset_s, ev.offset_s, ev.duration_s, ev.onset_frame, ev.last_frame)
                    )

    def _drowsy(self, t: float, perclos: float, covered_s: float, yawns: int) -> str | None:
        while self._blinks and self._blinks[0][0] < t - self.cfg.blink_window_s:
            self._blinks.popleft()
        return drowsy_reason(perclos, covered_s, [d for _, d in self._blinks], yawns, self.cfg)

    def _attention(
        self,
        t: float,
        frame: int | None,
        gaze: Gaze,
        eyes_open: bool,
        valid: bool,
        neutral: NeutralPose,
        out: list[StateEvent],
    ) -> _Attention:
        """The road zone, the glance away in progress and distraction (long glance or time sharing)."""
        cfg = self.cfg
        was_learnt = self._neutral.calibrated
        zone = road_zone(neutral, cfg)
        self._neutral = neutral
        away = off_road(gaze, zone, cfg) if eyes_open else None
        discarded = zone.learnt and not was_learnt and away is False and self._glances.onset_s is not None
        if discarded:
            self._glances.discard()  # off the default zone only: not a glance, and its drain is undone below
        self._glance_ended(self._glances.step(t, frame, away, valid), out)
        away_s = self._glances.away_s(t)
        window_s = self._glances.window_s(t)
        long_glance = away_s >= cfg.long_glance_s - 1e-9
        vats = window_s > cfg.vats_away_s + 1e-9
        distracted = long_glance or vats
        reason = "long_glance" if long_glance else "time_sharing"
        self._set("distraction", distracted, t, frame, out, reason)
        return _Attention(zone, away, away_s, window_s, distracted, reason, discarded)

    def _fatigue(
        self,
        t: float,
        frame: int | None,
        valid: bool,
        eye_closed: bool,
        eye_closed_s: float,
        long_closure_active: bool,
        perclos: float,
        perclos_covered_s: float,
        yawns_in_window: int,
        out: list[StateEvent],
    ) -> _Fatigue:
        """Sleep, microsleep and drowsiness, and the fatigue level they give."""
        sleep = valid and eye_closed and eye_closed_s >= self.cfg.sleep_s - 1e-9
        if sleep:
            self._slept = True
        microsleep = valid and long_closure_active and not sleep
        drowsy = self._drowsy(t, perclos, perclos_covered_s, yawns_in_window)
        self._set("sleep", sleep, t, frame, out)
        self._set("drowsy", drowsy is not None, t, frame, out, drowsy)
        return _Fatigue(sleep, microsleep, drowsy, fatigue_level(sleep, microsleep, drowsy))

    def _observation(
        self,
        t: float,
        frame: int | None,
        valid: bool,
        eye_closed: bool,
        head_yaw_deg: float,
        head_pitch_deg: float,
        out: list[StateEvent],
    ) -> _Observation:
        """Unobserved (no face for long) and unresponsive (no face or eyes closed, and the head still)."""
        cfg = self.cfg
        if valid:
            self._no_face_since = None
        elif self._no_face_since is None:
            self._no_face_since = t
        no_face_s = 0.0 if self._no_face_since is None else t - self._no_face_since
        unobserved = no_face_s >= cfg.unobserved_s - 1e-9
        self._set("unobserved", unobserved, t, frame, out)
        moving = False
        if valid and math.isfinite(head_yaw_deg) and math.isfinite(head_pitch_deg):
            prev = self._prev_pose
            if prev is not None and 0.0 < t - prev[0] <= self.max_gap_s:
                speed = max(abs(head_yaw_deg - prev[1]), abs(head_pitch_deg - prev[2])) / (t - prev[0])
                moving = speed > cfg.head_motion_deg_s
            self._prev_pose = (t, head_yaw_deg, head_pitch_deg)
        if (not valid or eye_closed) and not moving:
            if self._unresp_since is None:
                self._unresp_since = t
        else:
            self._unresp_since = None
        unresp_s = 0.0 if self._unresp_since is None else t - self._unresp_since
        unresponsive = unresp_s >= cfg.unresponsive_s - 1e-9
        self._set("unresponsive", unresponsive, t, frame, out)
        return _Observation(no_face_s, unobserved, unresp_s, unresponsive)

    def _warning(
        self,
        t: float,
        frame: int | None,
        step_s: float,
        eyes_open: bool,
        att: _Attention,
        fat: _Fatigue,
        obs: _Observation,
        out: list[StateEvent],
    ) -> None:
        """Awareness over the interval since the previous frame (that frame's drive held over it, as a glance
        lasts t - onset), then the warning level and its event."""
        if att.discarded:
            self.awareness, self._drive = max(self.awareness, self._aw_at_glance_onset), "hold"
        self.awareness = awareness_step(self.awareness, self._drive, step_s, self.cfg)
        if self._glances.onset_s == t:
            self._aw_at_glance_onset = self.awareness
        drive = awareness_drive(fat.sleep or fat.microsleep, eyes_open, att.away)
        if self._drive == "fatigued":
            self._drain_reason = "eyes_closed"
        elif self._drive == "distracted":
            self._drain_reason = "eyes_off_road"
        self._drive = drive
        floor, floor_reason = warning_floor(obs.unresponsive, fat.fatigue)
        held_s = t - self._level_since
        level, self._aw_level = warning_level(self.awareness, floor, self._level, self._aw_level, held_s, self.cfg)
        if level != self._level:
            w = self._open.pop("warning", None)
            if w is not None:
                out.append(w.event("warning", t))
            if level > 0:
                why = floor_reason if floor >= self._aw_level and floor_reason is not None else self._drain_reason
                self._open["warning"] = _Open(t, frame, why, WARNING_LEVELS[level])
            self._level, self._level_since = level, t
        elif "warning" in self._open:
            self._open["warning"].last_frame = frame

    # ---------------------------------------------------------------- public API
    def update(
        self,
        t: float,
        frame: int | None,
        *,
        valid: bool,
        eye_closed: bool,
        eye_closed_s: float,
        long_closure_active: bool,
        perclos: float,
        perclos_covered_s: float,
        yawns_in_window: int,
        gaze: Gaze,
        head_yaw_deg: float,
        head_pitch_deg: float,
        new_events: list[DriverEvent],
        neutral: NeutralPose,
    ) -> tuple[DriverStatus, list[StateEvent]]:
        """Advance by one frame (``neutral``: the temporal stage's neutral pose after it); a timestamp not after the
        previous one returns the last status unchanged. One helper per state, in this order: attention, fatigue,
        observation (unobserved, unresponsive), then awareness and the warning level from them."""
        out: list[StateEvent] = []
        if self.last is not None and self._last_t is not None and t <= self._last_t:
            return self.last, out
        dt = 0.0 if self._last_t is None else t - self._last_t
        if dt > 0.0:
            self._last_dt = dt
        step_s = min(dt, self.max_gap_s)
        self._last_t, self._last_frame = t, frame
        self._closures(new_events, out)
        eyes_open = valid and not eye_closed
        att = self._attention(t, frame, gaze, eyes_open, valid, neutral, out)
        fat = self._fatigue(
            t,
            frame,
            valid,
            eye_closed,
            eye_closed_s,
            long_closure_active,
            perclos,
            perclos_covered_s,
            yawns_in_window,
            out,
        )
        obs = self._observation(t, frame, valid, eye_closed, head_yaw_deg, head_pitch_deg, out)
        self._warning(t, frame, step_s, eyes_open, att, fat, obs, out)
        zone, away, away_s, window_s, distracted, reason, _ = att
        _, _, drowsy, fatigue = fat
        no_face_s, unobserved, unresp_s, unresponsive = obs
        w = self._open.get("warning")
        yaw_n, pitch_n = head_from_neutral_deg(head_yaw_deg, head_pitch_deg, neutral) if valid else (math.nan,) * 2
        status = DriverStatus(
            timestamp_s=t,
            gaze_yaw_deg=gaze.yaw_deg if math.isfinite(gaze.yaw_deg) else None,
            gaze_pitch_deg=gaze.pitch_deg if math.isfinite(gaze.pitch_deg) else None,
            gaze_source=gaze.source,
            road_yaw_deg=float(zone.yaw_deg),
            road_pitch_deg=float(zone.pitch_deg),
            road_zone_learnt=zone.learnt,
            eyes_off_road=away,
            eyes_off_road_s=float(away_s),
            glance_away_window_s=float(window_s),  # float even when no glance summed yet
            distracted=distracted,
            distraction_reason=reason if distracted else None,
            fatigue_level=fatigue,
            drowsy_reason=drowsy,
            no_face_s=float(no_face_s),
            unobserved=unobserved,
            unresponsive_s=float(unresp_s),
            unresponsive=unresponsive,
            awareness=float(self.awareness),
            warning_level=WARNING_LEVELS[self._level],
            warning_reason=None if w is None else w.reason,
            yaw_from_neutral_deg=yaw_n if math.isfinite(yaw_n) else None,
            pitch_from_neutral_deg=pitch_n if math.isfinite(pitch_n) else None,
            neutral_calibrated=neutral.calibrated,
        )
        self.last = status
        return status, out

    def observe(
        self, state: TemporalState, gaze: Gaze, frame: int | None = None
    ) -> tuple[DriverStatus, list[StateEvent]]:
        """:meth:`update` from the temporal monitor's state of this frame and the frame's gaze."""
        return self.update(
            state.timestamp_s,
            frame,
            valid=state.features_valid,
            eye_closed=state.eye_closed,
            eye_closed_s=state.eye_closed_s,
            long_closure_active=state.long_closure_active,
            perclos=state.perclos,
            perclos_covered_s=state.perclos_covered_s,
            yawns_in_window=state.yawns_in_window,
            gaze=gaze,
            head_yaw_deg=gaze.yaw_deg - gaze.eye_yaw_deg,
            head_pitch_deg=gaze.pitch_deg - gaze.eye_pitch_deg,
            new_events=state.new_events,
            neutral=state.neutral,
        )

    def finish(self, events: list[DriverEvent] | None = None) -> list[StateEvent]:
        """Close every open state event at the last frame plus one frame period (``events``: the temporal
        stage's events completed by its own ``finish``, for the microsleeps among them)."""
        out: list[StateEvent] = []
        self._closures(list(events or []), out)
        if self._last_t is None:
            return out
        t_end = self._last_t + self._last_dt
        self._glance_ended(self._glances.step(t_end, None, False, True), out)
        for kind, ev in list(self._open.items()):
            out.append(ev.event(kind, t_end))
        self._open.clear()
        return out
