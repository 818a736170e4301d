"""Versioned JSON messages between the two processes, and their strict validation on receipt.

Two message kinds share one envelope ``{"schema": N, "kind": ..., "vehicle": ...}``:

``driver_state`` (vision -> controller, key ``hmvfas/<vehicle>/driver/state``), schema 1 or 2
    source_id (a random id of the publishing process, 1-64 of A-Za-z0-9_.-: a new id = a restarted vision
    process), seq (publish counter of that process, int >= 0, consecutive: gaps = lost messages),
    frame_index (source frame index, int >= 0), source_timestamp_s (frame time in the source clock, s),
    wall_time_s (time.time() when the estimate was made, s), publish_time_s (time.time() just before the
    put, s), face_present (bool),
    reaction_time_s (R in s, 0..10, or null = unknown), unknown_reason (str when R is null, else null),
    confidence (0..1), features ({name: finite number}, at most 64).
    Schema 2 adds ``flags`` (object of the temporal state's booleans: eye_closed, blink_active, yawn_active,
    long_closure_active, looking_away, calibrated; or null) and ``states`` (the driver states of
    ``dms.state.driver_states.DriverStatus`` field by field except its timestamp, which is the message's
    source_timestamp_s; or null = not computed; decoded as :class:`bridge.wire.WireStatus`):
    gaze_yaw_deg / gaze_pitch_deg (deg, -180..180, or null),
    gaze_source (iris | head | none), road_yaw_deg / road_pitch_deg (deg, -180..180), road_zone_learnt (bool),
    eyes_off_road (bool or null = unknown), eyes_off_road_s, glance_away_window_s (s >= 0), distracted (bool),
    distraction_reason (long_glance | time_sharing when distracted, else null), fatigue_level (none | drowsy |
    microsleep | sleep), drowsy_reason (perclos | blink_duration | yawns or null), no_face_s (s >= 0),
    unobserved (bool), unresponsive_s (s >= 0), unresponsive (bool), awareness (0..1), warning_level (none |
    pre_alert | alert | critical), warning_reason (a code of bridge.wire.WARNING_REASONS when the
    level is above none, else null), yaw_from_neutral_deg / pitch_from_neutral_deg (head pose minus the driver's
    neutral pose, deg, -360..360, or null), neutral_calibrated (bool). A schema-1 message is accepted as before
    (flags and states None).

``control_state`` (controller -> anyone, key ``hmvfas/<vehicle>/control/state``)
    seq (step index), sim_time_s, wall_time_s, reaction_time_s (R used, or null in fail-safe), eta (0..1),
    a_driver_mps2, a_machine_mps2, a_applied_mps2, a_mps2 (actual), speed_mps, lead_speed_mps, gap_m,
    desired_gap_m, e1_m, e2_mps,
    gains ({name: finite number}), mode ("normal" | "failsafe" | "mrm" | "held_stop"), reason (str or null),
    estimate_age_s (s or null), hazard (bool: the hazard flag of the minimum-risk manoeuvre),
    warning_level (the driver's warning level the step was given, or null = no driver condition).

Times: ``source_timestamp_s`` in [0, 1e10] s (a file position or a camera clock); ``wall_time_s`` and
``publish_time_s`` >= 0 here, and within ``clock_window_s`` of the receiver's own clock there
(:func:`check_times`, reason ``clock_window``: a far-future or long-past stamp is no estimate of now).

Validation (``decode_driver_state`` / ``decode_control_state``) checks, in order: payload size (<= 16 KiB),
UTF-8 JSON object, NaN/Infinity literals, schema version, kind, unknown or missing fields, types (bool is
never accepted as a number), finite numbers, ranges and enumerations (``out_of_range``), then the nested
objects of schema 2 the same way (their field names prefixed, e.g. ``states.awareness``) and the consistency of
reasons with their states (``bad_type``). Anything wrong raises :class:`MessageRejected`
with a short ``reason`` code used for counting; the receiver counts, logs and drops it.

A decoded message holds the wire's own types (bridge/wire.py), never the vision package's: the controller
process that decodes it does not import ``dms``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bridge.errors import BridgeError
from bridge.wire import (
    DISTRACTION_REASONS,
    DROWSY_REASONS,
    FATIGUE_LEVELS,
    GAZE_SOURCES,
    WARNING_LEVELS,
    WARNING_REASONS,
    EstimateRecord,
    WireFlags,
    WireStatus,
)
from control.types import MODES, WarningLevel

SCHEMA_VERSION = 1  # control_state, and the oldest driver_state still accepted
DRIVER_STATE_SCHEMAS = (1, 2)  # the driver_state schemas a controller accepts
DRIVER_STATE_SCHEMA = 2  # the one the vision side publishes by default (bridge.settings: driver_state_schema)
MAX_PAYLOAD_BYTES = 16 * 1024
MAX_FEATURES = 64
MAX_TEXT_CHARS = 200
MAX_REACTION_TIME_S = 10.0
MAX_SOURCE_TIME_S = 1e10  # largest source_timestamp_s accepted (a camera clock in epoch seconds fits), s
CLOCK_WINDOW_S = 10.0  # default largest |wall_time_s - receiver clock| (bridge.settings: clock_window_s), s
_NAME_RE = re.compile(r"[A-Za-z0-9_.\-]{1,64}")

# rejection reason codes (the keys of RejectCounter.counts)
REASONS = (
    "oversized",
    "not_json",
    "not_object",
    "non_finite",
    "wrong_version",
    "wrong_kind",
    "missing_field",
    "unknown_field",
    "bad_type",
    "out_of_range",
    "vehicle_mismatch",
    "clock_window",
)


class MessageRejected(BridgeError):
    """A received payload failed validation; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class DriverStateMsg:
    """A validated ``driver_state`` message."""

    vehicle: str
    source_id: str
    seq: int
    frame_index: int
    source_timestamp_s: float
    wall_time_s: float
    publish_time_s: float
    face_present: bool
    reaction_time_s: float | None
    unknown_reason: str | None
    confidence: float
    features: Mapping[str, float] = field(default_factory=dict)
    schema: int = SCHEMA_VERSION  # the driver_state schema it arrived in (1 or 2)
    flags: WireFlags | None = None  # schema 2 (None in schema 1)
    states: WireStatus | None = None  # schema 2, None in schema 1 or when the producer computed none


