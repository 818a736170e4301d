"""dms.state.config: TemporalConfig ranges (from its settings) and its cross-field rules."""

from __future__ import annotations

import pytest

from dms.errors import DmsError
from dms.state.config import TemporalConfig


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"perclos_window_s": 0.0}, "temporal.perclos_window_s = 0.0 out of range: must be > 0"),
        ({"min_blink_s": -0.1}, "temporal.min_blink_s = -0.1 out of range: must be >= 0"),
        ({"open_level_quantile": 1.5}, "temporal.open_level_quantile = 1.5 out of range: must be <= 1"),
        ({"close_ratio": 0.9, "reopen_ratio": 0.85}, "closed_eye_ratio < close_ratio <= reopen_ratio"),
        ({"closed_level_events": 2.5}, "whole number"),
    ],
)
def test_rejected(kwargs: dict[str, float], needle: str) -> None:
    with pytest.raises(DmsError, match=needle.replace("(", r"\(")):
        TemporalConfig(**kwargs)  # type: ignore[arg-type]


def test_defaults_are_valid() -> None:
    cfg = TemporalConfig()
    assert (cfg.close_ratio, cfg.reopen_ratio, cfg.calibration_s) == (0.8, 0.88, 2.0)
