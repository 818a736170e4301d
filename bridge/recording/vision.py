"""VisionRecorder: the vision process's frames, face, features, R, events and stage latencies in Rerun.

``log(record, frame_image_bgr, face_result)`` is called on the hot path: it only takes the wall time, copies
the frame reference into a queue item and returns. The worker thread blurs (``--blur-faces``), JPEG-encodes
and logs. ``record`` is a ``dms.records.FrameRecord`` (one row of frames.csv), ``face_result`` a
``models.types.FrameResult`` and the events ``dms.state.temporal.DriverEvent``s; each entity's leaf is the
FrameRecord field it shows.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from bridge.recording import layout
from bridge.recording.common import Recorder, finite
from bridge.recording.config import RecordingConfig
from bridge.recording.images import blur_face, encode_jpeg
from dms.face_geometry import pose_axes_px
from dms.records import FrameRecord
from dms.state.driver_states import StateEvent
from dms.state.temporal import DriverEvent
from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

if TYPE_CHECKING:
    from dms.pipeline import PipelineItem

EYE_IDX = np.array(RIGHT_EYE_IDX + LEFT_EYE_IDX)
MOUTH_IDX = np.array(INNER_MOUTH_IDX)

# entity path -> the FrameRecord field it shows (typed; None and non-finite values are not logged)
VISION_SCALARS: dict[str, Callable[[FrameRecord], float | None]] = {
    layout.EFV: lambda r: r.efv,
    layout.EFV_LEFT: lambda r: r.efv_left,
    layout.EFV_RIGHT: lambda r: r.efv_right,
    layout.PERCLOS: lambda r: r.perclos,
    layout.MFV: lambda r: r.mfv,
    layout.H_F: lambda r: r.h_f,
    layout.FACE_PRESENT: lambda r: float(r.face_present),
    layout.YAW: lambda r: r.yaw_deg,
    layout.PITCH: lambda r: r.pitch_deg,
    layout.ROLL: lambda r: r.roll_deg,
    layout.EYE_CLOSED: lambda r: float(r.eye_closed),
    layout.BLINK: lambda r: float(r.blink_active),
    layout.YAWN: lambda r: float(r.yawn_active),
    layout.LONG_CLOSURE: lambda r: float(r.long_closure_active),
    layout.LOOKING_AWAY: lambda r: float(r.looking_away),
    layout.REACTION_TIME: lambda r: r.reaction_time_s,
    layout.REACTION_CONFIDENCE: lambda r: r.reaction_confidence,
    layout.AWARENESS: lambda r: r.awareness,
    layout.EYES_OFF_ROAD_S: lambda r: r.eyes_off_road_s,
    layout.GLANCE_WINDOW: lambda r: r.glance_away_window_s,
}


def _flag(value: bool | None, unknown: str = "") -> str:
    return unknown if value is None else "true" if value else "false"


# state lane -> its raw value (layout.STATES) from the FrameRecord field of the same name; "" = unknown
VISION_STATES: dict[str, Callable[[FrameRecord], str]] = {
    layout.WARNING_LEVEL: lambda r: r.warning_level or "",
    layout.FATIGUE_LEVEL: lambda r: r.fatigue_level or "",
    layout.DISTRACTED: lambda r: _flag(r.distracted),
    layout.EYES_OFF_ROAD: lambda r: _flag(r.eyes_off_road, "unknown"),
    layout.UNOBSERVED: lambda r: _flag(r.unobserved),
    layout.UNRESPONSIVE: lambda r: _flag(r.unresponsive),
}
STAGE_NAMES = {"latency": "capture_to_r"}  # FrameRecord.latency_ms: capture (or release) to R available
LEVEL_RANK = {"TRACE": 0, "DEBUG": 1, "INFO": 2, "WARN": 3, "ERROR": 4, "CRITICAL": 5}
VISION_SERIES = {p: layout.SERIES[p] for p in VISION_SCALARS}


def latency_fields(record: FrameRecord) -> Iterator[tuple[str, float]]:
    """Every finite ``*_ms`` field of a frame record (stage latencies), name without the suffix."""
    for f in dataclasses.fields(record):
        if f.name.endswith("_ms"):
            v = finite(getattr(record, f.name))
            if v is not None:
                yield f.name[: -len("_ms")], v


@dataclass(frozen=True)
class _FrameItem:
    record: FrameRecord
    image: np.ndarray | None
    face: FrameResult | None
    wall_time_s: float


@dataclass(frozen=True)
class _EventsItem:
    events: tuple[DriverEvent | StateEvent, ...]
    wall_time_s: float
    frame_index: int | None
    source_time_s: float | None


def _strip(item: _FrameItem | _EventsItem) -> _FrameItem | None:
    if isinstance(item, _FrameItem) and item.image is not None:
        return replace(item, image=None)
    return None


WARN_KINDS = ("yawn", "long_closure", "look_away", "distraction", "drowsy", "microsleep", "sleep", "unobserved",
              "unresponsive", "warning")


def event_text(event: DriverEvent | StateEvent) -> tuple[str, str]:
    """(text, level) of a completed driver event or driver-state event: kind (with its level and reason),
    onset, duration, first frame and peak."""
    kind: str = event.kind
    if isinstance(event, StateEvent):
        detail = ", ".join(x for x in (event.level, event.reason) if x)
        kind = f"{kind} ({detail})" if detail else kind
    parts = [kind, f"at {event.onset_s:.2f} s", f"lasting {1000 * event.duration_s:.0f} ms"]
    if event.onset_frame is not None:
        parts.append(f"(frame {event.onset_frame})")
    if isinstance(event, DriverEvent) and event.peak is not None and np.isfinite(event.peak):
        parts.append(f"peak {event.peak:.3g}")
    return " ".join(parts), "WARN" if event.kind in WARN_KINDS else "INFO"


def state_lines(old: FrameRecord | None, new: FrameRecord) -> list[tuple[str, str]]:
    """Onsets of the driver states on the frame where they change: warning level (with its reason),
    distraction, fatigue level, unobserved, unresponsive (their completed events follow with durations)."""
    lines: list[tuple[str, str]] = []
    if new.warning_level is not None and new.warning_level != (old.warning_level if old else "none"):
        reason = f": {new.warning_reason}" if new.warning_reason else ""
        lines.append((f"warning {new.warning_level}{reason}", "INFO" if new.warning_level == "none" else "WARN"))
    if new.fatigue_level is not None and new.fatigue_level != (old.fatigue_level if old else "none"):
        lines.append((f"fatigue {new.fatigue_level}", "INFO" if new.fatigue_level == "none" else "WARN"))
    for name, value, was in (
        ("distracted", new.distracted, old.distracted if old else False),
        ("unobserved", new.unobserved, old.unobserved if old else False),
        ("unresponsive", new.unresponsive, old.unresponsive if old else False),
    ):
        if value is not None and value != bool(was):
            lines.append((name if value else f"no longer {name}", "WARN" if value else "INFO"))
    return lines


class VisionRecorder(Recorder):
    """Logs the vision process. Disabled (every call a no-op) when the config has no sink."""

    def __init__(self, config: RecordingConfig) -> None:
        super().__init__(config, self._handle, strip_image=_strip, name="rerun-vision")
        self._last_face: bool | None = None
        self._last_unknown: str | None = None
        self._last_frame: int | None = None
        self._last_source_s: float | None = None
        self._last_record: FrameRecord | None = None  # (worker thread) the previous frame, for state changes
        self._last_states: dict[str, str] = {}  # (worker thread) state lane -> value logged last
        if self.enabled:
            self._style(VISION_SERIES)
            self._style_states({p: layout.STATES[p] for p in VISION_STATES})

    # --- hot path -----------------------------------------------------------------------------
    def log(self, record: FrameRecord, frame_image_bgr: np.ndarray | None = None,
            face_result: FrameResult | None = None, wall_time_s: float | None = None) -> bool:
        """Queue one frame. Returns False when it was dropped because the logging thread is behind."""
        if not self.enabled:
            return False
        wall = record.wall_time_s if wall_time_s is None else wall_time_s
        self._last_frame = record.frame_index
        self._last_source_s = finite(record.timestamp_s)
        image = None
        if self.config.frames and frame_image_bgr is not None:
            image = np.array(frame_image_bgr, copy=True)  # the source may reuse its buffer
        return self._submit(_FrameItem(record, image, face_result, wall))

    def log_item(self, item: PipelineItem) -> bool:
        """Queue a ``dms.pipeline.PipelineItem``: its record, frame, face result and completed events (driver
        events and driver-state events)."""
        kept = self.log(item.record, item.frame.image, item.face)
        self.log_events([*item.events, *item.state_events])
        return kept

    def log_events(self, events: Iterable[DriverEvent | StateEvent], wall_time_s: float | None = None) -> None:
        """Queue completed driver events (blink, yawn, eye closure...) and driver-state events (distraction,
        fatigue, warning...) as text log entries; never dropped."""
        evs = tuple(events)
        if not self.enabled or not evs:
            return
        wall = time.time() if wall_time_s is None else wall_time_s
        self._submit(_EventsItem(evs, wall, self._last_frame, self._last_source_s), droppable=False)

    # --- worker -----------------------------------------------------------------------------
    def _handle(self, item: _FrameItem | _EventsItem) -> None:
        if isinstance(item, _EventsItem):
            self._handle_events(item)
        else:
            self._handle_frame(item)

    def _set_times(self, wall: float, frame: int | None, source_s: float | None) -> None:
        s = self.stream
        s.set_time(layout.TL_WALL, timestamp=wall)
        if frame is not None:
            s.set_time(layout.TL_FRAME, sequence=frame)
        src = finite(source_s)
        if src is not None:
            s.set_time(layout.TL_SOURCE, duration=src)

    def _handle_events(self, item: _EventsItem) -> None:
        self._set_times(item.wall_time_s, item.frame_index, item.source_time_s)
        self._emit([event_text(ev) for ev in item.events])

    def _emit(self, lines: list[tuple[str, str]]) -> None:
        """One TextLog row per time point (rows at one time would shadow each other in a dataframe query)."""
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        if lines:
            level = max((lv for _, lv in lines), key=lambda lv: LEVEL_RANK.get(lv, 0))
            self.stream.log(layout.VISION_EVENTS, rr.TextLog("; ".join(t for t, _ in lines), level=level))

    def _handle_frame(self, item: _FrameItem) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        rec, face = item.record, item.face
        self._set_times(item.wall_time_s, rec.frame_index, rec.timestamp_s)
        s = self.stream
        box = face.box_xyxy if face is not None else None
        present = face.face_present if face is not None else rec.face_present

        if item.image is not None:
            img = blur_face(item.image, box if present else None) if self.config.blur_faces else item.image
            if self.config.jpeg_quality > 0:
                s.log(layout.IMAGE, rr.EncodedImage(contents=encode_jpeg(img, self.config.jpeg_quality),
                                                    media_type="image/jpeg"))
            else:
                s.log(layout.IMAGE, rr.Image(img, color_model="BGR" if img.ndim == 3 else "L"))

        if present and face is not None:
            self._log_face(face)
        elif self._last_face is not False:
            s.log(layout.FACE, rr.Clear(recursive=True))  # no stale box on frames without a face

        for path, field_of in VISION_SCALARS.items():
            self.scalar(path, field_of(rec))
        for stage, ms in latency_fields(rec):
            s.log(f"{layout.VISION_LATENCY}/{STAGE_NAMES.get(stage, stage)}", rr.Scalars(ms))
        if rec.distracted is not None:  # the driver states were computed for this frame
            for path, value_of in VISION_STATES.items():
                self._state(path, value_of(rec))

        self._emit(self._transitions(rec, face, present) + state_lines(self._last_record, rec))
        self._last_record = rec

    def _state(self, path: str, value: str) -> None:
        """A StateChange on ``path`` when its value changed since the last one logged."""
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        if self._last_states.get(path) != value:
            self.stream.log(path, rr.StateChange(state=value))
            self._last_states[path] = value

    def _log_face(self, face: FrameResult) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        s = self.stream
        box = face.box_xyxy
        if box is not None:
            b = np.asarray(box, dtype=np.float64).reshape(4)
            score = finite(face.presence_score)
            label = "face" if score is None else f"face {score:.2f}"
            s.log(layout.FACE_BOX, rr.Boxes2D(mins=[b[:2]], sizes=[b[2:] - b[:2]], labels=[label],
                                             colors=[layout.BOX_COLOR]))
        lm = face.landmarks
        if lm is not None:
            pts = np.asarray(lm, dtype=np.float64)[:, :2]
            s.log(layout.FACE_LANDMARKS, rr.Points2D(pts, radii=1.0, colors=[layout.LANDMARK_COLOR]))
            if len(pts) > max(EYE_IDX.max(), MOUTH_IDX.max()):
                s.log(layout.FACE_EYES, rr.Points2D(pts[EYE_IDX], radii=2.5, colors=[layout.EYE_COLOR]))
                s.log(layout.FACE_MOUTH, rr.Points2D(pts[MOUTH_IDX], radii=2.5, colors=[layout.MOUTH_COLOR]))
            axes = pose_axes_px(face.face_transform, np.asarray(lm, dtype=np.float64))
            if axes is not None:
                s.log(layout.FACE_POSE, rr.Arrows2D(origins=[axes[0]] * 3, vectors=axes[1:],
                                                    colors=list(layout.POSE_COLORS)))
            else:
                s.log(layout.FACE_POSE, rr.Clear(recursive=False))  # no stale axes on a face without a pose

    def _transitions(self, rec: FrameRecord, face: FrameResult | None, present: bool) -> list[tuple[str, str]]:
        """Face lost/found and R unknown/available, on the frame where they change."""
        lines: list[tuple[str, str]] = []
        if self._last_face is not None and present != self._last_face:
            reason = (face.reason if face is not None else None) or rec.unknown_reason
            lines.append(("face found", "INFO") if present
                         else (f"face lost{f': {reason}' if reason else ''}", "WARN"))
        self._last_face = present
        unknown = None
        if finite(rec.reaction_time_s) is None:
            # a line per change of the reason code, not per progress step of its detail
            unknown = rec.unknown_reason or "unknown"
        if unknown != self._last_unknown:
            if unknown is not None:
                lines.append((f"R unknown: {unknown}", "WARN"))
            elif self._last_unknown is not None:
                lines.append(("R estimate available", "INFO"))
        self._last_unknown = unknown
        return lines
