"""Driver states on synthetic streams with hand-computed timelines (dms.state.driver_states).

Frames at 32 frames/s (1/32 s is exact in binary, so the expected times are exact). The driver looks at the road
(gaze 0, 0) for the first 2 s, which learns the road zone, then does what each test says.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest

from dms.errors import DmsError
from dms.gaze import NO_GAZE, Gaze
from dms.state.attention import NeutralPoseLearner
from dms.state.driver_states import DriverStatesTracker, DriverStatus, StateEvent
from dms.state.events import DriverEvent
from dms.state.states_config import DriverStatesConfig

FPS = 32.0
DT = 1.0 / FPS


@dataclass(frozen=True)
class Sample:
    """What the frame shows: gaze yaw (None = no face), eyes closed, the time they have been closed."""

    yaw_deg: float | None = 0.0
    closed: bool = False
    closed_s: float = 0.0
    long_closure: bool = False
    events: tuple[DriverEvent, ...] = ()
    perclos: float = 0.0
    covered_s: float = 0.0
    head_yaw_deg: float = 0.0


def run(
    script: Callable[[float], Sample], end_s: float, cfg: DriverStatesConfig | None = None
) -> tuple[list[DriverStatus], list[StateEvent]]:
    tracker = DriverStatesTracker(cfg)
    neutral = NeutralPoseLearner(tracker.cfg, tracker.max_gap_s)  # the temporal stage's part
    statuses: list[DriverStatus] = []
    events: list[StateEvent] = []
    k = 0
    while (t := k * DT) < end_s - 1e-12:
        s = script(t)
        face = s.yaw_deg is not None
        gaze = Gaze(s.yaw_deg or 0.0, 0.0, 0.0, 0.0, "iris") if face else NO_GAZE
        if face and s.closed:
            gaze = Gaze(s.head_yaw_deg, 0.0, 0.0, 0.0, "head")
        neutral.add(t, gaze, face and not s.closed)
        status, evs = tracker.update(
            t,
            k,
            valid=face,
            eye_closed=s.closed,
            eye_closed_s=s.closed_s,
            long_closure_active=s.long_closure,
            perclos=s.perclos,
            perclos_covered_s=s.covered_s,
            yawns_in_window=0,
            gaze=gaze,
            head_yaw_deg=s.head_yaw_deg if s.closed else (s.yaw_deg or 0.0),
            head_pitch_deg=0.0,
            new_events=list(s.events),
            neutral=neutral.neutral,
        )
        statuses.append(status)
        events.extend(evs)
        k += 1
    events.extend(tracker.finish())
    return statuses, events


def of_kind(events: list[StateEvent], kind: str) -> list[StateEvent]:
    return [e for e in events if e.kind == kind]


def at(statuses: list[DriverStatus], t: float) -> DriverStatus:
    return statuses[round(t * FPS)]


def test_a_3_5_s_glance_is_a_distraction_from_3_0_s_after_its_start_with_a_pre_alert() -> None:
    statuses, events = run(lambda t: Sample(40.0 if 5.0 <= t < 8.5 else 0.0), 14.0)
    (glance,) = of_kind(events, "glance_away")
    assert (glance.onset_s, glance.offset_s, glance.onset_frame, glance.last_frame) == (5.0, 8.5, 160, 271)
    (dist,) = of_kind(events, "distraction")
    assert (dist.onset_s, dist.offset_s, dist.reason) == (8.0, 8.5, "long_glance")
    assert not at(statuses, 8.0 - DT).distracted and at(statuses, 8.0).distracted
    assert at(statuses, 7.0).eyes_off_road_s == 2.0 and at(statuses, 4.0).eyes_off_road is False
    # awareness drains 1/11 per s from 1: 8/11 (pre-alert) exactly 3 s into the glance, 1 - 3.5/11 at its end
    assert at(statuses, 8.0).awareness == pytest.approx(8.0 / 11.0, abs=1e-12)
    assert at(statuses, 8.5).awareness == pytest.approx(1.0 - 3.5 / 11.0, abs=1e-12)
    assert at(statuses, 8.0 - DT).warning_level == "none" and at(statuses, 8.0).warning_level == "pre_alert"
    (warn,) = of_kind(events, "warning")
    assert (warn.onset_s, warn.level, warn.reason) == (8.0, "pre_alert", "eyes_off_road")
    # recovery db/dt = -(3.75 b + 1.25)/11 (b = 1 - a) from b0 = 3.5/11 until a > 8/11 + 0.1 (hysteresis):
    # b(t) = (b0 + 1/3) exp(-3.75 t / 11) - 1/3  ->  t = 11/3.75 ln((b0 + 1/3) / (b1 + 1/3))
    b0, b1 = 3.5 / 11.0, 1.0 - (8.0 / 11.0 + 0.1)
    t_rec = 11.0 / 3.75 * math.log((b0 + 1.0 / 3.0) / (b1 + 1.0 / 3.0))
    assert warn.offset_s == pytest.approx(8.5 + t_rec, abs=2 * DT)
    assert at(statuses, 13.9).awareness == 1.0 and at(statuses, 13.9).warning_level == "none"


def test_a_2_9_s_glance_is_no_distraction() -> None:
    statuses, events = run(lambda t: Sample(40.0 if 5.0 <= t < 7.9 else 0.0), 12.0)
    assert len(of_kind(events, "glance_away")) == 1
    assert not of_kind(events, "distraction") and not any(s.distracted for s in statuses)
    assert not of_kind(events, "warning")  # 1 - 2.9/11 = 0.736 > 8/11


def test_an_11_s_glance_escalates_to_alert_at_5_s_and_critical_at_11_s() -> None:
    statuses, events = run(lambda t: Sample(40.0 if 5.0 <= t < 16.5 else 0.0), 18.0)
    levels = [(e.onset_s, e.level, e.reason) for e in of_kind(events, "warning")]
    assert levels[:2] == [(8.0, "pre_alert", "eyes_off_road"), (10.0, "alert", "eyes_off_road")]
    assert levels[2][1:] == ("critical", "eyes_off_road") and levels[2][0] == pytest.approx(16.0, abs=DT)
    assert at(statuses, 16.4).awareness == 0.0


def test_repeated_2_s_glances_are_time_sharing_once_more_than_10_s_in_30_s() -> None:
    # glances of 2 s every 3 s from 5 s: after five of them 10.0 s (not more); the sixth counts once it is a
    # glance (>= 0.3 s: the first frame is 20 + 10/32 s), then 10.3125 s > 10 s
    statuses, events = run(lambda t: Sample(40.0 if t >= 5.0 and (t - 5.0) % 3.0 < 2.0 else 0.0), 22.0)
    assert [g.onset_s for g in of_kind(events, "glance_away")][:6] == [5.0, 8.0, 11.0, 14.0, 17.0, 20.0]
    dist = of_kind(events, "distraction")
    assert dist[0].onset_s == 20.0 + 10 * DT and dist[0].reason == "time_sharing"
    assert at(statuses, 19.5).glance_away_window_s == 10.0 and not at(statuses, 19.5).distracted
    assert at(statuses, 20.0 + 10 * DT).glance_away_window_s == 10.0 + 10 * DT


def test_short_saccades_are_no_glances() -> None:
    _, events = run(lambda t: Sample(40.0 if t >= 5.0 and (t - 5.0) % 1.0 < 0.25 else 0.0), 40.0)
    assert not of_kind(events, "glance_away") and not of_kind(events, "distraction")


def _closure(onset: float, length: float) -> Callable[[float], Sample]:
    """Eyes closed from ``onset`` for ``length`` s; the temporal stage's long closure (>= 0.5 s) and its event."""

    def script(t: float) -> Sample:
        if onset <= t < onset + length:
            return Sample(closed=True, closed_s=t - onset, long_closure=t - onset >= 0.5)
        if abs(t - (onset + length)) < 1e-9:
            ev = DriverEvent("long_closure", onset, t, t - onset, round(onset * FPS), round(t * FPS) - 1, 1.0)
            return Sample(events=(ev,))
        return Sample()

    return script


