"""Attention: the driver's road zone (learnt while calibrating), eyes off road, glances away and time-sharing.

- Neutral pose (:class:`NeutralPose`): the driver's road-facing head pose and gaze, one model for both. From the
  first valid, eyes-open sample on it is the running median of those samples (``calibrated`` False); after
  ``road_calibration_s`` of them it is calibrated, and from then on it follows the median of the on-road samples
  of the last ``neutral_update_s`` (refreshed every second), so a driver who settles into the seat moves it and a
  glance away does not. A dashboard or A-pillar camera does not see the driver straight on: looking at the road is
  the neutral pose, not yaw 0 (openpilot's pose offsets are the same idea). One :class:`NeutralPoseLearner` per
  driver, in the temporal stage, keeps it; every head and gaze decision reads that one: the look-away detector
  (:mod:`dms.state.head`, its head part), the road zone (its gaze part) and the ``*_from_neutral_deg`` columns.
- Road zone: until the neutral pose is calibrated, centred on ``default_road_{yaw,pitch}_deg`` and
  ``default_margin_deg`` wider on each side; then centred on the neutral gaze.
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
from collections.abc import Mapping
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


@dataclass(frozen=True)
class NeutralPose:
    """The driver's neutral (road-facing) head pose and gaze, degrees in the head-pose conventions; NaN before
    the first sample. Serialisable (:meth:`to_dict` / :meth:`from_dict`) so a restarted vision process of the same
    run can start from it instead of recalibrating."""

    head_yaw_deg: float
    head_pitch_deg: float
    gaze_yaw_deg: float
    gaze_pitch_deg: float
    calibrated: bool

    def to_dict(self) -> dict[str, float | bool | None]:
        """JSON-safe (NaN as null)."""
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "head_yaw_deg": num(self.head_yaw_deg),
            "head_pitch_deg": num(self.head_pitch_deg),
            "gaze_yaw_deg": num(self.gaze_yaw_deg),
            "gaze_pitch_deg": num(self.gaze_pitch_deg),
            "calibrated": self.calibrated,
        }

    @classmethod
    def from_dict(cls, obj: Mapping[str, object]) -> NeutralPose:
        """The inverse of :meth:`to_dict`; ValueError (one line) on a missing or wrong field."""
        keys = ("head_yaw_deg", "head_pitch_deg", "gaze_yaw_deg", "gaze_pitch_deg", "calibrated")
        if set(obj) != set(keys):
            raise ValueError(f"neutral pose: expected the fields {', '.join(keys)}")

        def angle(key: str) -> float:
            v = obj[key]
            if v is None:
                return math.nan
            if isinstance(v, bool) or not isinstance(v, int | float) or not -180.0 <= float(v) <= 180.0:
                raise ValueError(f"neutral pose: {key} must be an angle in [-180, 180] deg or null, got {v!r}"[:100])
            return float(v)

        cal = obj["calibrated"]
        if not isinstance(cal, bool):
            raise ValueError("neutral pose: calibrated must be true or false")
        out = cls(angle("head_yaw_deg"), angle("head_pitch_deg"), angle("gaze_yaw_deg"), angle("gaze_pitch_deg"), cal)
        if cal and not all(math.isfinite(v) for v in (out.head_yaw_deg, out.head_pitch_deg, out.gaze_yaw_deg)):
            raise ValueError("neutral pose: a calibrated pose needs every angle")
        return out


UNKNOWN_NEUTRAL = NeutralPose(math.nan, math.nan, math.nan, math.nan, False)
REFRESH_S = 1.0  # the calibrated neutral pose is recomputed at most this often


def road_zone(neutral: NeutralPose, cfg: DriverStatesConfig) -> RoadZone:
    """The road zone of a neutral pose: centred on its gaze once it is calibrated, else the defaults."""
    if neutral.calibrated:
        return RoadZone(neutral.gaze_yaw_deg, neutral.gaze_pitch_deg, True)
    return default_zone(cfg)


def head_sample(gaze: Gaze) -> tuple[float, float, float, float] | None:
    """(gaze yaw, gaze pitch, head yaw, head pitch) of one gaze (the head pose is the gaze less its eye-in-head
    part); None when any of them is not finite (no face, a degenerate head pose)."""
    sample = (gaze.yaw_deg, gaze.pitch_deg, gaze.yaw_deg - gaze.eye_yaw_deg, gaze.pitch_deg - gaze.eye_pitch_deg)
    return sample if all(math.isfinite(v) for v in sample) else None


class NeutralPoseLearner:
    """Learns and keeps the driver's :class:`NeutralPose` (head pose and gaze; see the module docstring). One per
    driver, owned by the temporal stage (:class:`dms.state.temporal.DriverMonitor`); the look-away detector, the
    road zone and the ``*_from_neutral_deg`` columns all read :attr:`neutral`."""

    def __init__(self, cfg: DriverStatesConfig, max_gap_s: float) -> None:
        self.cfg = cfg
        self.max_gap_s = max_gap_s
        self.neutral = UNKNOWN_NEUTRAL
        self._samples: list[tuple[float, float, float, float]] = []  # calibration: (gaze yaw, pitch, head yaw, pitch)
        self._recent: deque[tuple[float, float, float, float, float]] = deque()  # calibrated: (t, ...) on road
        self._last_t: float | None = None
        self._refreshed_t = -math.inf
        self.learnt_s = 0.0

    @property
    def zone(self) -> RoadZone:
        """The road zone of the current neutral pose (:func:`road_zone`)."""
        return road_zone(self.neutral, self.cfg)

    def restore(self, neutral: NeutralPose) -> None:
        """Start from the neutral pose of an earlier process of the same run (:meth:`NeutralPose.from_dict`); only
        a calibrated one is kept (an uncalibrated running estimate is learnt again from the first frames)."""
        if neutral.calibrated:
            self.neutral = neutral
            self._samples = []

    def add(self, t: float, gaze: Gaze, eyes_open: bool) -> NeutralPose:
        """One sample; samples with the eyes closed or a non-finite angle are ignored. Returns the neutral pose."""
        sample = head_sample(gaze)
        if not eyes_open or sample is None or not math.isfinite(t):
            return self.neutral
        if self.neutral.calibrated:
            self._follow(t, sample)
            return self.neutral
        if self._last_t is not None and 0.0 < t - self._last_t <= self.max_gap_s:
            self.learnt_s += t - self._last_t
        self._last_t = t
        self._samples.append(sample)
        med = np.median(np.asarray(self._samples), axis=0)
        done = self.learnt_s >= self.cfg.road_calibration_s - 1e-9
        self.neutral = NeutralPose(float(med[2]), float(med[3]), float(med[0]), float(med[1]), done)
        if done:
            self._samples = []
            self._refreshed_t = t
        return self.neutral

    def _follow(self, t: float, sample: tuple[float, float, float, float]) -> None:
        """After calibration: keep the on-road samples of the last ``neutral_update_s``; refresh every second."""
        window = self.cfg.neutral_update_s
        if window <= 0.0:
            return
        n = self.neutral
        if abs(sample[0] - n.gaze_yaw_deg) <= self.cfg.road_yaw_deg and abs(sample[1] - n.gaze_pitch_deg) <= (
            self.cfg.road_pitch_deg
        ):
            self._recent.append((t, *sample))
        while self._recent and self._recent[0][0] < t - window:
            self._recent.popleft()
        if t - self._refreshed_t < REFRESH_S or len(self._recent) < 2:
            return
        self._refreshed_t = t
        if self._recent[-1][0] - self._recent[0][0] < self.cfg.road_calibration_s - 1e-9:
            return
        med = np.median(np.asarray(self._recent)[:, 1:], axis=0)
        self.neutral = NeutralPose(float(med[2]), float(med[3]), float(med[0]), float(med[1]), True)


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
