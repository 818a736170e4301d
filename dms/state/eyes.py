"""Eyes: closure fraction, closed episodes (blinks, long closures), PERCLOS, blink rate, open-level drift.

Eye state: "closed" once EFV <= ``close_ratio`` x open level (0.80) and "open" again when EFV > ``reopen_ratio``
x level (0.88, hysteresis). These ratios were chosen on three landmark models (FaceMesh with iris-refined eye
contours, MediaPipe 0.10.21's mesh with and without refinement): all give event F1 0.96-1.0 on the ZJU clips for
close ratios 0.78-0.85. A closed episode shorter than ``min_blink_s`` is noise; one mostly closed (closure >= 0.5)
for less than ``long_closure_s`` a blink, a longer one a long closure.

Closure fraction: ``closure = clip((1 - EFV / level) / (1 - closed), 0, 1)`` (0 = as open as calibrated, 1 =
fully closed), where ``closed`` (EFV / level of a shut eye) starts at ``closed_eye_ratio`` and then follows the
median deepest point of the driver's last ``closed_level_events`` closures: how far the landmarks close differs
between landmark models (0.35-0.5 with iris contours, ~0.75 with a plain mesh), and PERCLOS P80 needs a true
"80 % closed". After calibration the open level follows slow drift (camera, lighting, glasses) with time constant
``adapt_tau_s``, from frames whose EFV is within ``adapt_band`` of the level only, so closures never drag it down.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent, Episode, EventKind


def efv_ratio(efv: float, level: float) -> float:
    """EFV / open level; NaN when either is undefined or the level is not positive."""
    if not (math.isfinite(efv) and math.isfinite(level)) or level <= 0.0:
        return math.nan
    return efv / level


class EyeDetector:
    """The eye part of the temporal state, for one calibrated driver (``open_level`` from the calibration)."""

    def __init__(self, cfg: TemporalConfig, open_level: float = math.nan) -> None:
        self.cfg = cfg
        self.open_level = open_level
        self.closed_ratio = cfg.closed_eye_ratio  # EFV / open level of a fully closed eye (adapted)
        self.episode: Episode | None = None  # the closure in progress
        self.closure = math.nan  # of the last sample
        self.blinks: deque[float] = deque()  # onset times of blinks within blink_rate_window_s
        self.long_closures: deque[float] = deque()  # onset times of long closures within perclos_window_s
        self._minima: deque[float] = deque()  # deepest EFV / open level of the last closures
        self._perclos: deque[tuple[float, float, bool]] = deque()  # (t0, t1, closed80)
        self.perclos_covered_s = 0.0  # running sums over self._perclos, s
        self.perclos_shut_s = 0.0

    def mostly_closed_ratio(self) -> float:
        """EFV / open level at closure 0.5 (halfway between open and the driver's closed level)."""
        return 1.0 - 0.5 * (1.0 - self.closed_ratio)

    def closure_of(self, ratio: float) -> float:
        """Closure 0..1 from EFV / open level, against the (adapted) closed-eye level."""
        if not math.isfinite(ratio):
            return math.nan
        c = (1.0 - ratio) / (1.0 - self.closed_ratio)
        return min(1.0, max(0.0, c))

    def invalidate(self) -> None:
        """A sample without valid features: the closure is unknown."""
        self.closure = math.nan

    def step(self, t: float, f: FrameFeatures, frame: int | None, dt: float | None, out: list[DriverEvent]) -> None:
        """One valid sample at ``t`` (``dt`` since the previous one, None after a gap); completed events to ``out``."""
        cfg = self.cfg
        ratio = efv_ratio(f.efv, self.open_level)
        closure = self.closure_of(ratio)
        self.closure = closure
        if self.episode is None:
            if ratio <= cfg.close_ratio:
                self.episode = Episode(t, frame, t, frame, closure, {"min_ratio": ratio, "shut_s": 0.0})
                self.episode.samples.append((t, ratio))
        elif ratio > cfg.reopen_ratio:
            self.end(t, out)
        else:
            ep = self.episode
            t_prev, r_prev = ep.samples[-1]
            if r_prev <= self.mostly_closed_ratio():
                ep.extra["shut_s"] += t - t_prev
            ep.samples.append((t, ratio))
            ep.last_s, ep.last_frame = t, frame
            ep.peak = max(ep.peak, closure)
            ep.extra["min_ratio"] = min(ep.extra["min_ratio"], ratio)
        if self.episode is None and dt is not None and abs(f.efv / self.open_level - 1.0) <= cfg.adapt_band:
            self.open_level += (f.efv - self.open_level) * min(1.0, dt / cfg.adapt_tau_s)

        # PERCLOS (time-weighted: the current sample covers (prev, t])
        if dt is not None:
            shut = closure >= cfg.perclos_closure
            self._perclos.append((t - dt, t, shut))
            self.perclos_covered_s += dt
            self.perclos_shut_s += dt if shut else 0.0
        horizon = t - cfg.perclos_window_s
        while self._perclos and self._perclos[0][1] <= horizon:
            t0, t1, was_shut = self._perclos.popleft()
            self.perclos_covered_s -= t1 - t0
            self.perclos_shut_s -= (t1 - t0) if was_shut else 0.0
        if not self._perclos:
            self.perclos_covered_s = self.perclos_shut_s = 0.0
        for q, w in ((self.blinks, cfg.blink_rate_window_s), (self.long_closures, cfg.perclos_window_s)):
            while q and q[0] < t - w:
                q.popleft()

    def end(self, offset_s: float, out: list[DriverEvent]) -> None:
        """End the closure in progress (if any) at ``offset_s``: a blink, a long closure, or noise."""
        ep = self.episode
        self.episode = None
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
        mid = self.mostly_closed_ratio()
        times = [t for t, _ in ep.samples] + [offset_s]
        shut_s = sum(times[k + 1] - times[k] for k, (_, r) in enumerate(ep.samples) if r <= mid)
        # (1e-9 s: sums of frame intervals must not miss the limit by round-off)
        kind: EventKind = "long_closure" if shut_s >= self.cfg.long_closure_s - 1e-9 else "blink"
        (self.long_closures if kind == "long_closure" else self.blinks).append(ep.onset_s)
        out.append(ep.event(kind, offset_s))

    def closed_s(self) -> float:
        """Time mostly closed in the closure in progress, s (0 when open)."""
        return self.episode.extra["shut_s"] if self.episode is not None else 0.0

    def perclos(self) -> tuple[float, float]:
        """(PERCLOS 0..1, valid time covered by its window in s)."""
        covered = max(0.0, self.perclos_covered_s)
        shut = min(covered, max(0.0, self.perclos_shut_s))
        return (shut / covered if covered > 1e-9 else 0.0), covered

    def blink_rate_per_min(self, observed_s: float) -> float:
        """Blinks per minute over the blink-rate window (or the ``observed_s`` so far, once >= 1 s)."""
        span_min = min(self.cfg.blink_rate_window_s, observed_s) / 60.0
        return len(self.blinks) / span_min if span_min >= 1.0 / 60.0 else 0.0