def test_a_0_75_s_closure_is_a_microsleep_with_a_pre_alert() -> None:
    statuses, events = run(_closure(4.0, 0.75), 8.0)
    (ms,) = of_kind(events, "microsleep")
    assert (ms.onset_s, ms.offset_s) == (4.0, 4.75)
    assert at(statuses, 4.25).fatigue_level == "none" and at(statuses, 4.5).fatigue_level == "microsleep"
    assert not of_kind(events, "sleep") and not of_kind(events, "unresponsive")
    (warn,) = of_kind(events, "warning")
    assert (warn.onset_s, warn.level, warn.reason) == (4.5, "pre_alert", "microsleep")
    # the floor ends with the closure at 4.75, but a level is held 1 s: it drops at 5.5
    assert warn.offset_s == 5.5


def test_a_4_s_closure_is_sleep_from_3_s_not_a_microsleep() -> None:
    statuses, events = run(_closure(4.0, 4.0), 12.0)
    (sl,) = of_kind(events, "sleep")
    assert (sl.onset_s, sl.offset_s) == (7.0, 8.0)
    assert not of_kind(events, "microsleep")
    assert at(statuses, 7.0 - DT).fatigue_level == "microsleep" and at(statuses, 7.0).fatigue_level == "sleep"
    assert at(statuses, 7.0).warning_level == "alert" and at(statuses, 7.0).warning_reason == "sleep"
    assert not of_kind(events, "unresponsive")  # 4 s < 6 s


