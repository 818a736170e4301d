"""Temporal driver state from per-frame features: calibration, eye closure, blinks, PERCLOS, long
closures, yawns, talking and looking away. Everything runs on timestamps (s), never on frame counts, so it
works at any frame rate and with dropped frames.

:class:`DriverMonitor` is the coordinator: it feeds every frame to the calibration until the driver is
calibrated (:mod:`dms.state.calibration`: robust open-eye level and baselines, reported while it runs; the
calibration frames are then replayed so their events are not lost), then to the eye, mouth and head detectors
(:mod:`dms.state.eyes`, :mod:`dms.state.mouth`, :mod:`dms.state.head`), handles gaps between valid frames
(longer than ``max_gap_s`` they end every open episode and are not counted) and assembles the
:class:`TemporalState` of each frame. Thresholds and windows: :class:`dms.state.config.TemporalConfig`.

It also owns the driver's one neutral pose (:class:`dms.state.attention.NeutralPoseLearner`, from the first
valid, eyes-open frame on; its settings are the ``[states]`` table's ``road_calibration_s``, ``neutral_update_s``,
``road_yaw_deg`` and ``road_pitch_deg``): the look-away detector and ``yaw_dev_deg`` / ``pitch_dev_deg`` are
relative to its head part, and :attr:`TemporalState.neutral` hands it to the driver-states stage (road zone,
``*_from_neutral_deg``), so head pose and gaze are judged against one model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dms.errors import DmsError
from dms.features import FrameFeatures
from dms.gaze import Gaze
from dms.state.attention import UNKNOWN_NEUTRAL, NeutralPose, NeutralPoseLearner
from dms.state.calibration import Baselines, Calibration
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent, EventKind
from dms.state.eyes import EyeDetector, efv_ratio
from dms.state.head import HeadDetector, head_from_neutral_deg
from dms.state.mouth import MouthDetector, ReversalCounter, count_reversals
from dms.state.states_config import DriverStatesConfig

__all__ = [
    "DriverEvent",
    "DriverMonitor",
    "EventKind",
    "ReversalCounter",
    "TemporalConfig",
    "TemporalState",
    "count_reversals",
]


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
    # yaw minus the neutral head yaw (the running estimate until it is calibrated), deg; NaN when unknown
    yaw_dev_deg: float
    pitch_dev_deg: float
    mfv_baseline: float
    h_f_baseline: float
    new_events: list[DriverEvent] = field(default_factory=list)
    neutral: NeutralPose = UNKNOWN_NEUTRAL  # the driver's neutral head pose and gaze after this frame


class DriverMonitor:
    """Per-driver temporal stage: feed ``update`` with every frame (features None when there is no face).
    ``states``: the ``[states]`` table, whose neutral-pose settings the :class:`NeutralPoseLearner` uses."""

    def __init__(self, config: TemporalConfig | None = None, states: DriverStatesConfig | None = None) -> None:
        self.cfg = config or TemporalConfig()
        self._neutral = NeutralPoseLearner(states or DriverStatesConfig(), self.cfg.max_gap_s)
        self._calib = Calibration(self.cfg)
        self._baselines: Baselines | None = None
        self._last_t: float | None = None
        self._last_dt = 0.0  # the last interval between valid frames: how long the last sample lasts, s
        self._count = 0
        self._start_detectors(None)

    def _start_detectors(self, b: Baselines | None) -> None:
        nan = math.nan
        self._eyes = EyeDetector(self.cfg, b.open_level if b is not None else nan)
        self._mouth = MouthDetector(self.cfg)
        self._head = HeadDetector(self.cfg)
        self._prev_valid_t: float | None = None
        self._first_valid_t: float | None = None

    @property
    def calibrated(self) -> bool:
        return self._baselines is not None

    @property
    def baselines(self) -> Baselines | None:
        """The calibration baselines; None while calibrating."""
        return self._baselines

    @property
    def neutral(self) -> NeutralPose:
        """The driver's neutral head pose and gaze (serialisable: ``to_dict`` / ``NeutralPose.from_dict``)."""
        return self._neutral.neutral

    def restore_calibration(
        self, baselines: Baselines, open_level: float, closed_ratio: float, neutral: NeutralPose = UNKNOWN_NEUTRAL
    ) -> None:
        """Start calibrated from an earlier process's calibration of the same driver (:mod:`dms.state.snapshot`):
        the detectors start with ``baselines``, the drift-tracked ``open_level`` and the adapted
        ``closed_ratio``, and the look-away detector and road zone with ``neutral`` when it is calibrated (else
        the neutral pose is learnt again from the first frames); only before the first frame (DmsError
        otherwise)."""
        if self._last_t is not None:
            raise DmsError("a calibration can only be restored before the first frame")
        self._baselines = baselines
        self._calib = Calibration(self.cfg)
        self._start_detectors(baselines)
        self._eyes.open_level = float(open_level)
        self._eyes.closed_ratio = float(closed_ratio)
        self._neutral.restore(neutral)

    @property
    def open_level(self) -> float:
        """The calibrated (and drift-tracked) open-eye EFV level; NaN before calibration."""
        return self._eyes.open_level

    @property
    def closed_ratio(self) -> float:
        """EFV / open level of a fully closed eye (adapted to the driver's closures)."""
        return self._eyes.closed_ratio

    # ----------------------------------------------------------------- stepping
    def _end_all(self, out: list[DriverEvent]) -> None:
        """End every open episode at the last valid sample (plus one frame period)."""
        if self._prev_valid_t is None:
            return
        t_end = self._prev_valid_t + self._last_dt
        if self._eyes.episode is not None:
            self._eyes.end(t_end, out)
        self._mouth.end(t_end, out)
        self._head.end(t_end, out)

    def _eye_closed(self, f: FrameFeatures | None) -> bool:
        """The eye state the frame's TemporalState reports (provisional while calibrating); False without valid
        features."""
        if f is None or not f.valid:
            return False
        if self._baselines is not None:
            return self._eyes.episode is not None
        ratio = efv_ratio(f.efv, self._calib.open_level())
        return bool(math.isfinite(ratio) and ratio <= self.cfg.close_ratio)

    def _learn(self, t: float, f: FrameFeatures | None, gaze: Gaze | None) -> None:
        """Feed the neutral pose one sample: the frame's gaze (head pose only without one), eyes open only."""
        if f is None or not f.valid:
            return
        g = gaze if gaze is not None else Gaze(f.yaw_deg, f.pitch_deg, 0.0, 0.0, "head")
        self._neutral.add(t, g, not self._eye_closed(f))

    def _step(
        self,
        t: float,
        f: FrameFeatures | None,
        frame: int | None,
        out: list[DriverEvent],
        learn: bool = False,
        gaze: Gaze | None = None,
    ) -> None:
        """Advance the calibrated detectors by one sample; a live one (``learn``) also feeds the neutral pose,
        after the eye detector (its eye state) and before the head detector (which reads it). The calibration
        replay does not: those frames were fed as they came."""
        if f is None or not f.valid:
            self._eyes.invalidate()
            self._head.invalidate()
            if self._prev_valid_t is not None and t - self._prev_valid_t > self.cfg.max_gap_s:
                self._end_all(out)
            return
        prev = self._prev_valid_t
        if prev is not None and t - prev > self.cfg.max_gap_s:
            self._end_all(out)
            prev = None
        dt = None if prev is None else t - prev
        if dt is not None:
            self._last_dt = dt
        if self._first_valid_t is None:
            self._first_valid_t = t
        self._prev_valid_t = t
        self._eyes.step(t, f, frame, dt, out)
        if learn:
            self._learn(t, f, gaze)
        self._mouth.step(t, f, frame, out)
        self._head.step(t, f, frame, self._neutral.neutral, out)

    def _complete_calibration(self, out: list[DriverEvent]) -> None:
        self._baselines = self._calib.baselines()
        self._start_detectors(self._baselines)
        for t, f, frame in self._calib.frames:
            self._step(t, f, frame, out)
        self._calib.frames = []

    # ----------------------------------------------------------------- public API
    def update(
        self,
        timestamp_s: float,
        features: FrameFeatures | None,
        frame_index: int | None = None,
        gaze: Gaze | None = None,
    ) -> TemporalState:
        """Advance by one frame. ``gaze``: the frame's gaze (:func:`dms.gaze.frame_gaze`) for the neutral pose;
        None = the head pose alone. A timestamp not after the previous one is ignored (the state is returned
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
        if not self.calibrated:
            self._calib.add(t, features, frame_index)
            if features is not None and features.valid and self._calib.progress >= 1.0:
                self._complete_calibration(out)  # the replay measures the head against the neutral pose so far
            self._learn(t, features, gaze)
        else:
            self._step(t, features, frame_index, out, learn=True, gaze=gaze)
        return self._state(t, features, out)

    def finish(self, timestamp_s: float | None = None) -> list[DriverEvent]:
        """Close every open event (at the last valid frame plus one frame period); return the completed ones.

        A monitor still calibrating calibrates now when it has at least ``calibration_min_s`` of valid
        frames, so the events of a short clip are still reported (with less, they are dropped).
        """
        out: list[DriverEvent] = []
        if not self.calibrated:
            if not self._calib.enough_to_finish:
                return out
            self._complete_calibration(out)
        self._end_all(out)
        return out

    def _state(self, t: float, f: FrameFeatures | None, out: list[DriverEvent]) -> TemporalState:
        cfg = self.cfg
        valid = f is not None and f.valid
        eyes, mouth, head, b = self._eyes, self._mouth, self._head, self._baselines
        neutral = self._neutral.neutral
        yaw_dev, pitch_dev = (
            head_from_neutral_deg(f.yaw_deg, f.pitch_deg, neutral) if valid and f is not None else (math.nan, math.nan)
        )
        closed = self._eye_closed(f)
        if b is not None:
            level = eyes.open_level
            closure = eyes.closure
            closed_s = eyes.closed_s()
            perclos, covered = eyes.perclos()
            observed = 0.0 if self._first_valid_t is None else t - self._first_valid_t
            rate = eyes.blink_rate_per_min(observed)
            mouth_open = mouth.mouth_open
            mouth_s = mouth.open_s()
            yawn_active = mouth.yawn_active
            swings = mouth.talking_swings() if valid else 0
            away = head.episode is not None
        else:
            level = self._calib.open_level()
            ratio = efv_ratio(f.efv, level) if valid and f is not None else math.nan
            closure = eyes.closure_of(ratio)
            closed_s = 0.0
            covered = perclos = rate = 0.0
            mouth_open = bool(valid and f is not None and f.mfv >= cfg.yawn_mfv)
            mouth_s = 0.0
            yawn_active = False
            swings = 0
            away = False
        return TemporalState(
            timestamp_s=t,
            face_present=f is not None,
            features_valid=valid,
            calibrated=b is not None,
            calibration_progress=1.0 if b is not None else self._calib.progress,
            open_eye_level=level,
            eye_closure=closure if valid else math.nan,
            eye_closed=closed and valid,
            eye_closed_s=closed_s if valid else 0.0,
            blink_active=closed and valid and closed_s < cfg.long_closure_s - 1e-9,
            blink_rate_per_min=rate,
            perclos=perclos,
            perclos_covered_s=covered,
            long_closure_active=closed and valid and closed_s >= cfg.long_closure_s - 1e-9,
            long_closures_in_window=len(eyes.long_closures) if b is not None else 0,
            mouth_open=mouth_open,
            mouth_open_s=mouth_s,
            talking=swings >= cfg.talk_min_swings,
            yawn_active=yawn_active,
            yawns_in_window=len(mouth.yawns) if b is not None else 0,
            looking_away=away,
            looking_away_s=head.away_s(t) if b is not None else 0.0,
            yaw_dev_deg=yaw_dev,
            pitch_dev_deg=pitch_dev,
            mfv_baseline=b.mfv if b is not None else math.nan,
            h_f_baseline=b.h_f if b is not None else math.nan,
            new_events=out,
            neutral=neutral,
        )
