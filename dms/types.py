"""DriverState: what the vision side tells the controller (dms -> bridge -> control)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class DriverState:
    """One driver-state estimate.

    ``reaction_time_s`` is None when the estimate is unknown; ``unknown_reason`` then says why (for example
    "no face", "calibrating", "invalid features"). Never a made-up number.
    """

    sequence: int  # frame sequence number of the producing pipeline, starts at 0
    source_timestamp_s: float  # timestamp of the frame in the source clock (container or camera), s
    wall_time_s: float  # time.time() when the estimate was produced, s since the epoch
    face_present: bool
    reaction_time_s: float | None  # estimated driver reaction time R, s; None = unknown
    confidence: float  # [0, 1]
    unknown_reason: str | None = None
    features: Mapping[str, float] = field(default_factory=dict)  # efv, mfv, h_f, perclos, ... (units in names)
