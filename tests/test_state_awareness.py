"""The awareness budget and the warning levels (dms.state.awareness): rates and hysteresis by hand."""

from __future__ import annotations

import pytest

from dms.errors import DmsError
from dms.state.awareness import awareness_level, awareness_step, warning_level
from dms.state.states_config import DriverStatesConfig

CFG = DriverStatesConfig()


def test_drain_rates_are_openpilots_and_the_fatigue_rate() -> None:
    assert awareness_step(1.0, "distracted", 1.1, CFG) == pytest.approx(0.9)  # 1/11 per s
    assert awareness_step(1.0, "fatigued", 1.5, CFG) == pytest.approx(0.75)  # 1/6 per s
    assert awareness_step(0.05, "distracted", 1.0, CFG) == 0.0  # clipped at 0
    assert awareness_step(0.6, "hold", 5.0, CFG) == 0.6


def test_recovery_is_fast_when_low_and_1_25x_the_drain_near_1() -> None:
    # ((5 - 1.25) (1 - a) + 1.25) / 11 per s
    assert awareness_step(0.0, "attentive", 0.011, CFG) == pytest.approx(0.005)
    assert awareness_step(0.99, "attentive", 0.011, CFG) == pytest.approx(0.99 + (3.75 * 0.01 + 1.25) * 0.001)
    assert awareness_step(0.999, "attentive", 1.0, CFG) == 1.0  # clipped at 1


def test_levels_enter_at_their_thresholds_and_leave_only_above_threshold_plus_hysteresis() -> None:
    pre, alert = 8.0 / 11.0, 6.0 / 11.0
    assert awareness_level(pre + 1e-6, 0, CFG) == 0
    assert awareness_level(pre, 0, CFG) == 1
    assert awareness_level(alert, 0, CFG) == 2
    assert awareness_level(0.0, 0, CFG) == 3
    assert awareness_level(pre + 0.05, 1, CFG) == 1  # held: within 0.1 above the threshold
    assert awareness_level(pre + 0.11, 1, CFG) == 0
    assert awareness_level(alert + 0.05, 2, CFG) == 2
    assert awareness_level(alert + 0.11, 2, CFG) == 1  # back to pre_alert (alert + 0.11 < pre + 0.1)
    assert awareness_level(0.05, 3, CFG) == 3 and awareness_level(0.2, 3, CFG) == 2


def test_a_floor_raises_the_level_and_no_level_drops_within_warning_min_s() -> None:
    assert warning_level(1.0, 3, 0, 0, 0.0, CFG) == (3, 0)
    assert warning_level(1.0, 0, 2, 0, 0.5, CFG) == (2, 0)  # held 0.5 s < 1 s
    assert warning_level(1.0, 0, 2, 0, 1.0, CFG) == (0, 0)


def test_thresholds_must_be_ordered() -> None:
    with pytest.raises(DmsError):
        DriverStatesConfig(alert_awareness=0.8)
    with pytest.raises(DmsError):
        DriverStatesConfig(unresponsive_s=2.0)


def test_what_drains_holds_or_recovers_the_awareness() -> None:
    from dms.state.awareness import awareness_drive

    assert awareness_drive(True, False, None) == "fatigued"
    assert awareness_drive(False, True, True) == "distracted"
    assert awareness_drive(False, True, False) == "attentive"
    assert awareness_drive(False, False, None) == "hold"  # a blink, no face
    assert awareness_drive(False, True, None) == "hold"  # eyes open, gaze unknown


def test_state_floors() -> None:
    from dms.state.awareness import warning_floor

    assert warning_floor(True, "none") == (3, "unresponsive")
    assert warning_floor(False, "sleep") == (2, "sleep")
    assert warning_floor(False, "microsleep") == (1, "microsleep")
    assert warning_floor(False, "drowsy") == (1, "drowsy")
    assert warning_floor(False, "none") == (0, None)
