"""Message schema: round trips, and every kind of bad payload rejected with its reason (never raised past)."""

from __future__ import annotations

import json
import math
import typing
from dataclasses import fields, replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import keys
from bridge.errors import BridgeError
from bridge.receiver import DriverStateReceiver
from bridge.schema import (
    DRIVER_STATE_SCHEMA,
    DRIVER_STATE_SCHEMAS,
    MAX_PAYLOAD_BYTES,
    ControlStateMsg,
    DriverStateMsg,
    MessageRejected,
    check_times,
    decode_control_state,
    decode_driver_state,
    encode_control_state,
    encode_driver_state,
)
from bridge.wire import WireFlags, WireStatus
from dms.state.driver_states import DriverStatus
from dms.types import DriverState, FrameFlags


def _state(**kw: object) -> DriverState:
    base: dict[str, object] = dict(
        sequence=7,
        source_timestamp_s=1.25,
        wall_time_s=1.7e9,
        face_present=True,
        reaction_time_s=1.2,
        confidence=0.8,
        features={"perclos": 0.12, "efv": 0.3},
    )
    base.update(kw)
    return DriverState(**base)  # type: ignore[arg-type]


def _as_vision_state(msg: DriverStateMsg) -> DriverState:
    """A decoded message back as the vision side's record (the round trip the tests check)."""
    return DriverState(
        sequence=msg.frame_index,
        source_timestamp_s=msg.source_timestamp_s,
        wall_time_s=msg.wall_time_s,
        face_present=msg.face_present,
        reaction_time_s=msg.reaction_time_s,
        confidence=msg.confidence,
        unknown_reason=msg.unknown_reason,
        features=dict(msg.features),
        flags=None if msg.flags is None else FrameFlags(**vars(msg.flags)),
        status=None if msg.states is None else DriverStatus(**vars(msg.states)),
    )


def _good() -> dict[str, object]:
    return json.loads(encode_driver_state(_state(), "ego", publish_time_s=1.7e9 + 0.001))


def _bytes(obj: object) -> bytes:
    return json.dumps(obj).encode()


def test_keys_layout_and_vehicle_validation() -> None:
    assert keys.driver_state("car-1") == "hmvfas/car-1/driver/state"
    assert keys.driver_alive("car-1") == "hmvfas/car-1/driver/alive"
    assert keys.control_state("car-1") == "hmvfas/car-1/control/state"
    for bad in ("", "a/b", "a*", "x" * 65, "ü"):
        with pytest.raises(BridgeError):
            keys.driver_state(bad)


def test_driver_state_round_trip() -> None:
    s = _state()
    msg = decode_driver_state(encode_driver_state(s, "ego", publish_time_s=123.5), "ego")
    assert msg.publish_time_s == 123.5
    assert _as_vision_state(msg) == s


def test_unknown_estimate_round_trip_keeps_reason() -> None:
    s = _state(reaction_time_s=None, unknown_reason="no face", face_present=False, confidence=0.0)
    msg = decode_driver_state(encode_driver_state(s, "ego", publish_time_s=1.0))
    assert msg.reaction_time_s is None and msg.unknown_reason == "no face"


def test_encoder_refuses_nan_and_drops_nan_features() -> None:
    with pytest.raises(BridgeError):
        encode_driver_state(_state(reaction_time_s=math.nan), "ego", 1.0)
    msg = decode_driver_state(encode_driver_state(_state(features={"a": math.nan, "b": 2.0}), "ego", 1.0))
    assert dict(msg.features) == {"b": 2.0}


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"x" * (MAX_PAYLOAD_BYTES + 1), "oversized"),
        (b"{not json", "not_json"),
        (b"\xff\xfe", "not_json"),
        (b"[1, 2]", "not_object"),
        (b'{"schema": 1, "reaction_time_s": NaN}', "non_finite"),
        (b'{"schema": 1, "reaction_time_s": Infinity}', "non_finite"),
    ],
)
def test_raw_payloads_rejected(payload: bytes, reason: str) -> None:
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(payload)
    assert info.value.reason == reason


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"schema": max(DRIVER_STATE_SCHEMAS) + 1}, "wrong_version"),
        ({"schema": 0}, "wrong_version"),
        ({"schema": "1"}, "wrong_version"),
        ({"schema": True}, "wrong_version"),
        ({"kind": "control_state"}, "wrong_kind"),
        ({"extra": 1}, "unknown_field"),
        ({"seq": -1}, "out_of_range"),
        ({"seq": 1.5}, "bad_type"),
        ({"seq": True}, "bad_type"),
        ({"reaction_time_s": "1.2"}, "bad_type"),
        ({"reaction_time_s": 1e999}, "non_finite"),  # json reads 1e999 as inf
        ({"reaction_time_s": 11.0}, "out_of_range"),
        ({"reaction_time_s": -0.1}, "out_of_range"),
        ({"confidence": 1.5}, "out_of_range"),
        ({"face_present": 1}, "bad_type"),
        ({"features": {"perclos": "high"}}, "bad_type"),
        ({"features": {"perclos": 1e999}}, "non_finite"),
        ({"features": [1, 2]}, "bad_type"),
        ({"vehicle": "other"}, "vehicle_mismatch"),
        ({"reaction_time_s": None, "unknown_reason": None}, "missing_field"),
        ({"unknown_reason": "x"}, "bad_type"),  # a reason with a known R is contradictory
    ],
)
def test_field_errors_rejected(change: dict[str, object], reason: str) -> None:
    obj = _good()
    obj.update(change)
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes(obj), "ego")
    assert info.value.reason == reason


