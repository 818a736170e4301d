"""Attention: the driver's road zone (learnt while calibrating), eyes off road, glances away and time-sharing.

- Road zone: until learnt, centred on ``default_road_{yaw,pitch}_deg`` and ``default_margin_deg`` wider on each
  side; the median gaze of the first ``road_calibration_s`` of valid, eyes-open samples then becomes the centre
  (openpilot's pose offsets are the same idea: the driver's own "straight ahead").
- Eyes off road: |gaze - centre| beyond ``road_yaw_deg`` / ``road_pitch_deg`` (:func:`off_road`).
- Glance away: a stretch of off-road samples, from the first off-road sample (onset) to the first on-road sample
  (offset); samples with the eyes closed hold the glance as it is (a blink does not split it), a frame without a
  face ends it there. Stretches shorter than ``glance_min_s`` are saccades: no ``glance_away`` event and not
  counted in the time-sharing sum.
- Time-sharing: the glance-away time inside the last ``vats_window_s`` (:func:`time_in_window_s`).
- A glance in progress when the zone is learnt that is on the road by the learnt zone was the defaults' error
  (e.g. a camera below the face, 000003M_UNN): it is dropped (no event, not counted, its awareness drain undone).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dms.gaze import Gaze
from dms.state.states_config import DriverStatesConfig


@dataclass(frozen=True)
class RoadZone:
    """The road direction (degrees) and whether it was learnt from the driver (else the defaults)."""

    yaw_deg: float
    pitch_deg: float
    learnt: bool


def default_zone(cfg: DriverStatesConfig) -> RoadZone:
    return RoadZone(cfg.default_road_yaw_deg, cfg.default_road_pitch_deg, False)


def off_road(gaze: Gaze, zone: RoadZone, cfg: DriverStatesConfig) -> bool | None:
    """Eyes off the road zone; None when the gaze is unknown."""
    if not (math.isfinite(gaze.yaw_deg) and math.isfinite(gaze.pitch_deg)):
        return None
    margin = 0.0 if zone.learnt else cfg.default_margin_deg
    return bool(
        abs(gaze.yaw_deg - zone.yaw_deg) > cfg.road_yaw_deg + margin
        or abs(gaze.pitch_deg - zone.pitch_deg) > cfg.road_pitch_deg + margin
    )


def time_in_window_s(intervals: deque[tuple[float, float]], t0: float, t1: float) -> float:
    """Total overlap of ``intervals`` (start, end) with [t0, t1], s."""
    return sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in intervals)


class RoadZoneLearner:
    """Median gaze of the first ``road_calibration_s`` of valid, eyes-open samples."""

    def __init__(self, cfg: DriverStatesConfig, max_gap_s: float) -> None:
        self.cfg = cfg
        self.max_gap_s = max_gap_s
        self.zone = default_zone(cfg)
        self._yaw: list[float] = []
        self._pitch: list[float] = []
        self._last_t: float | None = None
        self.learnt_s = 0.0

    def add(self, t: float, gaze: Gaze, eyes_open: bool) -> RoadZone:
        if self.zone.learnt or not eyes_open or not math.isfinite(gaze.yaw_deg) or not math.isfinite(gaze.pitch_deg):
            return self.zone
        if self._last_t is not None and t - self._last_t <= self.max_gap_s:
            self.learnt_s += t - self._last_t
        self._last_t = t
        self._yaw.append(gaze.yaw_deg)
        self._pitch.append(gaze.pitch_deg)
        if self.learnt_s >= self.cfg.road_calibration_s - 1e-9:
            self.zone = RoadZone(float(np.median(self._yaw)), float(np.median(self._pitch)), True)
            self._yaw, self._pitch = [], []
        return self.zone


@dataclass(frozen=True)
class Glance:
    """A completed glance away (onset = first off-road sample, offset = first sample back or without a face)."""

    onset_s: float
    offset_s: float
    onset_frame: int | None
    last_frame: int | None


class GlanceTracker:
    """Glances away and the glance-away time within ``vats_window_s``."""

    def __init__(self, cfg: DriverStatesConfig) -> None:
        self.cfg = cfg
        self.onset_s: float | None = None  # the glance in progress
        self.onset_frame: int | None = None
        self.last_frame: int | None = None
        self._done: deque[tuple[float, float]] = deque()  # counted glances (>= glance_min_s) inside the window

    def step(self, t: float, frame: int | None, away: bool | None, face: bool) -> Glance | None:
        """One sample: ``away`` None = gaze unknown with a face (eyes closed: holds); returns a completed glance
        of at least ``glance_min_s``."""
        done: Glance | None = None
        if self.onset_s is not None and (not face or away is False):
            if t - self.onset_s >= self.cfg.glance_min_s - 1e-9:
                done = Glance(self.onset_s, t, self.onset_frame, self.last_frame)
                self._done.append((self.onset_s, t))
            self.onset_s = None
        if face and away is True:
            if self.onset_s is None:
                self.onset_s, self.onset_frame = t, frame
            self.last_frame = frame
        while self._done and self._done[0][1] < t - self.cfg.vats_window_s:
            self._done.popleft()
        return done

    def discard(self) -> None:
        """Forget the glance in progress (no event, not counted)."""
        self.onset_s = None

    def away_s(self, t: float) -> float:
        """Duration of the glance in progress at ``t``, s (0 when none)."""
        return 0.0 if self.onset_s is None else t - self.onset_s

    def window_s(self, t: float) -> float:
        """Counted glance-away time within [t - vats_window_s, t], the glance in progress included once it is
        at least ``glance_min_s`` long, s."""
        total = time_in_window_s(self._done, t - self.cfg.vats_window_s, t)
        cur = self.away_s(t)
        if cur >= self.cfg.glance_min_s - 1e-9:
            total += min(cur, self.cfg.vats_window_s)
        return total
