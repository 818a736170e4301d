"""Head: looking away, from yaw and pitch relative to the driver's neutral head pose (thresholds in degrees).

The reference is the head part of the one neutral pose (:class:`dms.state.attention.NeutralPose`, learnt and kept
updated by :class:`dms.state.attention.NeutralPoseLearner`): the running estimate until it is calibrated, then
the calibrated pose that follows the driver as they settle. A head pose or a neutral pose that is not finite
gives unknown deviations (NaN) and is not a look-away: the look-away in progress ends there.
"""

from __future__ import annotations

import math

from dms.features import FrameFeatures
from dms.state.attention import NeutralPose
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent, Episode


def head_from_neutral_deg(yaw_deg: float, pitch_deg: float, neutral: NeutralPose) -> tuple[float, float]:
    """(yaw, pitch) minus the neutral head pose, degrees; NaN where either side is unknown."""
    return yaw_deg - neutral.head_yaw_deg, pitch_deg - neutral.head_pitch_deg


def looks_away(yaw_dev_deg: float, pitch_dev_deg: float, cfg: TemporalConfig) -> bool:
    """|yaw dev| > ``look_away_yaw_deg`` or |pitch dev| > ``look_away_pitch_deg``; False when either is unknown."""
    if not (math.isfinite(yaw_dev_deg) and math.isfinite(pitch_dev_deg)):
        return False
    return abs(yaw_dev_deg) > cfg.look_away_yaw_deg or abs(pitch_dev_deg) > cfg.look_away_pitch_deg


class HeadDetector:
    """Look-away episodes (:func:`looks_away` of the head pose relative to the neutral pose of each sample)."""

    def __init__(self, cfg: TemporalConfig) -> None:
        self.cfg = cfg
        self.episode: Episode | None = None  # the look-away in progress
        self.yaw_dev_deg = math.nan  # of the last sample
        self.pitch_dev_deg = math.nan

    def invalidate(self) -> None:
        """A sample without valid features: the deviations are unknown."""
        self.yaw_dev_deg = self.pitch_dev_deg = math.nan

    def step(self, t: float, f: FrameFeatures, frame: int | None, neutral: NeutralPose, out: list[DriverEvent]) -> None:
        """One valid sample at ``t`` against ``neutral``; a completed look-away to ``out``."""
        self.yaw_dev_deg, self.pitch_dev_deg = head_from_neutral_deg(f.yaw_deg, f.pitch_deg, neutral)
        away = looks_away(self.yaw_dev_deg, self.pitch_dev_deg, self.cfg)
        peak = max(abs(self.yaw_dev_deg), abs(self.pitch_dev_deg)) if away else 0.0
        if self.episode is None:
            if away:
                self.episode = Episode(t, frame, t, frame, peak)
        elif away:
            self.episode.last_s, self.episode.last_frame = t, frame
            self.episode.peak = max(self.episode.peak, peak)
        else:
            self.end(t, out)

    def end(self, offset_s: float, out: list[DriverEvent]) -> None:
        """End the look-away in progress (if any) at ``offset_s``; shorter than ``look_away_min_s`` is no event."""
        ep = self.episode
        self.episode = None
        if ep is None:
            return
        if offset_s - ep.onset_s >= self.cfg.look_away_min_s:
            out.append(ep.event("look_away", offset_s))

    def away_s(self, t: float) -> float:
        """Duration of the look-away in progress at ``t``, s."""
        return (t - self.episode.onset_s) if self.episode is not None else 0.0
