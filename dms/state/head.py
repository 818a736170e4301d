"""Head: looking away, from yaw and pitch against the calibrated baseline (thresholds in degrees)."""

from __future__ import annotations

import math

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent, Episode


class HeadDetector:
    """Look-away episodes: |yaw - yaw0| > ``look_away_yaw_deg`` or |pitch - pitch0| > ``look_away_pitch_deg``."""

    def __init__(self, cfg: TemporalConfig, yaw0_deg: float = math.nan, pitch0_deg: float = math.nan) -> None:
        self.cfg = cfg
        self.yaw0_deg = yaw0_deg
        self.pitch0_deg = pitch0_deg
        self.episode: Episode | None = None  # the look-away in progress
        self.yaw_dev_deg = math.nan  # of the last sample
        self.pitch_dev_deg = math.nan

    def invalidate(self) -> None:
        """A sample without valid features: the deviations are unknown."""
        self.yaw_dev_deg = self.pitch_dev_deg = math.nan

    def step(self, t: float, f: FrameFeatures, frame: int | None, out: list[DriverEvent]) -> None:
        """One valid sample at ``t``; a completed look-away to ``out``."""
        cfg = self.cfg
        self.yaw_dev_deg = f.yaw_deg - self.yaw0_deg
        self.pitch_dev_deg = f.pitch_deg - self.pitch0_deg
        dev = max(abs(self.yaw_dev_deg) - cfg.look_away_yaw_deg, abs(self.pitch_dev_deg) - cfg.look_away_pitch_deg)
        away = math.isfinite(dev) and dev > 0.0
        if self.episode is None:
            if away:
                self.episode = Episode(t, frame, t, frame, max(abs(self.yaw_dev_deg), abs(self.pitch_dev_deg)))
        elif away:
            self.episode.last_s, self.episode.last_frame = t, frame
            self.episode.peak = max(self.episode.peak, abs(self.yaw_dev_deg), abs(self.pitch_dev_deg))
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
