"""The driver state as the controller sees it: the types a decoded ``driver_state`` message carries.

The wire has its own small records so that the controller process, which decodes these messages, never imports
the vision package (``dms``): :class:`WireFlags` is the temporal state's flags of one frame and
:class:`WireStatus` the driver states of one frame, field by field under the names of ``dms.types.FrameFlags``
and ``dms.state.driver_states.DriverStatus`` (tests/test_bridge_schema.py holds the two sides to the same
fields and vocabularies). The vision side encodes its own records (:class:`EstimateRecord` is what the encoder
reads of one); the controller decodes into these.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, Protocol

from control.types import FATIGUE_LEVELS, WARNING_LEVELS, FatigueLevel, WarningLevel

GazeSource = Literal["iris", "head", "none"]
GAZE_SOURCES: tuple[GazeSource, ...] = ("iris", "head", "none")
DISTRACTION_REASONS: tuple[str, ...] = ("long_glance", "time_sharing")
DROWSY_REASONS: tuple[str, ...] = ("perclos", "blink_duration", "yawns")
# the codes of a warning above level none (dms.state.driver_states.WARNING_REASONS)
WARNING_REASONS: tuple[str, ...] = ("eyes_off_road", "eyes_closed", "drowsy", "microsleep", "sleep", "unresponsive")
__all__ = [
    "DISTRACTION_REASONS",
    "DROWSY_REASONS",
    "FATIGUE_LEVELS",
    "GAZE_SOURCES",
    "WARNING_LEVELS",
    "WARNING_REASONS",
    "EstimateRecord",
    "GazeSource",
    "WireFlags",
    "WireStatus",
]


@dataclass(frozen=True)
class WireFlags:
    """The temporal state's booleans of the estimate's frame (``flags`` of a schema-2 message)."""

    eye_closed: bool
    blink_active: bool
    yawn_active: bool
    long_closure_active: bool
    looking_away: bool
    calibrated: bool


@dataclass(frozen=True)
class WireStatus:
    """The driver states of the estimate's frame (``states`` of a schema-2 message); ``timestamp_s`` is the
    message's source_timestamp_s (sent once). Enumerated fields hold one of the tuples above."""

    timestamp_s: float
    gaze_yaw_deg: float | None  # deg, None = unknown
    gaze_pitch_deg: float | None
    gaze_source: GazeSource
    road_yaw_deg: float  # centre of the road zone, deg
    road_pitch_deg: float
    road_zone_learnt: bool
    eyes_off_road: bool | None  # None = unknown (no face, eyes closed)
    eyes_off_road_s: float
    glance_away_window_s: float
    distracted: bool
    distraction_reason: str | None  # DISTRACTION_REASONS when distracted
    fatigue_level: FatigueLevel
    drowsy_reason: str | None  # DROWSY_REASONS
    no_face_s: float
    unobserved: bool
    unresponsive_s: float
    unresponsive: bool
    awareness: float  # [0, 1]
    warning_level: WarningLevel
    warning_reason: str | None  # WARNING_REASONS above level none
    # head pose minus the driver's neutral pose, deg (None = unknown); calibrated once neutral_calibrated
    yaw_from_neutral_deg: float | None = None
    pitch_from_neutral_deg: float | None = None
    neutral_calibrated: bool = False


class EstimateRecord(Protocol):
    """What the encoder reads of one estimate (``dms.types.DriverState`` on the vision side): ``flags`` and
    ``status`` are records with (at least) the fields of :class:`WireFlags` / :class:`WireStatus`, or None."""

    @property
    def sequence(self) -> int: ...
    @property
    def source_timestamp_s(self) -> float: ...
    @property
    def wall_time_s(self) -> float: ...
    @property
    def face_present(self) -> bool: ...
    @property
    def reaction_time_s(self) -> float | None: ...
    @property
    def unknown_reason(self) -> str | None: ...
    @property
    def confidence(self) -> float: ...
    @property
    def features(self) -> Mapping[str, float]: ...
    @property
    def flags(self) -> object | None: ...
    @property
    def status(self) -> object | None: ...