@dataclass(frozen=True)
class ControlStateMsg:
    """A validated ``control_state`` message (one controller step)."""

    vehicle: str
    seq: int
    sim_time_s: float
    wall_time_s: float
    reaction_time_s: float | None
    eta: float
    a_driver_mps2: float
    a_machine_mps2: float
    a_applied_mps2: float
    a_mps2: float  # actual acceleration (actuator state)
    speed_mps: float
    lead_speed_mps: float
    gap_m: float
    desired_gap_m: float  # s0 + T v
    e1_m: float
    e2_mps: float
    gains: Mapping[str, float]
    mode: str
    reason: str | None
    estimate_age_s: float | None
    hazard: bool = False  # hazard flag (minimum-risk manoeuvre and the held stop after it)
    warning_level: WarningLevel | None = None  # the driver's warning level given to this step (None: no condition)


@dataclass
class RejectCounter:
    """Counts of accepted and rejected payloads, by rejection reason (owned by one receiver), and of the
    accepted ones by schema."""

    accepted: int = 0
    counts: dict[str, int] = field(default_factory=lambda: {r: 0 for r in REASONS})
    by_schema: dict[int, int] = field(default_factory=lambda: dict.fromkeys(DRIVER_STATE_SCHEMAS, 0))

    def accept(self, schema: int) -> None:
        self.accepted += 1
        self.by_schema[schema] = self.by_schema.get(schema, 0) + 1

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    def add(self, reason: str) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1

    def summary(self) -> str:
        parts = [f"{k}={v}" for k, v in self.counts.items() if v]
        detail = f" ({', '.join(parts)})" if parts else ""
        return f"accepted={self.accepted} rejected={self.rejected}{detail}"


# ----------------------------------------------------------------------------------------------- encoding


def _finite(name: str, x: float) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise BridgeError(f"cannot encode {name}={x}: not a finite number")
    return x


def _dumps(obj: Mapping[str, Any]) -> bytes:
    data = json.dumps(obj, allow_nan=False, separators=(",", ":")).encode("utf-8")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise BridgeError(f"message of {len(data)} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte limit")
    return data


