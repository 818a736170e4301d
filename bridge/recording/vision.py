"""VisionRecorder: the vision process's frames, face, features, R, events and stage latencies in Rerun.

``log(record, frame_image_bgr, face_result)`` is called on the hot path: it only takes the wall time, copies
the frame reference into a queue item and returns. The worker thread blurs (``--blur-faces``), JPEG-encodes
and logs. ``record`` is a ``dms.records.FrameRecord`` (one row of frames.csv) and ``face_result`` a
``models.types.FrameResult``; both are read by attribute name, so any object with those fields works.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from bridge.recording import layout
from bridge.recording.common import Recorder, finite, latency_fields, text_of
from bridge.recording.config import RecordingConfig
from bridge.recording.images import blur_face, encode_jpeg
from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX

EYE_IDX = np.array(RIGHT_EYE_IDX + LEFT_EYE_IDX)
MOUTH_IDX = np.array(INNER_MOUTH_IDX)

# FrameRecord field -> entity path (scalars; missing or non-finite values are not logged)
VISION_SCALARS: dict[str, str] = {
    "efv": layout.EFV,
    "efv_left": layout.EFV_LEFT,
    "efv_right": layout.EFV_RIGHT,
    "perclos": layout.PERCLOS,
    "mfv": layout.MFV,
    "h_f": layout.H_F,
    "face_present": layout.FACE_PRESENT,
    "yaw_deg": layout.YAW,
    "pitch_deg": layout.PITCH,
    "roll_deg": layout.ROLL,
    "eye_closed": layout.EYE_CLOSED,
    "blink_active": layout.BLINK,
    "yawn_active": layout.YAWN,
    "long_closure_active": layout.LONG_CLOSURE,
    "looking_away": layout.LOOKING_AWAY,
    "reaction_time_s": layout.REACTION_TIME,
    "reaction_confidence": layout.REACTION_CONFIDENCE,
}
STAGE_NAMES = {"latency": "capture_to_r"}  # FrameRecord.latency_ms: capture (or release) to R available
LEVEL_RANK = {"TRACE": 0, "DEBUG": 1, "INFO": 2, "WARN": 3, "ERROR": 4, "CRITICAL": 5}
VISION_SERIES = {p: layout.SERIES[p] for p in VISION_SCALARS.values()}


@dataclass(frozen=True)
class _FrameItem:
    record: Any
    image: np.ndarray | None
    face: Any
    wall_time_s: float


@dataclass(frozen=True)
class _EventsItem:
    events: tuple[Any, ...]
    wall_time_s: float
    frame_index: int | None
    source_time_s: float | None


def _strip(item: Any) -> Any:
    if isinstance(item, _FrameItem) and item.image is not None:
        return replace(item, image=None)
    return None


def event_text(event: Any) -> tuple[str, str]:
    """(text, level) of a driver event: a string, a mapping, or an object with kind/name and timing fields."""
    if isinstance(event, str):
        return event, "INFO"

    def get(*names: str) -> Any:
        for n in names:
            v = event.get(n) if isinstance(event, Mapping) else getattr(event, n, None)
            if v is not None:
                return v
        return None

    kind = text_of(get("kind", "name", "type", "event") or type(event).__name__)
    parts = [kind]
    start = finite(get("onset_s", "start_s", "t_s", "timestamp_s", "time_s"))
    if start is not None:
        parts.append(f"at {start:.2f} s")
    duration = finite(get("duration_s"))
    if duration is not None:
        parts.append(f"lasting {1000 * duration:.0f} ms")
    frame = get("onset_frame", "frame_index", "start_frame")
    if frame is not None:
        parts.append(f"(frame {frame})")
    peak = finite(get("peak"))
    if peak is not None:
        parts.append(f"peak {peak:.3g}")
    detail = get("detail", "message", "reason")
    if detail is not None:
        parts.append(f": {detail}")
    warn = any(w in kind.lower() for w in ("yawn", "closure", "closed", "away"))
    level = text_of(get("level") or ("WARN" if warn else "INFO")).upper()
    return " ".join(parts), level


class VisionRecorder(Recorder):
    """Logs the vision process. Disabled (every call a no-op) when the config has no sink."""

    def __init__(self, config: RecordingConfig) -> None:
        super().__init__(config, self._handle, strip_image=_strip, name="rerun-vision")
        self._last_face: bool | None = None
        self._last_unknown: str | None = None
        self._last_frame: int | None = None
        self._last_source_s: float | None = None
        if self.enabled:
            self._style(VISION_SERIES)

    # --- hot path -----------------------------------------------------------------------------
    def log(self, record: Any, frame_image_bgr: Any = None, face_result: Any = None,
            wall_time_s: float | None = None) -> bool:
        """Queue one frame. Returns False when it was dropped because the logging thread is behind."""
        if not self.enabled:
            return False
        if wall_time_s is None:
            wall_time_s = finite(getattr(record, "wall_time_s", None)) or time.time()
        wall = wall_time_s
        frame = getattr(record, "frame_index", None)
        self._last_frame = None if frame is None else int(frame)
        self._last_source_s = finite(getattr(record, "timestamp_s", None))
        image = None
        if self.config.frames and frame_image_bgr is not None:
            pixels = getattr(frame_image_bgr, "image", frame_image_bgr)  # an ndarray or a dms.sources.Frame
            image = np.array(pixels, copy=True)  # the source may reuse its buffer
        return self._submit(_FrameItem(record, image, face_result, wall))

    def log_item(self, item: Any) -> bool:
        """Queue a ``dms.pipeline.PipelineItem``: its record, frame, face result and completed events."""
        kept = self.log(item.record, getattr(item, "frame", None), getattr(item, "face", None))
        self.log_events(getattr(item, "events", None) or ())
        return kept

    def log_events(self, events: Iterable[Any], wall_time_s: float | None = None) -> None:
        """Queue driver events (blink, yawn, eye closure...) as text log entries; never dropped."""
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

    def _set_times(self, wall: float, frame: Any, source_s: Any) -> None:
        s = self.stream
        s.set_time(layout.TL_WALL, timestamp=wall)
        if frame is not None:
            s.set_time(layout.TL_FRAME, sequence=int(frame))
        src = finite(source_s)
        if src is not None:
            s.set_time(layout.TL_SOURCE, duration=src)

    def _handle_events(self, item: _EventsItem) -> None:
        self._set_times(item.wall_time_s, item.frame_index, item.source_time_s)
        self._emit([event_text(ev) for ev in item.events])

    def _emit(self, lines: list[tuple[str, str]]) -> None:
        """One TextLog row per time point (rows at one time would shadow each other in a dataframe query)."""
        import rerun as rr

        if lines:
            level = max((lv for _, lv in lines), key=lambda lv: LEVEL_RANK.get(lv, 0))
            self.stream.log(layout.VISION_EVENTS, rr.TextLog("; ".join(t for t, _ in lines), level=level))

    def _handle_frame(self, item: _FrameItem) -> None:
        import rerun as rr

        rec, face = item.record, item.face
        frame = getattr(rec, "frame_index", None)
        source_s = getattr(rec, "timestamp_s", None)
        self._set_times(item.wall_time_s, frame, source_s)
        s = self.stream
        box = getattr(face, "box_xyxy", None) if face is not None else None
        present = bool(getattr(face, "face_present", getattr(rec, "face_present", False)))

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

        for field, path in VISION_SCALARS.items():
            self.scalar(path, getattr(rec, field, None))
        for stage, ms in latency_fields(rec):
            s.log(f"{layout.VISION_LATENCY}/{STAGE_NAMES.get(stage, stage)}", rr.Scalars(ms))

        self._emit(self._transitions(rec, face, present))

    def _log_face(self, face: Any) -> None:
        import rerun as rr

        s = self.stream
        box = getattr(face, "box_xyxy", None)
        if box is not None:
            b = np.asarray(box, dtype=np.float64).reshape(4)
            score = finite(getattr(face, "presence_score", None))
            label = "face" if score is None else f"face {score:.2f}"
            s.log(layout.FACE_BOX, rr.Boxes2D(mins=[b[:2]], sizes=[b[2:] - b[:2]], labels=[label],
                                             colors=[layout.BOX_COLOR]))
        lm = getattr(face, "landmarks", None)
        if lm is not None:
            pts = np.asarray(lm, dtype=np.float64)[:, :2]
            s.log(layout.FACE_LANDMARKS, rr.Points2D(pts, radii=1.0, colors=[layout.LANDMARK_COLOR]))
            if len(pts) > max(EYE_IDX.max(), MOUTH_IDX.max()):
                s.log(layout.FACE_EYES, rr.Points2D(pts[EYE_IDX], radii=2.5, colors=[layout.EYE_COLOR]))
                s.log(layout.FACE_MOUTH, rr.Points2D(pts[MOUTH_IDX], radii=2.5, colors=[layout.MOUTH_COLOR]))

    def _transitions(self, rec: Any, face: Any, present: bool) -> list[tuple[str, str]]:
        """Face lost/found and R unknown/available, on the frame where they change."""
        lines: list[tuple[str, str]] = []
        if self._last_face is not None and present != self._last_face:
            reason = getattr(face, "reason", None) or getattr(rec, "unknown_reason", None)
            lines.append(("face found", "INFO") if present
                         else (f"face lost{f': {reason}' if reason else ''}", "WARN"))
        self._last_face = present
        unknown = None
        if finite(getattr(rec, "reaction_time_s", None)) is None:
            # "calibrating (40 %)" -> "calibrating": a line per change of reason, not per progress step
            unknown = text_of(getattr(rec, "unknown_reason", None) or "unknown").split(" (")[0]
        if unknown != self._last_unknown:
            if unknown is not None:
                lines.append((f"R unknown: {unknown}", "WARN"))
            elif self._last_unknown is not None:
                lines.append(("R estimate available", "INFO"))
        self._last_unknown = unknown
        return lines
