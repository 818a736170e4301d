"""Per-driver calibration: robust baselines from the first ``calibration_s`` seconds of valid frames.

The open-eye EFV level is the ``open_level_quantile`` (default 0.8) quantile of the calibration EFV, so blinks
and even long closures in that period (up to ~80 % of it) do not pull it down; the mouth and entropy baselines
are medians of the same frames. The head's reference is not here: it is the driver's neutral pose
(:class:`dms.state.attention.NeutralPoseLearner`), learnt from the first frame on and kept updated.

Every frame seen while calibrating is kept, so that the detectors can replay them with the final level when
calibration completes (a blink in the first second is not lost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig


@dataclass(frozen=True)
class Baselines:
    """The calibrated driver: open-eye EFV level and the medians of MFV and H_F."""

    open_level: float
    mfv: float
    h_f: float


class Calibration:
    """Collects the frames of the calibration period; :meth:`baselines` once :attr:`progress` reaches 1."""

    def __init__(self, cfg: TemporalConfig) -> None:
        self.cfg = cfg
        self.efv: list[float] = []
        self.mfv: list[float] = []
        self.h_f: list[float] = []
        self.valid_s = 0.0
        self.frames: list[tuple[float, FrameFeatures | None, int | None]] = []  # everything seen, for the replay
        self._last_valid_t: float | None = None

    def add(self, t: float, f: FrameFeatures | None, frame: int | None) -> None:
        """Keep the frame; a valid one adds to the samples, and the time since the previous valid frame (when
        within ``max_gap_s``) to the calibrated time."""
        self.frames.append((t, f, frame))
        if f is None or not f.valid:
            return
        dt = None
        if self._last_valid_t is not None and t - self._last_valid_t <= self.cfg.max_gap_s:
            dt = t - self._last_valid_t
        self.efv.append(f.efv)
        self.mfv.append(f.mfv)
        self.h_f.append(f.h_f)
        if dt is not None:
            self.valid_s += dt
        self._last_valid_t = t

    @property
    def progress(self) -> float:
        """Calibrated time / ``calibration_s``, 0..1."""
        return min(1.0, self.valid_s / self.cfg.calibration_s)

    @property
    def enough_to_finish(self) -> bool:
        """At least ``calibration_min_s`` of valid frames: a stream that ends now can still be calibrated."""
        return self.valid_s >= self.cfg.calibration_min_s and bool(self.efv)

    def open_level(self) -> float:
        """The (provisional while calibrating) open-eye level; NaN before any valid frame."""
        if not self.efv:
            return math.nan
        return float(np.quantile(np.asarray(self.efv), self.cfg.open_level_quantile))

    def baselines(self) -> Baselines:
        return Baselines(
            open_level=self.open_level(),
            mfv=float(np.nanmedian(self.mfv)),
            h_f=float(np.nanmedian(self.h_f)),
        )