def test_eyes_closed_without_head_movement_for_6_s_is_unresponsive_and_critical() -> None:
    statuses, events = run(_closure(4.0, 8.0), 14.0)
    (un,) = of_kind(events, "unresponsive")
    assert (un.onset_s, un.offset_s) == (10.0, 12.0)
    assert at(statuses, 10.0).warning_level == "critical" and at(statuses, 10.0).warning_reason == "unresponsive"
    assert at(statuses, 9.0).unresponsive_s == 5.0


def test_head_movement_with_closed_eyes_restarts_the_unresponsive_timer() -> None:
    def script(t: float) -> Sample:
        s = _closure(4.0, 8.0)(t)
        # a head turn at 8 s: 10 deg within one frame = 320 deg/s
        return Sample(**{**s.__dict__, "head_yaw_deg": 10.0 if t >= 8.0 else 0.0})

    statuses, events = run(script, 14.0)
    assert at(statuses, 8.0).unresponsive_s == 0.0 and at(statuses, 9.0).unresponsive_s == 1.0 - DT
    assert not of_kind(events, "unresponsive")


def test_a_1_6_s_covered_camera_is_unobserved_not_sleep_nor_unresponsive() -> None:
    statuses, events = run(lambda t: Sample(None if 5.0 <= t < 6.625 else 0.0), 9.0)
    (un,) = of_kind(events, "unobserved")
    assert (un.onset_s, un.offset_s) == (6.0, 6.625)  # from 1 s without a face to the first frame with one
    assert not of_kind(events, "sleep") and not of_kind(events, "unresponsive") and not of_kind(events, "warning")
    assert at(statuses, 6.5).no_face_s == 1.5 and at(statuses, 6.5).unresponsive_s == 1.5
    assert {s.awareness for s in statuses} == {1.0} and {s.fatigue_level for s in statuses} == {"none"}


def test_no_face_for_7_s_is_unresponsive_from_6_s() -> None:
    _, events = run(lambda t: Sample(None if t >= 3.0 else 0.0), 10.0 + DT)
    (un,) = of_kind(events, "unresponsive")
    assert un.onset_s == 9.0 and un.offset_s == 10.0 + DT  # closed by finish() at the last frame + 1 period


def test_drowsy_from_perclos_only_after_30_s_of_valid_time() -> None:
    statuses, events = run(lambda t: Sample(perclos=0.2, covered_s=t), 40.0)
    (dr,) = of_kind(events, "drowsy")
    assert dr.onset_s == 30.0 and dr.reason == "perclos"
    assert at(statuses, 30.0).fatigue_level == "drowsy" and at(statuses, 30.0).warning_level == "pre_alert"
    assert at(statuses, 30.0 - DT).fatigue_level == "none"


def test_drowsy_from_long_blinks() -> None:
    def script(t: float) -> Sample:
        evs: tuple[DriverEvent, ...] = ()
        if t > 1.0 and abs(t % 5.0) < 1e-9:  # a 0.45 s blink ending every 5 s
            evs = (DriverEvent("blink", t - 0.45, t, 0.45),)
        return Sample(covered_s=t, events=evs)

    _, events = run(script, 40.0)
    (dr,) = of_kind(events, "drowsy")
    assert dr.onset_s == 30.0 and dr.reason == "blink_duration"  # 5 blinks by 25 s, 30 s covered at 30 s


def test_sleep_must_exceed_the_long_closure_limit() -> None:
    with pytest.raises(DmsError, match="sleep_s"):
        DriverStatesTracker(DriverStatesConfig(sleep_s=0.5), long_closure_s=0.5)


def test_thresholds_come_from_the_toml_states_table() -> None:
    from dms.config import config_to_toml, load_config

    cfg = load_config(None, ["states.long_glance_s=2.0"])
    _, events = run(lambda t: Sample(40.0 if 5.0 <= t < 8.5 else 0.0), 10.0, cfg.states)
    assert [e.onset_s for e in of_kind(events, "distraction")] == [7.0]
    text = config_to_toml(cfg)
    assert "[states]" in text and "Euro NCAP: >= 3 s" in text
    with pytest.raises(Exception, match="states.vats_window_s"):
        load_config(None, ["states.vats_window_s=0"])