def _clip_text(text: str | None) -> str | None:
    return None if text is None else str(text)[:MAX_TEXT_CHARS]


def _finite_map(name: str, values: Mapping[str, float]) -> dict[str, float]:
    """Finite entries only (a NaN feature is left out rather than sent), at most MAX_FEATURES."""
    out: dict[str, float] = {}
    for k, v in values.items():
        if len(out) >= MAX_FEATURES:
            break
        if isinstance(k, str) and _NAME_RE.fullmatch(k) and _is_number(v) and math.isfinite(float(v)):
            out[k] = float(v)
    return out


def encode_driver_state(
    state: EstimateRecord,
    vehicle: str,
    publish_time_s: float,
    seq: int | None = None,
    source_id: str = "local",
    schema: int = DRIVER_STATE_SCHEMA,
) -> bytes:
    """Serialise one estimate (a ``dms.types.DriverState``; raises BridgeError on a non-finite R, timestamp or
    confidence, or driver states the receiver would reject).

    ``seq`` is the publisher's message counter (default: the state's own sequence); the state's sequence is
    sent as ``frame_index``. ``schema`` 2 (the default) adds the state's ``flags`` and ``status`` (null where
    None); 1 leaves them out, for a controller that only knows schema 1.
    """
    if schema not in DRIVER_STATE_SCHEMAS:
        raise BridgeError(f"cannot encode driver_state schema {schema}: one of {DRIVER_STATE_SCHEMAS}")
    r = state.reaction_time_s
    reason = state.unknown_reason
    if r is not None:
        r = _finite("reaction_time_s", r)
        if not 0.0 <= r <= MAX_REACTION_TIME_S:
            raise BridgeError(f"cannot encode reaction_time_s={r}: outside [0, {MAX_REACTION_TIME_S}] s")
        reason = None
    elif not reason:
        reason = "unknown"
    conf = min(max(_finite("confidence", state.confidence), 0.0), 1.0)
    times = {
        "source_timestamp_s": _finite("source_timestamp_s", state.source_timestamp_s),
        "wall_time_s": _finite("wall_time_s", state.wall_time_s),
        "publish_time_s": _finite("publish_time_s", publish_time_s),
    }
    for name, t in times.items():
        lo, hi = _DRIVER_FIELDS[name][2] or (-math.inf, math.inf)
        if not lo <= t <= hi:
            raise BridgeError(f"cannot encode {name}={t}: outside [{lo}, {hi}] s")
    obj: dict[str, Any] = {
        "schema": schema,
        "kind": "driver_state",
        "vehicle": vehicle,
        "source_id": source_id,
        "seq": int(state.sequence if seq is None else seq),
        "frame_index": int(state.sequence),
        **times,
        "face_present": bool(state.face_present),
        "reaction_time_s": r,
        "unknown_reason": _clip_text(reason),
        "confidence": conf,
        "features": _finite_map("features", state.features),
    }
    if schema >= 2:
        obj["flags"] = None if state.flags is None else _encode_object("flags", state.flags, _FLAG_FIELDS)
        obj["states"] = None if state.status is None else _encode_object("states", state.status, _STATE_FIELDS)
    return _dumps(obj)


def _encode_object(name: str, record: object, specs: Mapping[str, _Spec]) -> dict[str, Any]:
    """The ``specs`` fields of a frozen record as a JSON object, checked as the receiver will check them."""
    values = vars(record)  # a frozen dataclass's fields (dataclasses.asdict deep-copies: 5x slower)
    obj = {f: values[f] for f in specs}
    try:
        checked = _check_fields(obj, specs, f"{name}.")
        if specs is _STATE_FIELDS:
            _driver_status(checked, 0.0)
    except MessageRejected as exc:
        raise BridgeError(f"cannot encode {exc}") from None
    return obj


def encode_control_state(msg: ControlStateMsg) -> bytes:
    """Serialise one controller step (raises BridgeError on a non-finite number)."""
    obj: dict[str, Any] = {"schema": SCHEMA_VERSION, "kind": "control_state"}
    for name, spec in _CONTROL_FIELDS.items():
        value = getattr(msg, name)
        if spec[0] == "number" and value is not None:
            value = _finite(name, value)
        elif spec[0] == "numbers":
            value = _finite_map(name, value)
        elif spec[0] == "text":
            value = _clip_text(value)
        obj[name] = value
    return _dumps(obj)


