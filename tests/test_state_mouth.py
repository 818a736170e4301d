"""dms.state.mouth: reversal counting, yawns held long enough, talking is not a yawn, short dips."""

from __future__ import annotations

import math

import pytest

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent
from dms.state.mouth import MouthDetector, ReversalCounter, count_reversals


def feat(mfv: float) -> FrameFeatures:
    return FrameFeatures(0.3, 0.3, 0.3, mfv, 1.5, 0.0, 0.0, 0.0, 80.0, 0.9)


def run(mouth: MouthDetector, mfv_of_t: list[float], fps: float = 30.0) -> list[DriverEvent]:
    out: list[DriverEvent] = []
    for i, mfv in enumerate(mfv_of_t):
        mouth.step(i / fps, feat(mfv), i, out)
    return out


def test_reversals() -> None:
    assert count_reversals([0.0, 1.0, 0.0, 1.0], 0.5) == 2  # up-down-up
    assert count_reversals([0.0, 0.3, 0.0, 0.3], 0.5) == 0  # swings below the hysteresis
    assert count_reversals([0.0, 1.0, 1.0, 1.0], 0.5) == 0
    counter = ReversalCounter(0.2)
    assert [counter.add(v) for v in (0.5, 0.8, 0.5, 0.9)] == [0, 0, 1, 2]


def test_a_held_wide_opening_is_a_yawn() -> None:
    mouth = MouthDetector(TemporalConfig())
    signal = [0.05] * 30 + [0.7] * 45 + [0.05] * 30  # wide for 1.5 s from 1 s
    out: list[DriverEvent] = []
    for i, mfv in enumerate(signal):
        mouth.step(i / 30, feat(mfv), i, out)
        if i == 30 + 31:  # counted as soon as it has been held for yawn_min_s (1 s)
            assert mouth.yawn_active and len(mouth.yawns) == 1 and mouth.mouth_open
    (yawn,) = out
    assert yawn.kind == "yawn" and yawn.onset_frame == 30 and yawn.last_frame == 74 and yawn.peak == 0.7
    assert yawn.onset_s == 1.0 and yawn.offset_s == pytest.approx(2.5)  # ended where it dropped below yawn_mfv
    assert len(mouth.yawns) == 1 and not mouth.yawn_active and mouth.open_s() == 0.0


def test_talking_is_not_a_yawn() -> None:
    mouth = MouthDetector(TemporalConfig())
    talk = [0.55 + 0.25 * math.sin(2 * math.pi * 3 * i / 30) for i in range(60)]  # 3 Hz swings, 2 s
    assert run(mouth, [0.05] * 10 + talk + [0.05] * 30) == []
    assert mouth.talking_swings() == 0  # the last second is closed
    mouth2 = MouthDetector(TemporalConfig())
    run(mouth2, talk)
    assert mouth2.talking_swings() >= TemporalConfig().talk_min_swings


def test_end_closes_an_opening_long_enough() -> None:
    mouth = MouthDetector(TemporalConfig())
    run(mouth, [0.7] * 40)
    out: list[DriverEvent] = []
    mouth.end(40 / 30, out)
    assert [e.kind for e in out] == ["yawn"] and out[0].duration_s == pytest.approx(40 / 30)
    mouth.end(2.0, out)  # nothing open: nothing more
    assert len(out) == 1 and mouth.below_since is None