def test_missing_field_rejected() -> None:
    obj = _good()
    del obj["confidence"]
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes(obj))
    assert info.value.reason == "missing_field"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
def test_receiver_never_raises_on_arbitrary_bytes(payload: bytes) -> None:
    rx = DriverStateReceiver("ego", clock_window_s=math.inf)
    rx.handle_payload(payload)
    stats = rx.stats()
    assert stats["accepted"] + stats["rejected"] == 1


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(sorted(_good())),
        st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
        max_size=6,
    )
)
def test_receiver_never_raises_on_mutated_fields(change: dict[str, object]) -> None:
    obj = _good()
    obj.update(change)
    rx = DriverStateReceiver("ego", clock_window_s=math.inf)
    msg = rx.handle_payload(json.dumps(obj).encode())
    if msg is not None:  # whatever got through is fully valid
        assert msg.reaction_time_s is None or 0.0 <= msg.reaction_time_s <= 10.0
        assert 0.0 <= msg.confidence <= 1.0 and math.isfinite(msg.publish_time_s)


def test_receiver_counts_by_reason_and_keeps_last_valid() -> None:
    rx = DriverStateReceiver("ego", clock_window_s=math.inf)
    good = encode_driver_state(_state(sequence=0), "ego", 1.0)
    assert rx.handle_payload(good) is not None
    for bad in (
        b"{",
        b"x" * (MAX_PAYLOAD_BYTES + 5),
        _bytes({**_good(), "schema": 99}),
        b'{"schema": 1, "confidence": NaN}',
    ):
        assert rx.handle_payload(bad) is None
    st_ = rx.stats()
    assert st_["accepted"] == 1 and st_["rejected"] == 4
    assert st_["rejected_by_reason"] == {"not_json": 1, "oversized": 1, "wrong_version": 1, "non_finite": 1}
    snap = rx.snapshot()
    assert snap.latest is not None and snap.latest.seq == 0 and snap.latest.reaction_time_s == 1.2


def test_control_state_round_trip_and_mode_check() -> None:
    msg = ControlStateMsg(
        vehicle="ego",
        seq=3,
        sim_time_s=0.03,
        wall_time_s=5.0,
        reaction_time_s=None,
        eta=1.0,
        a_driver_mps2=0.1,
        a_machine_mps2=-0.2,
        a_applied_mps2=-0.2,
        a_mps2=-0.1,
        speed_mps=20.0,
        lead_speed_mps=20.0,
        gap_m=33.0,
        desired_gap_m=33.0,
        e1_m=0.0,
        e2_mps=0.0,
        gains={"xi0": 0.1},
        mode="failsafe",
        reason="estimate stale",
        estimate_age_s=0.6,
    )
    assert decode_control_state(encode_control_state(msg), "ego") == msg
    obj = json.loads(encode_control_state(msg))
    obj["mode"] = "turbo"
    with pytest.raises(MessageRejected) as info:
        decode_control_state(_bytes(obj))
    assert info.value.reason == "out_of_range"


# ----------------------------------------------------------------------------------------------- schema 2

FLAGS = FrameFlags(
    eye_closed=False,
    blink_active=True,
    yawn_active=False,
    long_closure_active=False,
    looking_away=True,
    calibrated=True,
)
STATUS = DriverStatus(
    timestamp_s=1.25,  # = the state's source_timestamp_s (the message sends it once)
    gaze_yaw_deg=31.5,
    gaze_pitch_deg=-4.25,
    gaze_source="iris",
    road_yaw_deg=2.0,
    road_pitch_deg=-6.5,
    road_zone_learnt=True,
    eyes_off_road=True,
    eyes_off_road_s=3.2,
    glance_away_window_s=7.5,
    distracted=True,
    distraction_reason="long_glance",
    fatigue_level="drowsy",
    drowsy_reason="yawns",
    no_face_s=0.0,
    unobserved=False,
    unresponsive_s=0.0,
    unresponsive=False,
    awareness=0.375,
    warning_level="alert",
    warning_reason="eyes_off_road",
)


