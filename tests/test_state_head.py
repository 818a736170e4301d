"""dms.state.head: look-away episodes against the driver's neutral head pose (dms.state.attention.NeutralPose)."""

from __future__ import annotations

import math

import pytest

from dms.features import FrameFeatures
from dms.state.attention import UNKNOWN_NEUTRAL, NeutralPose
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent
from dms.state.head import HeadDetector, head_from_neutral_deg, looks_away


def feat(yaw: float, pitch: float = 0.0) -> FrameFeatures:
    return FrameFeatures(0.3, 0.3, 0.3, 0.05, 1.5, yaw, pitch, 0.0, 80.0, 0.9)


def neutral(yaw: float, pitch: float) -> NeutralPose:
    return NeutralPose(yaw, pitch, yaw + 3.0, pitch - 1.0, True)  # the gaze part is not the head's reference


def test_look_away_and_short_glance() -> None:
    head = HeadDetector(TemporalConfig())
    n = neutral(5.0, -2.0)
    out: list[DriverEvent] = []
    yaws = [5.0] * 10 + [50.0] * 30 + [5.0] * 10 + [40.0] * 6 + [5.0] * 5  # 1 s away, then a 0.2 s glance
    for i, yaw in enumerate(yaws):
        head.step(i / 30, feat(yaw), i, n, out)
        if i == 25:
            assert head.away_s(i / 30) == pytest.approx(15 / 30) and head.yaw_dev_deg == 45.0
    (event,) = out
    assert event.kind == "look_away" and event.peak == 45.0 and (event.onset_frame, event.last_frame) == (10, 39)
    assert event.duration_s == pytest.approx(1.0)
    assert head.episode is None and head.pitch_dev_deg == 2.0  # 0 - (-2): the head part, not the gaze's -3


def test_pitch_counts_too_and_invalid_samples_are_unknown() -> None:
    head = HeadDetector(TemporalConfig(look_away_pitch_deg=20.0))
    out: list[DriverEvent] = []
    head.step(0.0, feat(0.0, pitch=-25.0), 0, neutral(0.0, 0.0), out)
    assert head.episode is not None and head.episode.peak == 25.0
    head.end(0.7, out)
    assert [e.duration_s for e in out] == [0.7]
    head.invalidate()
    assert math.isnan(head.yaw_dev_deg) and math.isnan(head.pitch_dev_deg)


def test_the_rule_is_strictly_beyond_the_threshold_and_unknown_is_not_away() -> None:
    cfg = TemporalConfig(look_away_yaw_deg=30.0, look_away_pitch_deg=20.0)
    assert head_from_neutral_deg(17.0, -4.0, neutral(-13.0, 6.0)) == (30.0, -10.0)
    assert not looks_away(30.0, 0.0, cfg) and looks_away(30.5, 0.0, cfg) and looks_away(-30.5, 0.0, cfg)
    assert not looks_away(0.0, -20.0, cfg) and looks_away(0.0, -20.5, cfg)
    assert not looks_away(math.nan, 50.0, cfg) and not looks_away(50.0, math.nan, cfg)


def test_an_unknown_neutral_pose_gives_unknown_deviations_and_ends_a_look_away() -> None:
    head = HeadDetector(TemporalConfig(look_away_min_s=0.5))
    out: list[DriverEvent] = []
    for i in range(20):  # 40 deg away from the neutral for 20 frames at 30 fps
        head.step(i / 30, feat(40.0), i, neutral(0.0, 0.0), out)
    head.step(20 / 30, feat(40.0), 20, UNKNOWN_NEUTRAL, out)
    assert math.isnan(head.yaw_dev_deg) and head.episode is None
    (event,) = out  # 0 .. 20/30 s, no exception
    assert event.duration_s == pytest.approx(20 / 30)
