"""The driver's neutral pose (dms.state.attention.NeutralPose / RoadZoneLearner) and the columns relative to it."""

from __future__ import annotations

import dataclasses
import math

import pytest

from dms.gaze import Gaze
from dms.state.attention import UNKNOWN_NEUTRAL, NeutralPose, RoadZone, RoadZoneLearner
from dms.state.driver_states import DriverStatesTracker
from dms.state.states_config import DriverStatesConfig

CFG = DriverStatesConfig()


def gz(head_yaw: float, head_pitch: float = 0.0, eye_yaw: float = 0.0, eye_pitch: float = 0.0) -> Gaze:
    return Gaze(head_yaw + eye_yaw, head_pitch + eye_pitch, eye_yaw, eye_pitch, "iris")


def test_the_running_estimate_is_there_from_the_first_sample_and_calibrates_after_road_calibration_s() -> None:
    learner = RoadZoneLearner(CFG, max_gap_s=0.5)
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
    learner = RoadZoneLearner(cfg, max_gap_s=0.5)
    t = 0.0
    while not learner.neutral.calibrated:
        learner.add(t, gz(0.0), True)
        t += 0.1
    for _ in range(150):  # 15 s: the driver settles 5 deg to the right and glances at a mirror (40 deg) now and then
        k = round(t * 10)
        learner.add(t, gz(40.0 if k % 10 == 0 else -5.0), True)
        t += 0.1
    assert learner.neutral.head_yaw_deg == pytest.approx(-5.0) and learner.zone.yaw_deg == pytest.approx(-5.0)
    frozen = RoadZoneLearner(dataclasses.replace(CFG, neutral_update_s=0.0), max_gap_s=0.5)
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


def _update(tr: DriverStatesTracker, t: float, gaze: Gaze) -> tuple[float | None, float | None, bool]:
    status, _ = tr.update(
        t,
        None,
        valid=True,
        eye_closed=False,
        eye_closed_s=0.0,
        long_closure_active=False,
        perclos=0.0,
        perclos_covered_s=0.0,
        yawns_in_window=0,
        gaze=gaze,
        head_yaw_deg=gaze.yaw_deg - gaze.eye_yaw_deg,
        head_pitch_deg=gaze.pitch_deg - gaze.eye_pitch_deg,
        new_events=[],
    )
    return status.yaw_from_neutral_deg, status.pitch_from_neutral_deg, status.neutral_calibrated


def test_the_status_reports_the_pose_relative_to_the_neutral_and_a_restart_resumes_it() -> None:
    tr = DriverStatesTracker()
    assert _update(tr, 0.0, gz(-20.0, 5.0)) == (0.0, 0.0, False)  # the first sample is its own neutral
    for k in range(1, 21):
        _update(tr, 0.1 * k, gz(-20.0, 5.0))
    assert _update(tr, 2.1, gz(10.0, -5.0)) == (30.0, -10.0, True)  # 30 deg to the driver's left of the road
    snap = tr.neutral.to_dict()
    fresh = DriverStatesTracker()
    fresh.restore_neutral(NeutralPose.from_dict(snap))
    assert _update(fresh, 0.0, gz(10.0, -5.0)) == (30.0, -10.0, True)  # no recalibration after the restart
