"""dms.state.calibration: the robust open-eye level and baselines, calibrated time, the kept frames."""

from __future__ import annotations

import math

import pytest

from dms.features import FrameFeatures
from dms.state.calibration import Calibration
from dms.state.config import TemporalConfig


def feat(efv: float, yaw: float = 2.0, mfv: float = 0.05) -> FrameFeatures:
    return FrameFeatures(efv, efv, efv, mfv, 1.5, yaw, -1.0, 0.0, 80.0, 0.9)


def test_open_level_ignores_closures_and_baselines_are_medians() -> None:
    c = Calibration(TemporalConfig())
    assert math.isnan(c.open_level()) and c.progress == 0.0
    # 21 frames at 10 fps (2.0 s): 5 shut (0.10) and 16 open (0.30); the 0.8 quantile is an open value
    for i in range(21):
        c.add(i / 10, feat(0.10 if 5 <= i < 10 else 0.30, mfv=0.9 if i in (1, 2) else 0.05), i)
    assert c.valid_s == pytest.approx(2.0) and c.progress == 1.0
    b = c.baselines()
    assert b.open_level == pytest.approx(0.30)
    assert (b.mfv, b.h_f) == (0.05, 1.5)  # medians: the two wide openings do not count
    assert not hasattr(b, "yaw_deg")  # the head's reference is the neutral pose (dms.state.attention)
    assert [frame for _, _, frame in c.frames] == list(range(21))


def test_gaps_and_invalid_frames_do_not_count_as_calibrated_time() -> None:
    c = Calibration(TemporalConfig(calibration_s=2.0, max_gap_s=0.5, calibration_min_s=0.5))
    c.add(0.0, feat(0.3), 0)
    c.add(0.1, None, 1)  # no face: kept for the replay, not a sample
    c.add(0.2, feat(math.nan), 2)  # invalid features: likewise
    c.add(0.3, feat(0.3), 3)  # 0.3 s after the last valid frame: counts
    c.add(1.3, feat(0.3), 4)  # 1.0 s gap > max_gap_s: does not count
    assert c.valid_s == pytest.approx(0.3) and c.progress == pytest.approx(0.15)
    assert len(c.efv) == 3 and len(c.frames) == 5
    assert not c.enough_to_finish
    c.add(1.6, feat(0.3), 5)
    assert c.enough_to_finish  # 0.6 s >= calibration_min_s
