"""FrameRecord: one row of ``frames.csv`` (one processed frame), and its CSV encoding.

Column names are snake_case with units: ``_s`` seconds, ``_ms`` milliseconds, ``_deg`` degrees; ratios
(EFV, MFV, PERCLOS) and scores are dimensionless. A field that is unknown for this frame (no face, not yet
calibrated) is None and an empty CSV cell, never a made-up number.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import TYPE_CHECKING, Any

from dms.types import DriverState, FrameFlags

if TYPE_CHECKING:
    from dms.state.driver_states import DriverStatus

# Columns copied into DriverState.features (the numeric per-frame features the controller side may log).
FEATURE_COLUMNS: tuple[str, ...] = (
    "efv_left",
    "efv_right",
    "efv",
    "mfv",
    "h_f",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "perclos",
)


@dataclass(frozen=True)
class FrameRecord:
    """One processed frame: source time, face stage, features, temporal state, estimate, stage timings."""

    frame_index: int  # 0-based decoded-frame index in the source
    timestamp_s: float  # source clock (container PTS / camera clock), s
    wall_time_s: float  # time.time() when R became available, s since the epoch
    face_present: bool
    num_faces: int  # faces the detector saw (0 when it did not run and tracking held)
    detector_score: float | None  # BlazeFace score [0, 1]; None when the face was tracked or absent
    presence_score: float | None  # FaceMesh presence probability [0, 1]
    efv_left: float | None  # eye feature value (eye aspect ratio) of the subject's left eye
    efv_right: float | None
    efv: float | None  # combined EFV
    mfv: float | None  # mouth feature value (inner-mouth aspect ratio)
    h_f: float | None  # head-motion feature H_F
    yaw_deg: float | None  # head yaw relative to the camera, deg (+ = nose towards image right)
    pitch_deg: float | None  # deg, + = nose up
    roll_deg: float | None  # deg, + = eye line clockwise in the image
    perclos: float | None  # fraction of eye-closed time in the PERCLOS window, [0, 1]
    eye_closed: bool
    blink_active: bool
    yawn_active: bool
    long_closure_active: bool
    looking_away: bool
    calibrated: bool
    reaction_time_s: float | None  # estimated driver reaction time R, s; None = unknown
    reaction_confidence: float  # [0, 1]
    unknown_reason: str | None  # why R is unknown, a code of dms.types.UNKNOWN_REASONS (None when known)
    unknown_detail: str | None  # the same in words, e.g. "calibrating (40 %)" (None when known)
    decode_ms: float  # decode / capture of this frame, ms
    face_ms: float  # detector + tracking + landmarks, ms
    features_ms: float  # per-frame features, ms
    estimate_ms: float  # temporal state + fuzzy estimate, ms
    latency_ms: float  # capture (decode or live release) to R available, ms
    image_name: str | None = None  # the image's file name for an image-folder source (empty for videos, cameras)
    # driver states (dms.state.driver_states.DriverStatus, same names; None = not computed / unknown)
    gaze_yaw_deg: float | None = None  # head yaw + eye-in-head yaw from the iris, deg (+ = image right)
    gaze_pitch_deg: float | None = None  # deg, + = up
    road_zone_learnt: bool | None = None  # the road direction was learnt from this driver (else the defaults)
    eyes_off_road: bool | None = None  # gaze outside the road zone (empty: unknown, e.g. no face or eyes closed)
    eyes_off_road_s: float | None = None  # duration of the glance away in progress, s
    glance_away_window_s: float | None = None  # glance-away time within states.vats_window_s (30 s), s
    distracted: bool | None = None  # long glance (>= 3 s) or time-sharing (> 10 s in 30 s)
    fatigue_level: str | None = None  # none | drowsy | microsleep | sleep
    unobserved: bool | None = None  # no face for states.unobserved_s (covered camera, driver out of view)
    unresponsive: bool | None = None  # no face or eyes closed, no head movement, for states.unresponsive_s
    unresponsive_s: float | None = None  # that time so far, s
    awareness: float | None = None  # awareness budget [0, 1]
    warning_level: str | None = None  # none | pre_alert | alert | critical
    warning_reason: str | None = None  # eyes_off_road | eyes_closed | drowsy | microsleep | sleep | unresponsive
    yaw_from_neutral_deg: float | None = None  # yaw_deg - the driver's neutral (road-facing) head yaw, deg
    pitch_from_neutral_deg: float | None = None  # pitch_deg - the neutral head pitch, deg
    neutral_calibrated: bool | None = None  # the neutral pose is calibrated (else the running estimate so far)

    def to_driver_state(self, status: DriverStatus | None = None) -> DriverState:
        """The controller-facing view of this frame (sequence = frame index): its flags, and ``status`` (the
        frame's driver states, ``dms.pipeline.PipelineItem.status``) when given."""
        feats = {name: float(v) for name in FEATURE_COLUMNS if (v := getattr(self, name)) is not None}
        return DriverState(
            sequence=self.frame_index,
            source_timestamp_s=self.timestamp_s,
            wall_time_s=self.wall_time_s,
            face_present=self.face_present,
            reaction_time_s=self.reaction_time_s,
            confidence=self.reaction_confidence,
            unknown_reason=self.unknown_reason,
            features=feats,
            flags=FrameFlags(
                eye_closed=self.eye_closed,
                blink_active=self.blink_active,
                yawn_active=self.yawn_active,
                long_closure_active=self.long_closure_active,
                looking_away=self.looking_away,
                calibrated=self.calibrated,
            ),
            status=status,
        )

    def to_row(self) -> dict[str, str]:
        """CSV cells: floats as round-trip text (``float(cell)`` gives the same value), bools as 0/1, None empty."""
        return {f.name: _format(f.name, getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_row(cls, row: Mapping[str, str]) -> FrameRecord:
        """Parse a ``frames.csv`` row written by :meth:`to_row`."""
        kwargs: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in row and f.default is not MISSING:
                kwargs[f.name] = f.default  # a file written before the column existed
                continue
            cell = row[f.name]
            kind = str(f.type)
            if kind == "bool | None":
                kwargs[f.name] = None if cell == "" else cell == "1"
            elif kind == "bool":
                kwargs[f.name] = cell == "1"
            elif kind == "int":
                kwargs[f.name] = int(cell)
            elif kind == "str | None":
                kwargs[f.name] = cell or None
            elif kind == "float | None":
                kwargs[f.name] = float(cell) if cell != "" else None
            else:
                kwargs[f.name] = float(cell)
        return cls(**kwargs)


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(FrameRecord))
# the driver-state columns, copied by name from a dms.state.driver_states.DriverStatus
STATUS_COLUMNS: tuple[str, ...] = COLUMNS[COLUMNS.index("gaze_yaw_deg") :]
# Columns that are a pure function of the frame in ``face_mode = "per_frame"``: a --live run and a recorded run
# of the same file agree on them on every frame both processed (the other columns integrate over time).
PER_FRAME_COLUMNS: tuple[str, ...] = (
    "frame_index",
    "timestamp_s",
    "face_present",
    "num_faces",
    "detector_score",
    "presence_score",
    "efv_left",
    "efv_right",
    "efv",
    "mfv",
    "h_f",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
)


def _format(name: str, value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        return repr(float(value))  # the shortest text that reads back bit-identical
    return str(value).replace("\n", " ")