def test_the_status_columns_go_to_frames_csv_and_old_files_still_read() -> None:
    from dms.records import COLUMNS, STATUS_COLUMNS, FrameRecord

    statuses, _ = run(lambda t: Sample(40.0 if 5.0 <= t < 8.5 else 0.0), 9.0)
    status = at(statuses, 8.25)
    assert set(STATUS_COLUMNS) <= {f for f in DriverStatus.__dataclass_fields__}
    base: dict[str, Any] = {name: None for name in COLUMNS} | {
        "frame_index": 1,
        "timestamp_s": 8.25,
        "wall_time_s": 0.0,
        "face_present": True,
        "num_faces": 1,
        "eye_closed": False,
        "blink_active": False,
        "yawn_active": False,
        "long_closure_active": False,
        "looking_away": False,
        "calibrated": True,
        "reaction_confidence": 0.0,
        "decode_ms": 0.0,
        "face_ms": 0.0,
        "features_ms": 0.0,
        "estimate_ms": 0.0,
        "latency_ms": 0.0,
    }
    rec = FrameRecord(**(base | {name: getattr(status, name) for name in STATUS_COLUMNS}))
    row = rec.to_row()
    assert (row["distracted"], row["eyes_off_road"], row["fatigue_level"]) == ("1", "1", "none")
    assert (row["warning_level"], row["warning_reason"], row["eyes_off_road_s"]) == (
        "pre_alert",
        "eyes_off_road",
        "3.25",
    )
    back = FrameRecord.from_row(row)
    assert back.to_row() == row and back.awareness == pytest.approx(1.0 - 3.25 / 11.0, abs=1e-6)  # 6 digits
    old = {k: v for k, v in row.items() if k not in STATUS_COLUMNS}
    assert FrameRecord.from_row(old) == FrameRecord(**base)


def test_a_glance_off_the_default_zone_only_is_dropped_and_its_drain_undone_when_the_zone_is_learnt() -> None:
    # a camera below the face: gaze pitch 45 deg from the start, beyond the default zone (15 + 10 deg)
    tracker = DriverStatesTracker()
    neutral = NeutralPoseLearner(tracker.cfg, tracker.max_gap_s)
    events: list[StateEvent] = []
    statuses = []
    for k in range(int(4 * FPS)):
        gaze = Gaze(0.0, 45.0, 0.0, 0.0, "iris")
        status, evs = tracker.update(
            k * DT,
            k,
            valid=True,
            eye_closed=False,
            eye_closed_s=0.0,
            long_closure_active=False,
            perclos=0.0,
            perclos_covered_s=0.0,
            yawns_in_window=0,
            gaze=gaze,
            head_yaw_deg=0.0,
            head_pitch_deg=45.0,
            new_events=[],
            neutral=neutral.add(k * DT, gaze, True),
        )
        statuses.append(status)
        events.extend(evs)
    events.extend(tracker.finish())
    assert statuses[0].eyes_off_road is True and statuses[0].road_zone_learnt is False
    assert at(statuses, 2.0).road_zone_learnt and at(statuses, 2.0).eyes_off_road is False
    assert at(statuses, 2.0 - DT).eyes_off_road_s == 2.0 - DT and at(statuses, 2.0).eyes_off_road_s == 0.0
    assert not of_kind(events, "glance_away") and at(statuses, 3.0).glance_away_window_s == 0.0
    # its drain (1/11 per s for 2 s) is undone: awareness back to what it was at the glance's onset
    assert at(statuses, 2.0 - DT).awareness == pytest.approx(1.0 - (2.0 - DT) / 11.0)
    assert at(statuses, 2.0).awareness == 1.0 and not of_kind(events, "warning")


def test_drowsy_reason_needs_coverage_and_names_the_first_indicator() -> None:
    from dms.state.driver_states import drowsy_reason, fatigue_level

    cfg = DriverStatesConfig()
    assert drowsy_reason(0.5, 29.0, [], 9, cfg) is None  # 29 s < 30 s observed
    assert drowsy_reason(0.15, 30.0, [], 0, cfg) == "perclos"
    assert drowsy_reason(0.1, 30.0, [0.4] * 5, 0, cfg) == "blink_duration"
    assert drowsy_reason(0.1, 30.0, [0.4] * 4, 0, cfg) is None  # fewer than 5 blinks
    assert drowsy_reason(0.1, 30.0, [0.3, 0.5, 0.3, 0.5, 0.39], 0, cfg) is None  # mean 0.398 s
    assert drowsy_reason(0.1, 30.0, [], 3, cfg) == "yawns"
    assert fatigue_level(True, True, "perclos") == "sleep" and fatigue_level(False, False, "yawns") == "drowsy"