def _good2() -> dict[str, object]:
    return json.loads(encode_driver_state(_state(flags=FLAGS, status=STATUS), "ego", publish_time_s=1.7e9))


def test_schema2_round_trip_carries_flags_and_driver_states() -> None:
    s = _state(flags=FLAGS, status=STATUS)
    payload = encode_driver_state(s, "ego", publish_time_s=123.5)
    obj = json.loads(payload)
    assert obj["schema"] == 2 == DRIVER_STATE_SCHEMA
    assert obj["states"]["warning_level"] == "alert" and obj["flags"]["looking_away"] is True
    assert "timestamp_s" not in obj["states"]  # sent once, as source_timestamp_s
    msg = decode_driver_state(payload, "ego")
    assert msg.schema == 2 and msg.flags == WireFlags(**vars(FLAGS)) and msg.states == WireStatus(**vars(STATUS))
    assert _as_vision_state(msg) == s


def test_schema2_nulls_and_schema1_encoding() -> None:
    none = decode_driver_state(encode_driver_state(_state(), "ego", 1.0))
    assert none.schema == 2 and none.flags is None and none.states is None
    old = encode_driver_state(_state(flags=FLAGS, status=STATUS), "ego", 1.0, schema=1)
    obj = json.loads(old)
    assert obj["schema"] == 1 and "states" not in obj and "flags" not in obj
    msg = decode_driver_state(old)
    assert msg.schema == 1 and msg.states is None and _as_vision_state(msg) == _state()
    # schema 1 has no flags/states fields: sending them is an unknown field, leaving them out in 2 a missing one
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes({**_good2(), "schema": 1}))
    assert info.value.reason == "unknown_field"
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes({**obj, "schema": 2}))
    assert info.value.reason == "missing_field" and "flags" in info.value.detail
    with pytest.raises(BridgeError):
        encode_driver_state(_state(), "ego", 1.0, schema=3)


@pytest.mark.parametrize(
    ("path", "value", "reason"),
    [
        ("states", [1], "bad_type"),
        ("flags", "yes", "bad_type"),
        ("states.awareness", 1.5, "out_of_range"),
        ("states.awareness", -0.01, "out_of_range"),
        ("states.awareness", "high", "bad_type"),
        ("states.awareness", None, "bad_type"),
        ("states.awareness", 1e999, "non_finite"),
        ("states.warning_level", "panic", "out_of_range"),
        ("states.warning_level", 2, "bad_type"),
        ("states.fatigue_level", "tired", "out_of_range"),
        ("states.warning_reason", "bored", "out_of_range"),
        ("states.distraction_reason", "phone", "out_of_range"),
        ("states.drowsy_reason", "coffee", "out_of_range"),
        ("states.gaze_source", "eyes", "out_of_range"),
        ("states.distracted", 1, "bad_type"),
        ("states.unresponsive", None, "bad_type"),
        ("states.eyes_off_road", "no", "bad_type"),
        ("states.eyes_off_road_s", -1.0, "out_of_range"),
        ("states.unresponsive_s", True, "bad_type"),
        ("states.gaze_yaw_deg", 181.0, "out_of_range"),
        ("states.road_pitch_deg", None, "bad_type"),
        ("states.timestamp_s", 1.25, "unknown_field"),
        ("states.mood", "ok", "unknown_field"),
        ("flags.eye_closed", 0, "bad_type"),
        ("flags.sneezing", True, "unknown_field"),
        # contradictions: a reason without its state, a state without its reason
        ("states.distraction_reason", None, "bad_type"),
        ("states.warning_reason", None, "bad_type"),
    ],
)
def test_schema2_field_errors_rejected(path: str, value: object, reason: str) -> None:
    obj = _good2()
    parts = path.split(".")
    target = obj if len(parts) == 1 else obj[parts[0]]
    assert isinstance(target, dict)
    target[parts[-1]] = value
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes(obj), "ego")
    assert info.value.reason == reason
    if len(parts) == 2 and reason != "non_finite":  # (json.dumps writes inf as the literal Infinity)
        assert path in str(info.value)  # the error names the nested field


@pytest.mark.parametrize("field", ["awareness", "warning_level", "flags"])
def test_schema2_missing_nested_field_rejected(field: str) -> None:
    obj = _good2()
    if field == "flags":
        del obj["flags"]
    else:
        states = obj["states"]
        assert isinstance(states, dict)
        del states[field]
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes(obj), "ego")
    assert info.value.reason == "missing_field"


