"""TemporalConfig: thresholds and windows of the temporal stage (TOML table ``[temporal]``)."""

from __future__ import annotations

from dataclasses import dataclass

from control.infra.tomlconfig import check, setting
from dms.errors import DmsError


@dataclass(frozen=True)
class TemporalConfig:
    """Thresholds and windows of the temporal stage (times in s, angles in degrees, ratios dimensionless)."""

    calibration_s: float = setting(2.0, "valid-frame time used to calibrate the driver", "s", lo=0.0, lo_open=True)
    calibration_min_s: float = setting(0.5, "finish() calibrates with at least this much", "s", lo=0.0)
    open_level_quantile: float = setting(
        0.8, "quantile of the calibration EFV taken as the open-eye level", "1", lo=0.0, hi=1.0, lo_open=True
    )
    adapt_tau_s: float = setting(60.0, "time constant of the open-level drift tracking after calibration", "s", lo=0)
    adapt_band: float = setting(0.25, "only EFV within this fraction of the open level adapts it", "1", lo=0.0)
    close_ratio: float = setting(0.80, "EFV <= close_ratio x open level: eye closed", "1", lo=0.0)
    reopen_ratio: float = setting(0.88, "EFV > reopen_ratio x open level: eye open again (hysteresis)", "1", lo=0.0)
    closed_eye_ratio: float = setting(
        0.25,
        "EFV / open level of a shut eye before any closure is seen (the attention mesh's eyelids: about 0.15 on the"
        " sample clips; FaceMesh + iris contours: 0.35-0.5); the closures then set it",
        "1",
        lo=0.0,
    )
    closed_level_events: int = setting(
        5, "the closed level follows the median deepest point of the last N closures (0 = fixed)", lo=0
    )
    min_blink_s: float = setting(0.05, "shorter closures are noise", "s", lo=0.0)
    long_closure_s: float = setting(0.5, "closures at least this long (mostly closed) are long closures", "s", lo=0)
    perclos_closure: float = setting(0.8, "P80: closure >= this counts as closed for PERCLOS", "1", lo=0.0)
    perclos_window_s: float = setting(60.0, "PERCLOS window", "s", lo=0.0, lo_open=True)
    blink_rate_window_s: float = setting(60.0, "blink-rate window", "s", lo=0.0, lo_open=True)
    max_gap_s: float = setting(
        0.5, "longer gaps between valid frames end open episodes and are not counted", "s", lo=0.0, lo_open=True
    )
    yawn_mfv: float = setting(0.5, "MFV at or above this: mouth wide open (inner-lip height / width)", "1", lo=0.0)
    yawn_min_s: float = setting(1.0, "a wide opening held this long is a yawn", "s", lo=0.0)
    yawn_dropout_s: float = setting(0.2, "dips below yawn_mfv shorter than this do not end the opening", "s", lo=0)
    yawn_window_s: float = setting(300.0, "yawns counted over this window", "s", lo=0.0)
    talk_mfv_swing: float = setting(0.1, "an MFV reversal of at least this amplitude is a mouth movement", "1", lo=0)
    talk_window_s: float = setting(1.0, "window of the talking detector", "s", lo=0.0)
    talk_min_swings: int = setting(2, "reversals within talk_window_s that mean talking (and not a yawn)", lo=0)
    look_away_yaw_deg: float = setting(
        30.0, "|head yaw - the driver's neutral head yaw| above this: looking away", "deg", lo=0.0
    )
    look_away_pitch_deg: float = setting(
        20.0, "|head pitch - the driver's neutral head pitch| above this: looking away", "deg", lo=0.0
    )
    look_away_min_s: float = setting(0.5, "shorter glances make no look_away event", "s", lo=0.0)

    def __post_init__(self) -> None:
        check(self, DmsError, "temporal.")
        if not 0.0 <= self.closed_eye_ratio < self.close_ratio <= self.reopen_ratio < 1.0:
            raise DmsError("temporal config: need 0 <= closed_eye_ratio < close_ratio <= reopen_ratio < 1")
        if int(self.closed_level_events) != self.closed_level_events:
            raise DmsError("temporal config: closed_level_events must be a whole number")