# ----------------------------------------------------------------------------------------------- decoding

# field name -> (type, nullable, (lo, hi) range or None)
_Spec = tuple[str, bool, tuple[float, float] | None]
_DRIVER_FIELDS: dict[str, _Spec] = {
    "vehicle": ("vehicle", False, None),
    "source_id": ("vehicle", False, None),  # same character set as a vehicle id
    "seq": ("int", False, (0, 2**63 - 1)),
    "frame_index": ("int", False, (0, 2**63 - 1)),
    "source_timestamp_s": ("number", False, (0.0, MAX_SOURCE_TIME_S)),
    "wall_time_s": ("number", False, (0.0, math.inf)),
    "publish_time_s": ("number", False, (0.0, math.inf)),
    "face_present": ("bool", False, None),
    "reaction_time_s": ("number", True, (0.0, MAX_REACTION_TIME_S)),
    "unknown_reason": ("text", True, None),
    "confidence": ("number", False, (0.0, 1.0)),
    "features": ("numbers", False, None),
}
_FLAG_FIELDS: dict[str, _Spec] = {
    "eye_closed": ("bool", False, None),
    "blink_active": ("bool", False, None),
    "yawn_active": ("bool", False, None),
    "long_closure_active": ("bool", False, None),
    "looking_away": ("bool", False, None),
    "calibrated": ("bool", False, None),
}
_ANGLE_DEG = (-180.0, 180.0)
_DURATION_S = (0.0, math.inf)
# every field of bridge.wire.WireStatus (= dms.state.driver_states.DriverStatus) but timestamp_s (= the
# message's source_timestamp_s)
_STATE_FIELDS: dict[str, _Spec] = {
    "gaze_yaw_deg": ("number", True, _ANGLE_DEG),
    "gaze_pitch_deg": ("number", True, _ANGLE_DEG),
    "gaze_source": ("enum", False, None),
    "road_yaw_deg": ("number", False, _ANGLE_DEG),
    "road_pitch_deg": ("number", False, _ANGLE_DEG),
    "road_zone_learnt": ("bool", False, None),
    "eyes_off_road": ("bool", True, None),
    "eyes_off_road_s": ("number", False, _DURATION_S),
    "glance_away_window_s": ("number", False, _DURATION_S),
    "distracted": ("bool", False, None),
    "distraction_reason": ("enum", True, None),
    "fatigue_level": ("enum", False, None),
    "drowsy_reason": ("enum", True, None),
    "no_face_s": ("number", False, _DURATION_S),
    "unobserved": ("bool", False, None),
    "unresponsive_s": ("number", False, _DURATION_S),
    "unresponsive": ("bool", False, None),
    "awareness": ("number", False, (0.0, 1.0)),
    "warning_level": ("enum", False, None),
    "warning_reason": ("enum", True, None),
    "yaw_from_neutral_deg": ("number", True, (-360.0, 360.0)),
    "pitch_from_neutral_deg": ("number", True, (-360.0, 360.0)),
    "neutral_calibrated": ("bool", False, None),
}
# the values an "enum" field may take (by field name)
_ENUMS: dict[str, tuple[str, ...]] = {
    "gaze_source": GAZE_SOURCES,
    "distraction_reason": DISTRACTION_REASONS,
    "fatigue_level": FATIGUE_LEVELS,
    "drowsy_reason": DROWSY_REASONS,
    "warning_level": WARNING_LEVELS,
    "warning_reason": WARNING_REASONS,
}
_DRIVER_FIELDS_2: dict[str, _Spec] = {
    **_DRIVER_FIELDS,
    "flags": ("flags", True, None),
    "states": ("states", True, None),
}
_CONTROL_FIELDS: dict[str, _Spec] = {
    "vehicle": ("vehicle", False, None),
    "seq": ("int", False, (0, 2**63 - 1)),
    "sim_time_s": ("number", False, (0.0, math.inf)),
    "wall_time_s": ("number", False, (0.0, math.inf)),
    "reaction_time_s": ("number", True, (0.0, MAX_REACTION_TIME_S)),
    "eta": ("number", False, (0.0, 1.0)),
    "a_driver_mps2": ("number", False, None),
    "a_machine_mps2": ("number", False, None),
    "a_applied_mps2": ("number", False, None),
    "a_mps2": ("number", False, None),
    "speed_mps": ("number", False, None),
    "lead_speed_mps": ("number", False, None),
    "gap_m": ("number", False, None),
    "desired_gap_m": ("number", False, None),
    "e1_m": ("number", False, None),
    "e2_mps": ("number", False, None),
    "gains": ("numbers", False, None),
    "mode": ("mode", False, None),
    "reason": ("text", True, None),
    "estimate_age_s": ("number", True, (0.0, math.inf)),
    "hazard": ("bool", False, None),
    "warning_level": ("enum", True, None),
}


