"""The one entity layout both processes log into, its series styles, and the default blueprint.

Timelines:
  ``wall_time``   (timestamp, both processes) the shared axis: vision and controller line up on it;
  ``frame``       (sequence, vision) the frame index of the source;
  ``source_time`` (duration s, vision) the frame's timestamp in the source clock (container or camera);
  ``sim_time``    (duration s, controller) the controller's simulation time.
"""

from __future__ import annotations

from typing import Any

# --- timelines -------------------------------------------------------------------------------------------
TL_WALL = "wall_time"
TL_FRAME = "frame"
TL_SOURCE = "source_time"
TL_SIM = "sim_time"

# --- vision ----------------------------------------------------------------------------------------------
CAMERA = "camera"
IMAGE = "camera/image"  # JPEG EncodedImage (or raw Image), BGR source converted by the encoder
FACE = "camera/image/face"  # cleared (recursively) on frames without a face
FACE_BOX = "camera/image/face/box"  # Boxes2D
FACE_LANDMARKS = "camera/image/face/landmarks"  # Points2D, all 468 FaceMesh points, small and grey
FACE_EYES = "camera/image/face/eyes"  # Points2D, the 12 eye points used by EFV (highlighted)
FACE_MOUTH = "camera/image/face/mouth"  # Points2D, the 8 inner-mouth points used by MFV (highlighted)

DRIVER = "driver"
EFV = "driver/eye/efv"
EFV_LEFT = "driver/eye/efv_left"
EFV_RIGHT = "driver/eye/efv_right"
PERCLOS = "driver/eye/perclos"
MFV = "driver/mouth/mfv"
H_F = "driver/motion/h_f"
FACE_PRESENT = "driver/face_present"  # 1 = face, 0 = none
YAW = "driver/head/yaw_deg"
PITCH = "driver/head/pitch_deg"
ROLL = "driver/head/roll_deg"
EYE_CLOSED = "driver/flags/eye_closed"  # 0/1 flags of the temporal state
BLINK = "driver/flags/blink"
YAWN = "driver/flags/yawn"
LONG_CLOSURE = "driver/flags/long_closure"
LOOKING_AWAY = "driver/flags/looking_away"
REACTION_TIME = "driver/reaction/r_s"  # R, s (absent where unknown)
REACTION_CONFIDENCE = "driver/reaction/confidence"  # [0, 1]

VISION_LATENCY = "latency/vision"  # latency/vision/<stage>_ms, one Scalars entity per FrameRecord *_ms field

# --- controller ------------------------------------------------------------------------------------------
CONTROL = "control"
CONTROL_R = "control/reaction_time_s"  # R the controller uses (after hold / fail-safe)
# The leaf of each controller entity is the ControlStateMsg / ControlState field it shows (one vocabulary).
ETA = "control/authority/eta"  # machine authority eta in [0, 1] (1 = the machine alone)
A_DRIVER = "control/accel/a_driver_mps2"  # m/s^2, driver model (IDM-RTD)
A_MACHINE = "control/accel/a_machine_mps2"  # m/s^2, the machine controller's request h
A_APPLIED = "control/accel/a_applied_mps2"  # m/s^2, the shared command u applied to the plant
A_ACTUAL = "control/accel/a_mps2"  # m/s^2, the plant's acceleration
SPEED = "control/speed/speed_mps"  # m/s, follower
LEAD_SPEED = "control/speed/lead_speed_mps"  # m/s
GAP = "control/gap/gap_m"  # m
DESIRED_GAP = "control/gap/desired_gap_m"  # m, s0 + T v
E1 = "control/error/e1_m"  # gap error, m
E2 = "control/error/e2_mps"  # speed error, m/s
GAINS = "control/gains"  # control/gains/<name>, one Scalars entity per adaptive gain
ESTIMATE_AGE = "control/estimate_age_s"  # age of the driver-state estimate the controller used, s
CONTROL_LATENCY = "latency/control"

# --- events ----------------------------------------------------------------------------------------------
EVENTS = "events"
VISION_EVENTS = "events/vision"  # TextLog: blink, yawn, eye closure, face lost/found, R unknown
CONTROL_EVENTS = "events/control"  # TextLog: fail-safe mode changes, collision
RECORDER_EVENTS = "events/recorder"  # TextLog: the recorder's own summary (frames dropped)

