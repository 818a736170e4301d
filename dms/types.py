"""DriverState: what the vision side tells the controller (dms -> bridge -> control)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from dms.state.driver_states import DriverStatus

# Why R is unknown: a short code (counted in summary.json, sent on the wire), with a detail text beside it
# (``ReactionEstimate.detail``, frames.csv ``unknown_detail``), e.g. calibrating + "calibrating (40 %)".
UnknownReason = Literal["no_face", "calibrating", "invalid_features", "no_rule_fires", "invalid_estimate"]
UNKNOWN_REASONS: tuple[UnknownReason, ...] = (
    "no_face",  # the face stage found no face (or no features could be computed)
    "calibrating",  # the per-driver calibration of the first seconds is still running
    "invalid_features",  # a feature or an estimator input is not finite
    "no_rule_fires",  # the inputs lie outside every rule of the rule base
    "invalid_estimate",  # the estimator gave a non-finite R
)


@dataclass(frozen=True)
class FrameFlags:
    """The temporal state's flags of one frame (the ``frames.csv`` columns of the same names)."""

    eye_closed: bool
    blink_active: bool
    yawn_active: bool
    long_closure_active: bool
    looking_away: bool
    calibrated: bool


@dataclass(frozen=True)
class DriverState:
    """One driver-state estimate.

    ``reaction_time_s`` is None when the estimate is unknown; ``unknown_reason`` then says why, as one of
    :data:`UNKNOWN_REASONS`. Never a made-up number. ``flags`` and ``status`` (the driver states, awareness and
    warning level of :mod:`dms.state.driver_states`) travel in ``driver_state`` schema 2; None where the
    producer did not compute them (a schema-1 message).
    """

    sequence: int  # frame sequence number of the producing pipeline, starts at 0
    source_timestamp_s: float  # timestamp of the frame in the source clock (container or camera), s
    wall_time_s: float  # time.time() when the estimate was produced, s since the epoch
    face_present: bool
    reaction_time_s: float | None  # estimated driver reaction time R, s; None = unknown
    confidence: float  # [0, 1]
    unknown_reason: str | None = None
    features: Mapping[str, float] = field(default_factory=dict)  # efv, mfv, h_f, perclos, ... (units in names)
    flags: FrameFlags | None = None
    status: DriverStatus | None = None