def _reject_constant(token: str) -> float:
    raise MessageRejected("non_finite", f"JSON literal {token} is not allowed")


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_field(name: str, value: Any, spec: _Spec, prefix: str = "") -> Any:
    kind, nullable, bounds = spec
    key, name = name, prefix + name
    if value is None:
        if nullable:
            return None
        raise MessageRejected("bad_type", f"{name} must not be null")
    if kind in ("number", "int"):
        if not _is_number(value) or (kind == "int" and not isinstance(value, int)):
            what = "an integer" if kind == "int" else "a number"
            raise MessageRejected("bad_type", f"{name} must be {what}")
        if kind == "number":
            value = float(value)
            if not math.isfinite(value):
                raise MessageRejected("non_finite", f"{name} is not finite")
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise MessageRejected("out_of_range", f"{name}={value} outside [{bounds[0]}, {bounds[1]}]")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise MessageRejected("bad_type", f"{name} must be true or false")
        return value
    if kind in ("text", "vehicle", "mode"):
        if not isinstance(value, str):
            raise MessageRejected("bad_type", f"{name} must be a string")
        if kind == "text" and len(value) > MAX_TEXT_CHARS:
            raise MessageRejected("out_of_range", f"{name} longer than {MAX_TEXT_CHARS} characters")
        if kind == "vehicle" and not _NAME_RE.fullmatch(value):
            raise MessageRejected("bad_type", f"{name} is not a valid vehicle id")
        if kind == "mode" and value not in MODES:
            raise MessageRejected("out_of_range", f"{name}={value!r} not one of {MODES}")
        return value
    if kind == "enum":
        if not isinstance(value, str):
            raise MessageRejected("bad_type", f"{name} must be a string")
        if value not in _ENUMS[key]:
            raise MessageRejected("out_of_range", f"{name}={value[:40]!r} not one of {_ENUMS[key]}")
        return value
    if kind in ("flags", "states"):
        if not isinstance(value, dict):
            raise MessageRejected("bad_type", f"{name} must be an object or null")
        return _check_fields(value, _FLAG_FIELDS if kind == "flags" else _STATE_FIELDS, f"{name}.")
    # "numbers": {name: finite number}
    if not isinstance(value, dict):
        raise MessageRejected("bad_type", f"{name} must be an object")
    if len(value) > MAX_FEATURES:
        raise MessageRejected("out_of_range", f"{name} has more than {MAX_FEATURES} entries")
    out: dict[str, float] = {}
    for k, v in value.items():
        if not _NAME_RE.fullmatch(k):
            raise MessageRejected("bad_type", f"{name} key {k[:40]!r} is not a valid name")
        if not _is_number(v):
            raise MessageRejected("bad_type", f"{name}.{k} must be a number")
        if not math.isfinite(float(v)):
            raise MessageRejected("non_finite", f"{name}.{k} is not finite")
        out[k] = float(v)
    return out


def _check_fields(obj: Mapping[str, Any], fields: Mapping[str, _Spec], prefix: str = "") -> dict[str, Any]:
    """No unknown or missing field, then each field by its spec (names in errors carry ``prefix``)."""
    extra = set(obj) - set(fields) - ({"schema", "kind"} if not prefix else set())
    if extra:
        raise MessageRejected("unknown_field", ", ".join(prefix + str(k) for k in sorted(extra))[:80])
    missing = [prefix + f for f in fields if f not in obj]
    if missing:
        raise MessageRejected("missing_field", ", ".join(missing))
    return {name: _check_field(name, obj[name], spec, prefix) for name, spec in fields.items()}


