"""Temporal driver state from per-frame features: calibration, eye closure, blinks, PERCLOS, long
closures, yawns, talking and looking away. Everything runs on timestamps (s), never on frame counts, so it
works at any frame rate and with dropped frames.

Calibration (per driver, robust, adaptive, reported while it runs): the open-eye EFV level is the
``open_level_quantile`` (default 0.8) quantile of the EFV over the first ``calibration_s`` seconds of
valid frames, so blinks and even long closures in that period (up to ~80 % of it) do not pull it down.
The mouth, entropy and head-pose baselines are medians of the same frames. While it runs,
``open_eye_level`` and ``eye_closure`` come from the provisional quantile and ``calibration_progress``
grows from 0 to 1; the events of the calibration period are emitted when it completes (the buffered
frames are replayed with the final level), so a blink in the first second is not lost. After calibration
the level follows slow drift (camera, lighting, glasses) with time constant ``adapt_tau_s``, from frames
whose EFV is within ``adapt_band`` of the level only, so closures never drag it down.

Eye state: the eye is "closed" once EFV <= ``close_ratio`` x level (0.80) and "open" again when EFV >
``reopen_ratio`` x level (0.88, hysteresis). These ratios were chosen on three landmark models (FaceMesh
with iris-refined eye contours, MediaPipe 0.10.21's mesh with and without refinement): all give event F1
0.96-1.0 on the ZJU clips for close ratios 0.78-0.85. A closed episode shorter than ``min_blink_s`` is
noise, one shorter than ``long_closure_s`` a blink, a longer one a long closure.

Eye closure fraction: ``closure = clip((1 - EFV / level) / (1 - closed), 0, 1)`` (0 = as open as
calibrated, 1 = fully closed), where ``closed`` (EFV / level of a shut eye) starts at
``closed_eye_ratio`` and then follows the median deepest point of the driver's last
``closed_level_events`` closures: how far the landmarks close differs between landmark models (0.35-0.5
with iris contours, ~0.75 with a plain mesh), and PERCLOS P80 needs a true "80 % closed".
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from dms.errors import DmsError
from dms.features import FrameFeatures

EventKind = Literal["blink", "long_closure", "yawn", "look_away"]


@dataclass(frozen=True)
class TemporalConfig:
    """Thresholds and windows of the temporal stage (times in s, angles in degrees, ratios dimensionless)."""

    calibration_s: float = 2.0  # valid-frame time used to calibrate the driver, s
    calibration_min_s: float = 0.5  # finish() calibrates with at least this much, s
    open_level_quantile: float = 0.8  # quantile of calibration EFV taken as the open-eye level
    adapt_tau_s: float = 60.0  # time constant of the open-level drift tracking after calibration, s
    adapt_band: float = 0.25  # only EFV within +-25 % of the level adapts it
    close_ratio: float = 0.80  # EFV <= close_ratio x open level: eye closed
    reopen_ratio: float = 0.88  # EFV > reopen_ratio x open level: eye open again (hysteresis)
    # EFV of a fully closed eye / open level before any closure is seen (FaceMesh + iris contours: 0.35-0.5)
    closed_eye_ratio: float = 0.45
    # the closed level then follows the median deepest point of the last N closures (0 = keep it fixed)
    closed_level_events: int = 5
    min_blink_s: float = 0.05  # shorter closures are noise, s
    long_closure_s: float = 0.5  # closures at least this long are long closures, s
    perclos_closure: float = 0.8  # P80: closure >= 0.8 counts as closed for PERCLOS
    perclos_window_s: float = 60.0  # PERCLOS window, s
    blink_rate_window_s: float = 60.0  # blink-rate window, s
    max_gap_s: float = 0.5  # longer gaps between valid frames end open episodes and are not counted, s
    yawn_mfv: float = 0.5  # MFV at or above this: mouth wide open (inner-lip height / width)
    yawn_min_s: float = 1.0  # a wide opening held this long is a yawn, s
    yawn_dropout_s: float = 0.2  # dips below yawn_mfv shorter than this do not end the opening, s
    yawn_window_s: float = 300.0  # yawns counted over this window, s
    talk_mfv_swing: float = 0.1  # an MFV reversal of at least this amplitude is a mouth movement
    talk_window_s: float = 1.0  # window for the talking detector, s
    talk_min_swings: int = 2  # reversals within talk_window_s that mean talking (and not a yawn)
    look_away_yaw_deg: float = 30.0  # |yaw - baseline| above this: looking away, degrees
    look_away_pitch_deg: float = 20.0  # |pitch - baseline| above this: looking away, degrees
    look_away_min_s: float = 0.5  # shorter glances make no look_away event, s

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
                raise DmsError(f"temporal config: {f.name} must be a finite number, got {v!r}")
            if float(v) < 0.0:
                raise DmsError(f"temporal config: {f.name} must be >= 0, got {v!r}")
        if self.calibration_s <= 0.0 or self.perclos_window_s <= 0.0 or self.blink_rate_window_s <= 0.0:
            raise DmsError("temporal config: calibration_s and the windows must be > 0")
        if not 0.0 < self.open_level_quantile <= 1.0:
            raise DmsError(
                f"temporal config: open_level_quantile must be in (0, 1], got {self.open_level_quantile}"
            )
        if not 0.0 <= self.closed_eye_ratio < self.close_ratio <= self.reopen_ratio < 1.0:
            raise DmsError("temporal config: need 0 <= closed_eye_ratio < close_ratio <= reopen_ratio < 1")
        if int(self.closed_level_events) != self.closed_level_events:
            raise DmsError("temporal config: closed_level_events must be a whole number")
        if self.max_gap_s <= 0.0:
            raise DmsError("temporal config: max_gap_s must be > 0")

    @staticmethod
    def from_mapping(values: Mapping[str, Any]) -> TemporalConfig:
        """Config from a TOML table (unknown keys are an error)."""
        known = {f.name for f in fields(TemporalConfig)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise DmsError(f"temporal config: unknown key(s) {', '.join(unknown)}")
        return replace(TemporalConfig(), **dict(values))


@dataclass(frozen=True)
class DriverEvent:
    """A completed event; ``offset_s`` is the time of the first frame after it (duration = offset - onset)."""

    kind: EventKind
    onset_s: float
    offset_s: float
    duration_s: float
    onset_frame: int | None = None  # frame index of the first frame in the event
    offset_frame: int | None = None  # frame index of the last frame in the event
    # max eye closure 0..1 (eyes), max MFV (yawn), max angle deviation (look_away, degrees)
    peak: float | None = None


@dataclass(frozen=True)
class TemporalState:
    """Driver state after one update."""

    timestamp_s: float
    face_present: bool
    features_valid: bool
    calibrated: bool
    calibration_progress: float  # 0..1
    open_eye_level: float  # (provisional while calibrating) open-eye EFV; NaN before any valid frame
    eye_closure: float  # 0 open .. 1 closed; NaN when unknown
    eye_closed: bool
    # time the eye has been mostly closed (closure >= 0.5) in the closure in progress, s (0 when open)
    eye_closed_s: float
    blink_active: bool  # a closure in progress, mostly closed for less than long_closure_s so far
    blink_rate_per_min: float
    perclos: float  # 0..1, P80 over perclos_window_s
    perclos_covered_s: float  # valid time inside the PERCLOS window, s
    long_closure_active: bool
    long_closures_in_window: int  # long closures whose onset is inside perclos_window_s
    mouth_open: bool  # MFV >= yawn_mfv
    mouth_open_s: float  # duration of the wide opening in progress, s
    talking: bool
    yawn_active: bool
    yawns_in_window: int  # yawns (completed or active) within yawn_window_s
    looking_away: bool
    looking_away_s: float  # duration of the look-away episode in progress, s
    yaw_dev_deg: float  # yaw minus the calibrated baseline, degrees (NaN when unknown)
    pitch_dev_deg: float
    mfv_baseline: float
    h_f_baseline: float
    new_events: list[DriverEvent] = field(default_factory=list)


@dataclass
class _Episode:
    onset_s: float
    onset_frame: int | None
    last_s: float  # time of the last sample inside the episode
    last_frame: int | None
    peak: float
    extra: dict[str, float] = field(default_factory=dict)
    samples: list[tuple[float, float]] = field(default_factory=list)  # (t, EFV / open level), eyes only


class ReversalCounter:
    """Counts direction reversals of at least ``swing`` (hysteresis) in a stream, O(1) per value."""

    def __init__(self, swing: float) -> None:
        self.swing = swing
        self.count = 0
        self._direction = 0
        self._hi = self._lo = math.nan

    def add(self, v: float) -> int:
        if math.isnan(self._hi):
            self._hi = self._lo = v
            return self.count
        if self._direction >= 0:
            self._hi = max(self._hi, v)
            if v <= self._hi - self.swing:
                self.count += self._direction > 0
                self._direction, self._lo = -1, v
                return self.count
        if self._direction <= 0:
            self._lo = min(self._lo, v)
            if v >= self._lo + self.swing:
                self.count += self._direction < 0
                self._direction, self._hi = 1, v
        return self.count


def count_reversals(values: list[float], swing: float) -> int:
    """Direction reversals of at least ``swing`` (hysteresis) in a sequence: up-down-up is 2."""
    counter = ReversalCounter(swing)
    for v in values:
        counter.add(v)
    return counter.count


class _Calibration:
    """Robust baseline from the first calibration_s seconds of valid frames."""

    def __init__(self, cfg: TemporalConfig) -> None:
        self.cfg = cfg
        self.efv: list[float] = []
        self.mfv: list[float] = []
        self.h_f: list[float] = []
        self.yaw: list[float] = []
        self.pitch: list[float] = []
        self.valid_s = 0.0

    def add(self, f: FrameFeatures, dt: float | None) -> None:
        self.efv.append(f.efv)
        self.mfv.append(f.mfv)
        self.h_f.append(f.h_f)
        self.yaw.append(f.yaw_deg)
        self.pitch.append(f.pitch_deg)
        if dt is not None:
            self.valid_s += dt

    @property
    def progress(self) -> float:
        return min(1.0, self.valid_s / self.cfg.calibration_s)

    def open_level(self) -> float:
        if not self.efv:
            return math.nan
        return float(np.quantile(np.asarray(self.efv), self.cfg.open_level_quantile))


class DriverMonitor:
    """Per-driver temporal stage: feed ``update`` with every frame (features None when there is no face)."""

    def __init__(self, config: TemporalConfig | None = None) -> None:
        self.cfg = config or TemporalConfig()
        self._calib = _Calibration(self.cfg)
        self._buffer: list[tuple[float, FrameFeatures | None, int | None]] = []
        self._calibrated = False
        self.open_level = math.nan
        self.mfv0 = math.nan
        self.h_f0 = math.nan
        self.yaw0 = math.nan
        self.pitch0 = math.nan
        self._last_t: float | None = None
        self._last_valid_t: float | None = None
        self._last_dt = 0.0
        self._count = 0
        self._reset_detectors()

    # ----------------------------------------------------------------- detectors
    def _reset_detectors(self) -> None:
        self._eye: _Episode | None = None
        self._mouth: _Episode | None = None
        self._mouth_below_since: float | None = None
        self._away: _Episode | None = None
        self._prev_valid_t: float | None = None
        self._first_valid_t: float | None = None
        self._perclos: deque[tuple[float, float, bool]] = deque()  # (t0, t1, closed80)
        self._perclos_covered = 0.0  # running sums over self._perclos, s
        self._perclos_shut = 0.0
        self._blinks: deque[float] = deque()  # onset times of blinks
        self._long: deque[float] = deque()  # onset times of long closures
        self._yawns: deque[float] = deque()  # onset times of yawns
        self._mfv_hist: deque[tuple[float, float]] = deque()
        self._mouth_rev = ReversalCounter(self.cfg.talk_mfv_swing)
        self._closure = math.nan
        self.closed_ratio = self.cfg.closed_eye_ratio  # EFV / open level of a fully closed eye (adapted)
        self._minima: deque[float] = deque()  # deepest EFV / open level of the last closures
        self._yaw_dev = math.nan
        self._pitch_dev = math.nan

    def _mostly_closed_ratio(self) -> float:
        """EFV / open level at closure 0.5 (halfway between open and the driver's closed level)."""
        return 1.0 - 0.5 * (1.0 - self.closed_ratio)

    def _closure_of(self, ratio: float) -> float:
        """Closure 0..1 from EFV / open level, against the (adapted) closed-eye level."""
        if not math.isfinite(ratio):
            return math.nan
        c = (1.0 - ratio) / (1.0 - self.closed_ratio)
        return min(1.0, max(0.0, c))

    @staticmethod
    def _ratio(efv: float, level: float) -> float:
        if not (math.isfinite(efv) and math.isfinite(level)) or level <= 0.0:
            return math.nan
        return efv / level

    def _end_eye(self, offset_s: float, out: list[DriverEvent]) -> None:
        ep = self._eye
        self._eye = None
        if ep is None:
            return
        dur = offset_s - ep.onset_s
        if dur < self.cfg.min_blink_s - 1e-9:
            return
        n = int(self.cfg.closed_level_events)
        if n > 0:
            self._minima.append(ep.extra["min_ratio"])
            while len(self._minima) > n:
                self._minima.popleft()
            med = float(np.median(np.asarray(self._minima)))
            self.closed_ratio = min(self.cfg.close_ratio - 0.05, max(0.2, med))
        # long closure = the eye MOSTLY closed (closure >= 0.5) for long_closure_s, judged with the closed
        # level updated by this very closure, so a slow or double reopening does not make a blink "long"
        mid = self._mostly_closed_ratio()
        times = [t for t, _ in ep.samples] + [offset_s]
        shut_s = sum(times[k + 1] - times[k] for k, (_, r) in enumerate(ep.samples) if r <= mid)
        # (1e-9 s: sums of frame intervals must not miss the limit by round-off)
        kind: EventKind = "long_closure" if shut_s >= self.cfg.long_closure_s - 1e-9 else "blink"
        (self._long if kind == "long_closure" else self._blinks).append(ep.onset_s)
        out.append(DriverEvent(kind, ep.onset_s, offset_s, dur, ep.onset_frame, ep.last_frame, ep.peak))

    def _end_mouth(self, offset_s: float, out: list[DriverEvent]) -> None:
        ep = self._mouth
        self._mouth = None
        self._mouth_below_since = None
        if ep is None:
            return
        dur = offset_s - ep.onset_s
        counted = bool(ep.extra.get("counted"))
        if counted or (dur >= self.cfg.yawn_min_s and ep.extra.get("swings", 0.0) < self.cfg.talk_min_swings):
            if not counted:
                self._yawns.append(ep.onset_s)
            out.append(DriverEvent("yawn", ep.onset_s, offset_s, dur, ep.onset_frame, ep.last_frame, ep.peak))

    def _end_away(self, offset_s: float, out: list[DriverEvent]) -> None:
        ep = self._away
        self._away = None
        if ep is None:
            return
        dur = offset_s - ep.onset_s
        if dur >= self.cfg.look_away_min_s:
            out.append(
                DriverEvent("look_away", ep.onset_s, offset_s, dur, ep.onset_frame, ep.last_frame, ep.peak)
            )

    def _end_all(self, out: list[DriverEvent]) -> None:
        """End every open episode at the last valid sample (plus one frame period)."""
        if self._prev_valid_t is None:
            return
        t_end = self._prev_valid_t + self._last_dt
        if self._eye is not None:
            self._end_eye(t_end, out)
        self._end_mouth(t_end, out)
        self._end_away(t_end, out)

    def _swings(self, values: list[float]) -> int:
        return count_reversals(values, self.cfg.talk_mfv_swing)

    def _step(self, t: float, f: FrameFeatures | None, frame: int | None, out: list[DriverEvent]) -> None:
        """Advance the calibrated detectors by one sample."""
        cfg = self.cfg
        valid = f is not None and f.valid
        if not valid:
            self._closure = math.nan
            self._yaw_dev = self._pitch_dev = math.nan
            if self._prev_valid_t is not None and t - self._prev_valid_t > cfg.max_gap_s:
                self._end_all(out)
            return
        assert f is not None
        prev = self._prev_valid_t
        if prev is not None and t - prev > cfg.max_gap_s:
            self._end_all(out)
            prev = None
        dt = None if prev is None else t - prev
        if dt is not None:
            self._last_dt = dt
        if self._first_valid_t is None:
            self._first_valid_t = t
        self._prev_valid_t = t

        # --- eyes
        ratio = self._ratio(f.efv, self.open_level)
        closure = self._closure_of(ratio)
        self._closure = closure
        if self._eye is None:
            if ratio <= cfg.close_ratio:
                self._eye = _Episode(t, frame, t, frame, closure, {"min_ratio": ratio, "shut_s": 0.0})
                self._eye.samples.append((t, ratio))
        elif ratio > cfg.reopen_ratio:
            self._end_eye(t, out)
        else:
            ep = self._eye
            t_prev, r_prev = ep.samples[-1]
            if r_prev <= self._mostly_closed_ratio():
                ep.extra["shut_s"] += t - t_prev
            ep.samples.append((t, ratio))
            ep.last_s, ep.last_frame = t, frame
            ep.peak = max(ep.peak, closure)
            ep.extra["min_ratio"] = min(ep.extra["min_ratio"], ratio)
        if self._eye is None and dt is not None and abs(f.efv / self.open_level - 1.0) <= cfg.adapt_band:
            self.open_level += (f.efv - self.open_level) * min(1.0, dt / cfg.adapt_tau_s)

        # --- PERCLOS (time-weighted: the current sample covers (prev, t])
        if dt is not None:
            shut = closure >= cfg.perclos_closure
            self._perclos.append((t - dt, t, shut))
            self._perclos_covered += dt
            self._perclos_shut += dt if shut else 0.0
        horizon = t - cfg.perclos_window_s
        while self._perclos and self._perclos[0][1] <= horizon:
            t0, t1, was_shut = self._perclos.popleft()
            self._perclos_covered -= t1 - t0
            self._perclos_shut -= (t1 - t0) if was_shut else 0.0
        if not self._perclos:
            self._perclos_covered = self._perclos_shut = 0.0
        for q, w in ((self._blinks, cfg.blink_rate_window_s), (self._long, cfg.perclos_window_s)):
            while q and q[0] < t - w:
                q.popleft()
        while self._yawns and self._yawns[0] < t - cfg.yawn_window_s:
            self._yawns.popleft()

        # --- mouth: yawns and talking
        self._mfv_hist.append((t, f.mfv))
        while self._mfv_hist and self._mfv_hist[0][0] < t - cfg.talk_window_s:
            self._mfv_hist.popleft()
        wide = f.mfv >= cfg.yawn_mfv
        if self._mouth is None:
            if wide:
                self._mouth = _Episode(t, frame, t, frame, f.mfv, {"swings": 0.0})
                self._mouth_rev = ReversalCounter(cfg.talk_mfv_swing)
                self._mouth_rev.add(f.mfv)
        else:
            swings = self._mouth_rev.add(f.mfv)
            if wide:
                self._mouth_below_since = None
                self._mouth.last_s, self._mouth.last_frame = t, frame
                self._mouth.peak = max(self._mouth.peak, f.mfv)
            elif self._mouth_below_since is None:
                self._mouth_below_since = t
            if self._mouth_below_since is not None and t - self._mouth_below_since >= cfg.yawn_dropout_s:
                self._end_mouth(self._mouth_below_since, out)
            else:
                ep = self._mouth
                ep.extra["swings"] = float(swings)
                if (
                    not ep.extra.get("counted")
                    and ep.last_s - ep.onset_s >= cfg.yawn_min_s
                    and ep.extra["swings"] < cfg.talk_min_swings
                ):
                    ep.extra["counted"] = 1.0
                    self._yawns.append(ep.onset_s)

        # --- head pose
        self._yaw_dev = f.yaw_deg - self.yaw0
        self._pitch_dev = f.pitch_deg - self.pitch0
        dev = max(abs(self._yaw_dev) - cfg.look_away_yaw_deg, abs(self._pitch_dev) - cfg.look_away_pitch_deg)
        away = math.isfinite(dev) and dev > 0.0
        if self._away is None:
            if away:
                self._away = _Episode(t, frame, t, frame, max(abs(self._yaw_dev), abs(self._pitch_dev)))
        elif away:
            self._away.last_s, self._away.last_frame = t, frame
            self._away.peak = max(self._away.peak, abs(self._yaw_dev), abs(self._pitch_dev))
        else:
            self._end_away(t, out)

    # ----------------------------------------------------------------- calibration
    def _complete_calibration(self, out: list[DriverEvent]) -> None:
        c = self._calib
        self.open_level = c.open_level()
        self.mfv0 = float(np.nanmedian(c.mfv))
        self.h_f0 = float(np.nanmedian(c.h_f))
        self.yaw0 = float(np.nanmedian(c.yaw))
        self.pitch0 = float(np.nanmedian(c.pitch))
        self._calibrated = True
        self._reset_detectors()
        for t, f, frame in self._buffer:
            self._step(t, f, frame, out)
        self._buffer = []

    # ----------------------------------------------------------------- public API
    @property
    def calibrated(self) -> bool:
        return self._calibrated

    def update(
        self, timestamp_s: float, features: FrameFeatures | None, frame_index: int | None = None
    ) -> TemporalState:
        """Advance by one frame. A timestamp not after the previous one is ignored (the state is returned
        unchanged)."""
        t = float(timestamp_s)
        if not math.isfinite(t):
            raise DmsError(f"timestamp must be finite, got {timestamp_s!r}")
        if frame_index is None:
            frame_index = self._count
        self._count += 1
        out: list[DriverEvent] = []
        if self._last_t is not None and t <= self._last_t:
            return self._state(self._last_t, features, out)
        self._last_t = t
        valid = features is not None and features.valid
        if not self._calibrated:
            self._buffer.append((t, features, frame_index))
            if valid:
                assert features is not None
                dt = None
                if self._last_valid_t is not None and t - self._last_valid_t <= self.cfg.max_gap_s:
                    dt = t - self._last_valid_t
                self._calib.add(features, dt)
                self._last_valid_t = t
                if self._calib.progress >= 1.0:
                    self._complete_calibration(out)
        else:
            self._step(t, features, frame_index, out)
        return self._state(t, features, out)

    def finish(self, timestamp_s: float | None = None) -> list[DriverEvent]:
        """Close every open event (at the last valid frame plus one frame period); return the completed ones.

        A monitor still calibrating calibrates now when it has at least ``calibration_min_s`` of valid
        frames, so the events of a short clip are still reported (with less, they are dropped).
        """
        out: list[DriverEvent] = []
        if not self._calibrated:
            if self._calib.valid_s < self.cfg.calibration_min_s or not self._calib.efv:
                return out
            self._complete_calibration(out)
        self._end_all(out)
        return out

    def _state(self, t: float, f: FrameFeatures | None, out: list[DriverEvent]) -> TemporalState:
        cfg = self.cfg
        valid = f is not None and f.valid
        if self._calibrated:
            level = self.open_level
            closure = self._closure
            eye = self._eye
            closed = eye is not None
            closed_s = eye.extra["shut_s"] if eye is not None else 0.0
            covered = max(0.0, self._perclos_covered)
            shut = min(covered, max(0.0, self._perclos_shut))
            perclos = shut / covered if covered > 1e-9 else 0.0
            observed = 0.0 if self._first_valid_t is None else t - self._first_valid_t
            span_min = min(cfg.blink_rate_window_s, observed) / 60.0
            rate = len(self._blinks) / span_min if span_min >= 1.0 / 60.0 else 0.0
            mouth = self._mouth
            mouth_open = mouth is not None and self._mouth_below_since is None
            mouth_s = (mouth.last_s - mouth.onset_s) if mouth is not None else 0.0
            yawn_active = bool(mouth is not None and mouth.extra.get("counted"))
            swings = self._swings([v for _, v in self._mfv_hist]) if valid else 0
            away = self._away
        else:
            level = self._calib.open_level()
            ratio = self._ratio(f.efv, level) if valid and f is not None else math.nan
            closure = self._closure_of(ratio)
            closed = bool(math.isfinite(ratio) and ratio <= cfg.close_ratio)
            closed_s = 0.0
            covered = shut = perclos = rate = 0.0
            mouth_open = bool(valid and f is not None and f.mfv >= cfg.yawn_mfv)
            mouth_s = 0.0
            yawn_active = False
            swings = 0
            away = None
        return TemporalState(
            timestamp_s=t,
            face_present=f is not None,
            features_valid=valid,
            calibrated=self._calibrated,
            calibration_progress=1.0 if self._calibrated else self._calib.progress,
            open_eye_level=level,
            eye_closure=closure if valid else math.nan,
            eye_closed=closed and valid,
            eye_closed_s=closed_s if valid else 0.0,
            blink_active=closed and valid and closed_s < cfg.long_closure_s - 1e-9,
            blink_rate_per_min=rate,
            perclos=perclos,
            perclos_covered_s=covered,
            long_closure_active=closed and valid and closed_s >= cfg.long_closure_s - 1e-9,
            long_closures_in_window=len(self._long) if self._calibrated else 0,
            mouth_open=mouth_open,
            mouth_open_s=mouth_s,
            talking=swings >= cfg.talk_min_swings,
            yawn_active=yawn_active,
            yawns_in_window=len(self._yawns) if self._calibrated else 0,
            looking_away=away is not None,
            looking_away_s=(t - away.onset_s) if away is not None else 0.0,
            yaw_dev_deg=self._yaw_dev if self._calibrated else math.nan,
            pitch_dev_deg=self._pitch_dev if self._calibrated else math.nan,
            mfv_baseline=self.mfv0,
            h_f_baseline=self.h_f0,
            new_events=out,
        )