def test_encoder_refuses_driver_states_the_receiver_would_reject() -> None:
    for bad in (
        replace(STATUS, awareness=1.2),
        replace(STATUS, awareness=math.nan),
        replace(STATUS, warning_level="panic"),
        replace(STATUS, distraction_reason=None),
    ):
        with pytest.raises(BridgeError, match="cannot encode"):
            encode_driver_state(_state(status=bad), "ego", 1.0)


def test_receiver_accepts_and_counts_both_schemas() -> None:
    rx = DriverStateReceiver("ego", clock_window_s=math.inf)
    for k in range(3):
        assert rx.handle_payload(encode_driver_state(_state(sequence=k), "ego", 1.0, seq=k, schema=1)) is not None
    for k in range(3, 5):
        s2 = _state(sequence=k, flags=FLAGS, status=STATUS)
        assert rx.handle_payload(encode_driver_state(s2, "ego", 1.0, seq=k)) is not None
    bad = _good2()
    states = bad["states"]
    assert isinstance(states, dict)
    states["warning_level"] = "panic"
    assert rx.handle_payload(_bytes(bad)) is None
    stats = rx.stats()
    assert stats["accepted"] == 5 and stats["accepted_by_schema"] == {"1": 3, "2": 2}
    assert stats["rejected_by_reason"] == {"out_of_range": 1}
    latest = rx.snapshot().latest
    assert latest is not None and latest.seq == 4 and latest.states == WireStatus(**vars(STATUS))


def test_wire_vocabulary_matches_both_packages() -> None:
    """The levels the wire accepts are those of dms (the producer) and of control (the consumer)."""
    from control import types as ct
    from dms.state import awareness, driver_states

    assert ct.WARNING_LEVELS == awareness.WARNING_LEVELS
    assert ct.FATIGUE_LEVELS == driver_states.FATIGUE_LEVELS
    states = _good2()["states"]
    assert isinstance(states, dict)
    assert {f.name for f in fields(DriverStatus)} - {"timestamp_s"} == set(states)


def test_wire_types_are_the_vision_records_field_by_field() -> None:
    """bridge.wire copies the vision side's records and vocabularies (so the controller needs no dms): same
    fields in the same order, same enumerations."""
    from bridge import wire
    from dms import gaze
    from dms.state import awareness, driver_states

    assert [f.name for f in fields(WireStatus)] == [f.name for f in fields(DriverStatus)]
    assert [f.name for f in fields(WireFlags)] == [f.name for f in fields(FrameFlags)]
    assert wire.WARNING_REASONS == driver_states.WARNING_REASONS
    assert wire.FATIGUE_LEVELS == driver_states.FATIGUE_LEVELS
    assert wire.WARNING_LEVELS == awareness.WARNING_LEVELS
    assert wire.GAZE_SOURCES == typing.get_args(gaze.GazeSource)


@pytest.mark.parametrize(
    ("field", "value"),
    [("wall_time_s", -5.0), ("publish_time_s", -5.0), ("source_timestamp_s", -1e9), ("source_timestamp_s", 1e15)],
)
def test_impossible_times_are_out_of_range(field: str, value: float) -> None:
    obj = _good()
    obj[field] = value
    with pytest.raises(MessageRejected) as info:
        decode_driver_state(_bytes(obj))
    assert info.value.reason == "out_of_range" and field in str(info.value)
    state = _state(**({field: value} if field != "publish_time_s" else {}))
    with pytest.raises(BridgeError, match="cannot encode"):
        encode_driver_state(state, "ego", value if field == "publish_time_s" else 1.7e9)


def test_times_outside_the_clock_window_are_rejected_and_counted() -> None:
    now = 1.7e9 + 100.0
    rx = DriverStateReceiver("ego", wall_clock=lambda: now, clock_window_s=10.0)
    inside = _state(sequence=0, wall_time_s=now - 9.9)
    assert rx.handle_payload(encode_driver_state(inside, "ego", now + 9.9, seq=0)) is not None
    for k, (wall, publish) in enumerate([(4e9, now), (now, 4e9), (now - 10.1, now), (now, now + 10.1)], start=1):
        assert (
            rx.handle_payload(encode_driver_state(_state(sequence=k, wall_time_s=wall), "ego", publish, seq=k)) is None
        )
    stats = rx.stats()
    assert stats["rejected_by_reason"] == {"clock_window": 4} and stats["accepted"] == 1
    with pytest.raises(MessageRejected, match=r"wall_time_s=4000000000.000 is \+2299999900.000 s from this clock"):
        check_times(decode_driver_state(encode_driver_state(_state(wall_time_s=4e9), "ego", now)), now, 10.0)