# name, colour (RGB) of each scalar series; logged once as static SeriesLines.
SERIES: dict[str, tuple[str, tuple[int, int, int]]] = {
    EFV: ("EFV", (0, 200, 255)),
    EFV_LEFT: ("EFV left", (80, 140, 255)),
    EFV_RIGHT: ("EFV right", (0, 255, 200)),
    PERCLOS: ("PERCLOS", (255, 170, 0)),
    MFV: ("MFV", (255, 80, 200)),
    H_F: ("H_F motion entropy", (180, 255, 80)),
    FACE_PRESENT: ("face present", (160, 160, 160)),
    YAW: ("yaw (deg)", (255, 120, 120)),
    PITCH: ("pitch (deg)", (120, 255, 120)),
    ROLL: ("roll (deg)", (120, 120, 255)),
    EYE_CLOSED: ("eye closed", (0, 200, 255)),
    BLINK: ("blink", (80, 255, 255)),
    YAWN: ("yawn", (255, 80, 200)),
    LONG_CLOSURE: ("long closure", (255, 40, 40)),
    LOOKING_AWAY: ("looking away", (255, 200, 0)),
    REACTION_TIME: ("R (s)", (255, 60, 60)),
    REACTION_CONFIDENCE: ("R confidence", (255, 200, 200)),
    CONTROL_R: ("R used by controller (s)", (255, 60, 60)),
    ETA: ("eta (machine authority)", (255, 220, 0)),
    A_DRIVER: ("a_driver", (0, 160, 255)),
    A_MACHINE: ("a_machine", (255, 120, 0)),
    A_APPLIED: ("a_applied (u)", (150, 60, 255)),
    A_ACTUAL: ("a plant", (150, 150, 150)),
    SPEED: ("speed", (0, 220, 120)),
    LEAD_SPEED: ("lead speed", (220, 220, 0)),
    GAP: ("gap", (0, 200, 255)),
    DESIRED_GAP: ("desired gap", (255, 90, 90)),
    E1: ("e1 gap error (m)", (255, 120, 0)),
    E2: ("e2 speed error (m/s)", (0, 160, 255)),
    ESTIMATE_AGE: ("estimate age (s)", (200, 120, 255)),
}

# Highlight colours of the overlay (RGB).
BOX_COLOR = (0, 255, 0)
LANDMARK_COLOR = (170, 170, 170)
EYE_COLOR = (0, 220, 255)
MOUTH_COLOR = (255, 60, 200)


def default_blueprint(live: bool = False) -> Any:
    """Video with overlays and the event log left; driver-state plots in the middle; control plots right.

    ``live`` (a viewer is watching as the data arrives): the time cursor follows the newest data. Otherwise
    (a file) playback starts paused, so the frame under the cursor is decoded and shown at once.
    """
    import rerun.blueprint as rrb

    camera = rrb.Spatial2DView(origin=f"/{CAMERA}", name="Camera")
    events = rrb.TextLogView(origin=f"/{EVENTS}", name="Events")
    eye = rrb.TimeSeriesView(origin="/driver/eye", name="Eyes: EFV, PERCLOS")
    mouth = rrb.TimeSeriesView(
        origin="/driver", contents=["/driver/mouth/**", "/driver/motion/**", f"/{FACE_PRESENT}"],
        name="Mouth MFV, motion H_F",
    )
    flags = rrb.TimeSeriesView(origin="/driver/flags", name="Driver flags")
    head = rrb.TimeSeriesView(origin="/driver/head", name="Head pose (deg)")
    reaction = rrb.TimeSeriesView(
        origin="/", contents=["/driver/reaction/**", f"/{CONTROL_R}", f"/{ETA}", f"/{ESTIMATE_AGE}"],
        name="R, confidence, eta",
    )
    accel = rrb.TimeSeriesView(origin="/control/accel", name="Accelerations (m/s²)")
    gap = rrb.TimeSeriesView(origin="/control/gap", name="Gap (m)")
    speed = rrb.TimeSeriesView(origin="/control/speed", name="Speeds (m/s)")
    errors = rrb.TimeSeriesView(origin="/control/error", name="Errors")
    gains = rrb.TimeSeriesView(origin=f"/{GAINS}", name="Adaptive gains")
    latency = rrb.TimeSeriesView(origin="/latency", name="Stage latency (ms)")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(camera, events, row_shares=[3, 2]),
            rrb.Vertical(eye, rrb.Tabs(mouth, flags, head), reaction),
            rrb.Vertical(accel, rrb.Tabs(gap, speed), rrb.Tabs(errors, gains, latency)),
            column_shares=[4, 3, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TL_WALL, play_state="following" if live else "paused"),
    )