def _parse(payload: bytes, kind: str, versions: tuple[int, ...]) -> tuple[int, dict[str, Any]]:
    """(schema version, JSON object) of a payload of the given kind in one of ``versions``."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageRejected("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        obj = json.loads(payload.decode("utf-8"), parse_constant=_reject_constant)
    except MessageRejected:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise MessageRejected("not_json", str(exc)[:80]) from None
    if not isinstance(obj, dict):
        raise MessageRejected("not_object", f"top level is {type(obj).__name__}")
    version = obj.get("schema")
    if not isinstance(version, int) or isinstance(version, bool) or version not in versions:
        expected = " or ".join(map(str, versions))
        raise MessageRejected("wrong_version", f"schema {version!r}, expected {expected}")
    if obj.get("kind") != kind:
        raise MessageRejected("wrong_kind", f"kind {obj.get('kind')!r}, expected {kind!r}")
    return version, obj


def _decode(obj: Mapping[str, Any], fields: Mapping[str, _Spec], vehicle: str | None) -> dict[str, Any]:
    out = _check_fields(obj, fields)
    if vehicle is not None and out["vehicle"] != vehicle:
        raise MessageRejected("vehicle_mismatch", f"vehicle {out['vehicle']!r}, expected {vehicle!r}")
    return out


def _driver_status(d: Mapping[str, Any], timestamp_s: float) -> WireStatus:
    """The validated ``states`` object as a :class:`WireStatus`; its reasons must match its states."""
    if d["distracted"] != (d["distraction_reason"] is not None):
        raise MessageRejected("bad_type", "states.distraction_reason must be given exactly when distracted")
    if (d["warning_level"] == "none") != (d["warning_reason"] is None):
        raise MessageRejected("bad_type", "states.warning_reason must be given exactly above level none")
    return WireStatus(timestamp_s=timestamp_s, **d)


def decode_driver_state(payload: bytes, vehicle: str | None = None) -> DriverStateMsg:
    """Validate and decode a ``driver_state`` payload (schema 1 or 2); raise MessageRejected when anything is
    wrong."""
    version, obj = _parse(payload, "driver_state", DRIVER_STATE_SCHEMAS)
    d = _decode(obj, _DRIVER_FIELDS if version == 1 else _DRIVER_FIELDS_2, vehicle)
    if d["reaction_time_s"] is None and not d["unknown_reason"]:
        raise MessageRejected("missing_field", "unknown_reason is required when reaction_time_s is null")
    if d["reaction_time_s"] is not None and d["unknown_reason"] is not None:
        raise MessageRejected("bad_type", "unknown_reason must be null when reaction_time_s is given")
    flags = d.pop("flags", None)
    states = d.pop("states", None)
    return DriverStateMsg(
        **d,
        schema=version,
        flags=None if flags is None else WireFlags(**flags),
        states=None if states is None else _driver_status(states, d["source_timestamp_s"]),
    )


def check_times(msg: DriverStateMsg, now_wall_s: float, window_s: float = CLOCK_WINDOW_S) -> None:
    """MessageRejected (``clock_window``) when ``msg.wall_time_s`` or ``msg.publish_time_s`` differs from the
    receiver's clock ``now_wall_s`` (``time.time()``) by more than ``window_s``."""
    for name, t in (("wall_time_s", msg.wall_time_s), ("publish_time_s", msg.publish_time_s)):
        if abs(t - now_wall_s) > window_s:
            raise MessageRejected(
                "clock_window", f"{name}={t:.3f} is {t - now_wall_s:+.3f} s from this clock (window {window_s:g} s)"
            )


def decode_control_state(payload: bytes, vehicle: str | None = None) -> ControlStateMsg:
    """Validate and decode a ``control_state`` payload; raise MessageRejected when anything is wrong."""
    _, obj = _parse(payload, "control_state", (SCHEMA_VERSION,))
    return ControlStateMsg(**_decode(obj, _CONTROL_FIELDS, vehicle))
