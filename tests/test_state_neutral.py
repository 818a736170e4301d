"""The driver's neutral pose (dms.state.attention.NeutralPose / NeutralPoseLearner): one model, kept by the temporal
stage, that the look-away detector, yaw_dev_deg, the road zone and the *_from_neutral_deg columns all read."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import pytest

from dms.features import FrameFeatures
from dms.gaze import Gaze
from dms.state.attention import UNKNOWN_NEUTRAL, NeutralPose, NeutralPoseLearner, RoadZone
from dms.state.config import TemporalConfig
from dms.state.driver_states import DriverStatesTracker, DriverStatus
from dms.state.states_config import DriverStatesConfig
from dms.state.temporal import DriverMonitor, TemporalState

CFG = DriverStatesConfig()


def gz(head_yaw: float, head_pitch: float = 0.0, eye_yaw: float = 0.0, eye_pitch: float = 0.0) -> Gaze:
    return Gaze(head_yaw + eye_yaw, head_pitch + eye_pitch, eye_yaw, eye_pitch, "iris")


def test_the_running_estimate_is_there_from_the_first_sample_and_calibrates_after_road_calibration_s() -> None:
    learner = NeutralPoseLearner(CFG, max_gap_s=0.5)
    assert learner.neutral == UNKNOWN_NEUTRAL
    learner.add(0.0, gz(-12.0, 4.0, eye_yaw=2.0), eyes_open=True)
    assert learner.neutral == NeutralPose(-12.0, 4.0, -10.0, 4.0, False)
    assert not learner.zone.learnt  # the road zone keeps the defaults until calibrated
    heads = [-12.0, -14.0, -13.0, 30.0]  # a glance in the calibration: the median ignores it
    for k in range(1, 21):
        learner.add(0.1 * k, gz(heads[k % 4], 4.0, eye_yaw=2.0), eyes_open=True)
    n = learner.neutral
    # 21 samples: -12 x6, -14 x5, -13 x5, 30 x5; sorted, the 11th is -12 (gaze: +2 eye-in-head)
    assert n.calibrated and (n.head_yaw_deg, n.gaze_yaw_deg) == (-12.0, -10.0)
    assert learner.zone == RoadZone(-10.0, 4.0, True)


def test_after_calibration_the_neutral_follows_the_on_road_samples_not_the_glances() -> None:
    cfg = dataclasses.replace(CFG, neutral_update_s=10.0)
    learner = NeutralPoseLearner(cfg, max_gap_s=0.5)
    t = 0.0
    while not learner.neutral.calibrated:
        learner.add(t, gz(0.0), True)
        t += 0.1
    for _ in range(150):  # 15 s: the driver settles 5 deg to the right and glances at a mirror (40 deg) now and then
        k = round(t * 10)
        learner.add(t, gz(40.0 if k % 10 == 0 else -5.0), True)
        t += 0.1
    assert learner.neutral.head_yaw_deg == pytest.approx(-5.0) and learner.zone.yaw_deg == pytest.approx(-5.0)
    frozen = NeutralPoseLearner(dataclasses.replace(CFG, neutral_update_s=0.0), max_gap_s=0.5)
    for k in range(200):
        frozen.add(0.1 * k, gz(0.0 if k < 25 else -5.0), True)
    assert frozen.neutral.head_yaw_deg == 0.0  # neutral_update_s = 0: kept from calibration


def test_neutral_pose_round_trips_and_rejects_bad_fields() -> None:
    n = NeutralPose(-8.5, 3.0, -7.0, 1.5, True)
    assert NeutralPose.from_dict(n.to_dict()) == n
    assert UNKNOWN_NEUTRAL.to_dict()["head_yaw_deg"] is None
    back = NeutralPose.from_dict(UNKNOWN_NEUTRAL.to_dict())
    assert math.isnan(back.head_yaw_deg) and not back.calibrated
    for bad in (
        {**n.to_dict(), "extra": 1},
        {**n.to_dict(), "head_yaw_deg": 200.0},
        {**n.to_dict(), "calibrated": 1},
        {**n.to_dict(), "gaze_yaw_deg": None},  # calibrated without every angle
    ):
        with pytest.raises(ValueError, match="neutral pose"):
            NeutralPose.from_dict(bad)


# ---------------------------------------------------------------- one model for the head and the gaze decisions


def face(yaw: float, pitch: float = 0.0) -> FrameFeatures:
    return FrameFeatures(0.3, 0.3, 0.3, 0.05, 1.5, yaw, pitch, 0.0, 80.0, 0.9)


def _run(
    yaw_of: Callable[[float], float], seconds: float, monitor: DriverMonitor, tracker: DriverStatesTracker
) -> list[tuple[TemporalState, DriverStatus]]:
    out = []
    for k in range(round(seconds * FPS)):
        t = k / FPS
        f = face(yaw_of(t))
        g = gz(f.yaw_deg, eye_yaw=1.0)  # the eyes 1 deg right of the head throughout
        state = monitor.update(t, f, k, g)
        status, _ = tracker.observe(state, g, k)
        out.append((state, status))
    return out


FPS = 30.0
GLANCE = (80.0, 81.5)  # a look at the left mirror: the head 15 deg left of the settled pose


def settling_driver(t: float) -> float:
    """Yaw 0 for the first 2 s, then settling linearly to +12 deg over 30 s; a glance to -3 deg during GLANCE."""
    if GLANCE[0] <= t < GLANCE[1]:
        return -3.0
    return 12.0 * min(1.0, max(0.0, t - 2.0) / 30.0)


def test_looking_away_follows_a_settling_driver_and_fires_on_the_glance_not_the_drift() -> None:
    # a 10 deg threshold: against the calibration's own yaw (0) the drift itself (12 deg) would be looking away,
    # and the glance (-3 deg) would not
    monitor = DriverMonitor(TemporalConfig(look_away_yaw_deg=10.0))
    rows = _run(settling_driver, 90.0, monitor, DriverStatesTracker())
    drift = [(s, st) for s, st in rows if s.timestamp_s < GLANCE[0]]
    assert all(s.calibrated for s, _ in drift[90:]) and not any(s.looking_away for s, _ in drift)
    # the neutral lags the ramp by at most half the elapsed time plus the 1 s refresh: 0.4 deg/s x (32 / 2 + 1)
    worst = max(abs(s.yaw_dev_deg) for s, _ in drift)
    assert 5.0 < worst <= 6.8
    (event,) = [e for s, _ in rows for e in s.new_events if e.kind == "look_away"]
    assert event.onset_s == pytest.approx(GLANCE[0], abs=0.5 / FPS)
    assert event.duration_s == pytest.approx(GLANCE[1] - GLANCE[0], abs=1.0 / FPS)
    # at 80 s the last 60 s hold 12 s of the ramp (7.2 .. 12 deg) and 48 s at 12 deg: the neutral yaw is 12
    at = next((s, st) for s, st in rows if s.timestamp_s >= GLANCE[0] + 0.5)
    assert at[0].neutral.head_yaw_deg == 12.0 and at[0].neutral.gaze_yaw_deg == 13.0
    assert at[0].looking_away and at[0].yaw_dev_deg == -15.0  # -3 - 12
    assert at[1].yaw_from_neutral_deg == -15.0 and at[1].road_yaw_deg == 13.0  # the states read the same model
    # one reference on every frame (the states' head yaw is the gaze less the eye-in-head part: rounding only)
    assert all(st.yaw_from_neutral_deg == pytest.approx(s.yaw_dev_deg, abs=1e-12) for s, st in rows)


def test_a_restored_neutral_pose_is_the_look_away_reference_from_the_first_frame() -> None:
    cfg = TemporalConfig(look_away_yaw_deg=10.0)
    first = DriverMonitor(cfg)
    _run(settling_driver, 70.0, first, DriverStatesTracker())
    saved = NeutralPose.from_dict(first.neutral.to_dict())
    assert saved.calibrated and saved.head_yaw_deg == 12.0
    b = first.baselines
    assert b is not None
    restarted = DriverMonitor(cfg)
    restarted.restore_calibration(b, first.open_level, first.closed_ratio, saved)
    tracker = DriverStatesTracker()
    (s, st), *_ = _run(lambda t: -3.0, 1.0, restarted, tracker)
    assert s.calibrated and s.neutral == saved and s.yaw_dev_deg == -15.0 and s.looking_away
    assert st.neutral_calibrated and st.yaw_from_neutral_deg == -15.0 and st.road_zone_learnt
    # without it the first frame is its own neutral: nothing is relative to the settled pose
    (s, st), *_ = _run(lambda t: -3.0, 1.0 / FPS, DriverMonitor(cfg), DriverStatesTracker())
    assert s.yaw_dev_deg == 0.0 and not s.neutral.calibrated and not s.looking_away
    # an uncalibrated neutral pose in a snapshot is learnt again, not trusted
    again = DriverMonitor(cfg)
    again.restore_calibration(b, first.open_level, first.closed_ratio, dataclasses.replace(saved, calibrated=False))
    assert again.neutral == UNKNOWN_NEUTRAL


def test_a_degenerate_head_pose_is_unknown_not_an_exception() -> None:
    monitor = DriverMonitor()
    for k in range(90):
        monitor.update(k / FPS, face(4.0), k)
    before = monitor.neutral
    for k, bad in enumerate((math.nan, math.inf)):
        s = monitor.update(3.0 + k / FPS, face(bad), 90 + k)
        assert not s.features_valid and math.isnan(s.yaw_dev_deg) and not s.looking_away
    s = monitor.update(3.1, face(4.0), 92, Gaze(math.nan, math.nan, math.nan, math.nan, "none"))
    assert s.neutral == before and s.yaw_dev_deg == 0.0  # a NaN gaze is no sample; the head pose still counts
