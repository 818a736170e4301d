"""DriverStatesConfig: gaze, attention, driver-state and warning thresholds (TOML table ``[states]``).

Every threshold names its source in its description: "Euro NCAP" are the figures of the Euro NCAP Safe Driving
driver state monitoring (DSM) protocol (in the star rating since 2023): a long distraction is a single glance
away from the forward road of >= 3 s, visual attention time-sharing (VATS) is > 10 s of glances away within 30 s,
sleep is eyes closed > 3 s and a microsleep an eye closure shorter than that. "openpilot" are the constants of
openpilot's driver monitoring (selfdrive/monitoring: awareness drains over ``_DISTRACTED_TIME`` = 11 s with the
pre-alert at 8 s and the alert at 6 s before terminal, recovery factor 1.25..5). "chosen" means picked here,
with the reason in the description.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.infra.tomlconfig import check, setting
from dms.errors import DmsError


@dataclass(frozen=True)
class DriverStatesConfig:
    """Gaze, attention, driver states and the awareness budget (times in s, angles in degrees, rates per s)."""

    # ---- gaze (dms/gaze.py)
    eye_gaze_gain: float = setting(
        2.5,
        "eye-in-head angle = asin(gain x iris offset / eye width): eyeball radius ~12 mm, eye opening ~30 mm"
        " (anatomy textbook figures; chosen)",
        "1",
        lo=0.0,
    )
    # ---- neutral pose and road zone (dms/state/attention.py; the temporal stage learns the neutral pose)
    road_calibration_s: float = setting(
        2.0,
        "valid eyes-open time whose median head pose and gaze become the driver's calibrated neutral pose (the"
        " look-away reference and the road direction; like openpilot's pose offsets, shortened to the temporal"
        " calibration so short clips calibrate; chosen)",
        "s",
        lo=0.0,
        lo_open=True,
    )
    road_yaw_deg: float = setting(
        20.0, "|gaze yaw - road yaw| above this: eyes off road (chosen: mirrors lie beyond ~20 deg)", "deg", lo=0.0
    )
    road_pitch_deg: float = setting(
        15.0,
        "|gaze pitch - road pitch| above this: eyes off road (chosen: the cluster is ~15-20 deg down)",
        "deg",
        lo=0,
    )
    neutral_update_s: float = setting(
        60.0,
        "after calibration the neutral pose (road zone, look-away reference, *_from_neutral_deg) follows the"
        " median of the on-road, eyes-open samples of this last stretch, refreshed every second (0 = kept from"
        " calibration; chosen)",
        "s",
        lo=0.0,
    )
    default_road_yaw_deg: float = setting(0.0, "road direction until learnt: camera ahead of the driver", "deg")
    default_road_pitch_deg: float = setting(0.0, "road direction until learnt", "deg")
    default_margin_deg: float = setting(
        10.0, "the zone is this much wider on each side until learnt (defaults are less certain; chosen)", "deg", lo=0
    )
    glance_min_s: float = setting(
        0.3,
        "off-road stretches shorter than this are saccades, not glances: no event, not counted (chosen)",
        "s",
        lo=0.0,
    )
    # ---- distraction (Euro NCAP)
    long_glance_s: float = setting(3.0, "a single glance away this long: distraction (Euro NCAP: >= 3 s)", "s", lo=0)
    vats_window_s: float = setting(30.0, "time-sharing window (Euro NCAP: 30 s)", "s", lo=0.0, lo_open=True)
    vats_away_s: float = setting(
        10.0, "glances away summing to more than this within the window: distraction (Euro NCAP: > 10 s)", "s", lo=0
    )
    # ---- fatigue
    sleep_s: float = setting(
        3.0,
        "eyes closed at least this long: sleep (Euro NCAP: 3 s); a long closure ([temporal] long_closure_s, 0.5 s:"
        " blinks last ~0.1-0.4 s) that ends before is a microsleep (Euro NCAP: closure under 3 s)",
        "s",
        lo=0.0,
        lo_open=True,
    )
    drowsy_perclos: float = setting(
        0.15,
        "PERCLOS P80 at or above this: drowsy (Wierwille et al. 1994 / Dinges & Grace 1998, FHWA: 15 %)",
        "1",
        lo=0.0,
        hi=1.0,
    )
    drowsy_min_covered_s: float = setting(
        30.0,
        "PERCLOS, blink duration and yawns judge drowsiness only over at least this much valid time (chosen:"
        " half the PERCLOS window, so a few seconds never make a driver drowsy)",
        "s",
        lo=0.0,
    )
    drowsy_blink_s: float = setting(
        0.4,
        "mean blink duration over blink_window_s at or above this: drowsy (chosen: alert blinks last"
        " ~0.1-0.3 s, Schleicher et al. 2008 report longer blinks when drowsy)",
        "s",
        lo=0.0,
    )
    drowsy_blink_min_count: int = setting(5, "the mean blink duration needs at least this many blinks (chosen)", lo=1)
    blink_window_s: float = setting(60.0, "window of the mean blink duration (chosen: = PERCLOS window)", "s", lo=0)
    drowsy_yawns: int = setting(
        3, "yawns within [temporal] yawn_window_s at or above this: drowsy (chosen: 3 in 5 min)", lo=1
    )
    # ---- unresponsive / unobserved
    unobserved_s: float = setting(
        1.0,
        "no face this long: the driver is unobserved (camera covered or driver out of view); never sleep (chosen)",
        "s",
        lo=0.0,
    )
    unresponsive_s: float = setting(
        6.0,
        "no face or eyes closed, without head movement, this long: unresponsive (chosen: twice the Euro NCAP"
        " sleep limit, so sleep is warned first; a covered camera of a few seconds is not unresponsive)",
        "s",
        lo=0.0,
        lo_open=True,
    )
    head_motion_deg_s: float = setting(
        20.0,
        "head yaw/pitch speed above this is a movement (a response) that resets the unresponsive timer (chosen)",
        "deg/s",
        lo=0.0,
    )
    # ---- awareness budget (openpilot) and warnings
    distracted_drain_per_s: float = setting(
        1.0 / 11.0,
        "awareness lost per s with the eyes off road (openpilot: 1 / _DISTRACTED_TIME, 11 s)",
        "1/s",
        lo=0,
    )
    fatigue_drain_per_s: float = setting(
        1.0 / 6.0,
        "awareness lost per s in a microsleep or sleep (chosen: faster than distraction; a 3 s closure reaches"
        " the alert)",
        "1/s",
        lo=0.0,
    )
    recovery_min: float = setting(
        1.25, "recovery rate factor at awareness 1 (openpilot _RECOVERY_FACTOR_MIN)", "1", lo=0.0
    )
    recovery_max: float = setting(
        5.0, "recovery rate factor at awareness 0 (openpilot _RECOVERY_FACTOR_MAX)", "1", lo=0
    )
    pre_alert_awareness: float = setting(
        8.0 / 11.0, "awareness at or below this: pre_alert (openpilot: 8 s before terminal of 11)", "1", lo=0, hi=1
    )
    alert_awareness: float = setting(
        6.0 / 11.0, "awareness at or below this: alert (openpilot: 6 s before terminal of 11)", "1", lo=0, hi=1
    )
    critical_awareness: float = setting(
        0.0, "awareness at or below this: critical (openpilot: terminal)", "1", lo=0, hi=1
    )
    warning_hysteresis: float = setting(
        0.1, "a level ends only when awareness is this much above its threshold (chosen)", "1", lo=0.0, hi=1.0
    )
    warning_min_s: float = setting(
        1.0, "a warning level is held at least this long before it may drop (chosen)", "s", lo=0.0
    )

    def __post_init__(self) -> None:
        check(self, DmsError, "states.")
        if not self.critical_awareness < self.alert_awareness < self.pre_alert_awareness:
            raise DmsError("states config: need critical_awareness < alert_awareness < pre_alert_awareness")
        if not self.sleep_s < self.unresponsive_s:
            raise DmsError("states config: need sleep_s < unresponsive_s")
        if self.recovery_min > self.recovery_max:
            raise DmsError("states config: need recovery_min <= recovery_max")
