"""Mouth: yawns (a wide opening held ``yawn_min_s``) told apart from talking (fast MFV reversals)."""

from __future__ import annotations

import math
from collections import deque

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent, Episode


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


class MouthDetector:
    """The mouth part of the temporal state: wide openings, yawns within ``yawn_window_s``, talking."""

    def __init__(self, cfg: TemporalConfig) -> None:
        self.cfg = cfg
        self.episode: Episode | None = None  # the wide opening in progress
        self.below_since: float | None = None  # when MFV dropped below yawn_mfv inside the opening
        self.yawns: deque[float] = deque()  # onset times of yawns (completed or active) within yawn_window_s
        self._mfv_hist: deque[tuple[float, float]] = deque()  # (t, MFV) within talk_window_s
        self._reversals = ReversalCounter(cfg.talk_mfv_swing)

    def step(self, t: float, f: FrameFeatures, frame: int | None, out: list[DriverEvent]) -> None:
        """One valid sample at ``t``; completed yawns to ``out``."""
        cfg = self.cfg
        while self.yawns and self.yawns[0] < t - cfg.yawn_window_s:
            self.yawns.popleft()
        self._mfv_hist.append((t, f.mfv))
        while self._mfv_hist and self._mfv_hist[0][0] < t - cfg.talk_window_s:
            self._mfv_hist.popleft()
        wide = f.mfv >= cfg.yawn_mfv
        if self.episode is None:
            if wide:
                self.episode = Episode(t, frame, t, frame, f.mfv, {"swings": 0.0})
                self._reversals = ReversalCounter(cfg.talk_mfv_swing)
                self._reversals.add(f.mfv)
            return
        swings = self._reversals.add(f.mfv)
        if wide:
            self.below_since = None
            self.episode.last_s, self.episode.last_frame = t, frame
            self.episode.peak = max(self.episode.peak, f.mfv)
        elif self.below_since is None:
            self.below_since = t
        if self.below_since is not None and t - self.below_since >= cfg.yawn_dropout_s:
            self.end(self.below_since, out)
            return
        ep = self.episode
        ep.extra["swings"] = float(swings)
        if (
            not ep.extra.get("counted")
            and ep.last_s - ep.onset_s >= cfg.yawn_min_s
            and ep.extra["swings"] < cfg.talk_min_swings
        ):
            ep.extra["counted"] = 1.0
            self.yawns.append(ep.onset_s)

    def end(self, offset_s: float, out: list[DriverEvent]) -> None:
        """End the opening in progress (if any) at ``offset_s``; a yawn when held long enough without talking."""
        ep = self.episode
        self.episode = None
        self.below_since = None
        if ep is None:
            return
        dur = offset_s - ep.onset_s
        counted = bool(ep.extra.get("counted"))
        if counted or (dur >= self.cfg.yawn_min_s and ep.extra.get("swings", 0.0) < self.cfg.talk_min_swings):
            if not counted:
                self.yawns.append(ep.onset_s)
            out.append(ep.event("yawn", offset_s))

    @property
    def mouth_open(self) -> bool:
        return self.episode is not None and self.below_since is None

    def open_s(self) -> float:
        """Duration of the wide opening in progress, s."""
        return (self.episode.last_s - self.episode.onset_s) if self.episode is not None else 0.0

    @property
    def yawn_active(self) -> bool:
        return bool(self.episode is not None and self.episode.extra.get("counted"))

    def talking_swings(self) -> int:
        """MFV reversals within ``talk_window_s``."""
        return count_reversals([v for _, v in self._mfv_hist], self.cfg.talk_mfv_swing)
