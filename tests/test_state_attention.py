"""Road zone, eyes off road and glances (dms.state.attention), by hand."""

from __future__ import annotations

import math
from collections import deque

from dms.gaze import NO_GAZE, Gaze
from dms.state.attention import GlanceTracker, NeutralPoseLearner, RoadZone, default_zone, off_road, time_in_window_s
from dms.state.states_config import DriverStatesConfig

CFG = DriverStatesConfig()


def g(yaw: float, pitch: float = 0.0) -> Gaze:
    return Gaze(yaw, pitch, 0.0, 0.0, "iris")


def test_off_road_against_the_defaults_is_wider_by_the_margin() -> None:
    zone = default_zone(CFG)
    assert off_road(g(29.0), zone, CFG) is False and off_road(g(31.0), zone, CFG) is True  # 20 + 10
    learnt = RoadZone(5.0, -3.0, True)
    assert off_road(g(24.0), learnt, CFG) is False and off_road(g(26.0), learnt, CFG) is True  # 5 + 20
    assert off_road(g(5.0, -17.0), learnt, CFG) is False and off_road(g(5.0, -19.0), learnt, CFG) is True
    assert off_road(NO_GAZE, learnt, CFG) is None


def test_the_road_zone_is_the_median_of_the_first_2_s_of_eyes_open_gaze() -> None:
    learner = NeutralPoseLearner(CFG, max_gap_s=0.5)
    yaws = [10.0, 12.0, 11.0, 50.0]  # one outlier: the median ignores it
    k = 0
    zone = learner.zone
    while not zone.learnt:
        t = k * 0.1
        learner.add(t, g(yaws[k % 4], -4.0), eyes_open=True)
        zone = learner.zone
        learner.add(t + 0.05, g(80.0), eyes_open=False)  # eyes closed: not used (and breaks nothing)
        k += 1
    assert k == 21  # 2.0 s = 20 intervals of 0.1 s after the first sample
    assert zone == RoadZone(11.0, -4.0, True)  # 21 samples: 10 x6, 11 x5, 12 x5, 50 x5 -> the 11th is 11
    learner.add(5.0, g(70.0), True)
    assert learner.zone == zone  # an off-road sample does not move it


def test_time_in_window_counts_overlaps_only() -> None:
    assert time_in_window_s(deque([(0.0, 2.0), (5.0, 7.0), (9.0, 12.0)]), 1.0, 10.0) == 1.0 + 2.0 + 1.0


def test_a_blink_inside_a_glance_holds_it_and_a_lost_face_ends_it() -> None:
    tr = GlanceTracker(CFG)
    assert tr.step(1.0, 10, True, True) is None
    assert tr.step(1.5, 11, None, True) is None  # eyes closed: held
    assert tr.away_s(1.5) == 0.5
    done = tr.step(2.0, 12, None, False)  # no face: the glance ends here
    assert done is not None and (done.onset_s, done.offset_s, done.onset_frame, done.last_frame) == (1.0, 2.0, 10, 10)
    assert tr.window_s(2.0) == 1.0
    assert math.isclose(tr.window_s(40.0), 0.0)
