"""dms.state.head: look-away episodes against the calibrated yaw and pitch."""

from __future__ import annotations

import math

import pytest

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent
from dms.state.head import HeadDetector


def feat(yaw: float, pitch: float = 0.0) -> FrameFeatures:
    return FrameFeatures(0.3, 0.3, 0.3, 0.05, 1.5, yaw, pitch, 0.0, 80.0, 0.9)


def test_look_away_and_short_glance() -> None:
    head = HeadDetector(TemporalConfig(), yaw0_deg=5.0, pitch0_deg=-2.0)
    out: list[DriverEvent] = []
    yaws = [5.0] * 10 + [50.0] * 30 + [5.0] * 10 + [40.0] * 6 + [5.0] * 5  # 1 s away, then a 0.2 s glance
    for i, yaw in enumerate(yaws):
        head.step(i / 30, feat(yaw), i, out)
        if i == 25:
            assert head.away_s(i / 30) == pytest.approx(15 / 30) and head.yaw_dev_deg == 45.0
    (event,) = out
    assert event.kind == "look_away" and event.peak == 45.0 and (event.onset_frame, event.last_frame) == (10, 39)
    assert event.duration_s == pytest.approx(1.0)
    assert head.episode is None and head.pitch_dev_deg == 2.0


def test_pitch_counts_too_and_invalid_samples_are_unknown() -> None:
    head = HeadDetector(TemporalConfig(look_away_pitch_deg=20.0), yaw0_deg=0.0, pitch0_deg=0.0)
    out: list[DriverEvent] = []
    head.step(0.0, feat(0.0, pitch=-25.0), 0, out)
    assert head.episode is not None and head.episode.peak == 25.0
    head.end(0.7, out)
    assert [e.duration_s for e in out] == [0.7]
    head.invalidate()
    assert math.isnan(head.yaw_dev_deg) and math.isnan(head.pitch_dev_deg)
