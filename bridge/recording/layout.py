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
# Arrows2D from the nose tip: the head's axes from the face transform (red = subject's left, green = up,
# blue = out of the face, i.e. where the nose points), one interocular distance long at full length
FACE_POSE = "camera/image/face/pose"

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
# driver states (dms.state.driver_states.DriverStatus = the FrameRecord columns of the same names)
DRIVER_STATE = "driver/state"  # StateChange lanes, logged when the state changes (a state timeline)
WARNING_LEVEL = "driver/state/warning_level"  # none | pre_alert | alert | critical
FATIGUE_LEVEL = "driver/state/fatigue_level"  # none | drowsy | microsleep | sleep
DISTRACTED = "driver/state/distracted"  # false | true
EYES_OFF_ROAD = "driver/state/eyes_off_road"  # false | true | unknown
UNOBSERVED = "driver/state/unobserved"  # false | true
UNRESPONSIVE = "driver/state/unresponsive"  # false | true
ATTENTION = "driver/attention"
AWARENESS = "driver/attention/awareness"  # Scalars, awareness budget [0, 1]
EYES_OFF_ROAD_S = "driver/attention/eyes_off_road_s"  # Scalars, s: the glance away in progress
GLANCE_WINDOW = "driver/attention/glance_away_window_s"  # Scalars, s: glance-away time in the 30 s window

VISION_LATENCY = "latency/vision"  # latency/vision/<stage>_ms, one Scalars entity per FrameRecord *_ms field

# --- controller ------------------------------------------------------------------------------------------
CONTROL = "control"
TRAFFIC = "control/traffic"  # top-down SUMO traffic around the ego (--plant sumo; bridge/recording/traffic.py)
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
CONTROL_STATE = "control/mode"  # StateChange lanes of the controller, logged on change
MODE = "control/mode/mode"  # normal | failsafe | mrm | held_stop
HAZARD = "control/mode/hazard"  # false | true: the hazard flag
CONTROL_WARNING = "control/mode/warning_level"  # the driver's warning level the step was given (gap: none given)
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
    CONTROL_R: ("R used by controller (s)", (60, 140, 255)),  # not R's red: the two differ in fail-safe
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
    AWARENESS: ("awareness", (0, 220, 120)),
    EYES_OFF_ROAD_S: ("eyes off road (s)", (255, 170, 0)),
    GLANCE_WINDOW: ("glances away in 30 s (s)", (255, 80, 200)),
}

# state lanes: entity -> ((raw value, label, colour), ...) logged once as a static StateConfiguration. Raw values
# are the DriverStatus / ControlStateMsg values ("true"/"false" for flags); "" ends a lane (unknown / none given).
_GREY, _GREEN, _YELLOW, _ORANGE, _RED, _PURPLE = (
    (150, 150, 150), (0, 200, 100), (255, 210, 0), (255, 130, 0), (235, 40, 40), (170, 90, 255),
)
_LEVELS = (("none", "none", _GREY), ("pre_alert", "pre-alert", _YELLOW), ("alert", "alert", _ORANGE),
           ("critical", "critical", _RED))
STATES: dict[str, tuple[tuple[str, str, tuple[int, int, int]], ...]] = {
    WARNING_LEVEL: _LEVELS,
    FATIGUE_LEVEL: (("none", "awake", _GREY), ("drowsy", "drowsy", _YELLOW), ("microsleep", "microsleep", _ORANGE),
                    ("sleep", "sleep", _RED)),
    DISTRACTED: (("false", "attentive", _GREY), ("true", "distracted", _ORANGE)),
    EYES_OFF_ROAD: (("false", "eyes on road", _GREY), ("true", "eyes off road", _YELLOW),
                    ("unknown", "gaze unknown", _PURPLE)),
    UNOBSERVED: (("false", "observed", _GREY), ("true", "unobserved", _PURPLE)),
    UNRESPONSIVE: (("false", "responsive", _GREY), ("true", "unresponsive", _RED)),
    MODE: (("normal", "normal", _GREEN), ("failsafe", "fail-safe (eta = 1)", _YELLOW),
           ("mrm", "minimum-risk manoeuvre", _ORANGE), ("held_stop", "held stop", _RED)),
    HAZARD: (("false", "hazard off", _GREY), ("true", "hazard on", _ORANGE)),
    CONTROL_WARNING: _LEVELS,
}

# Highlight colours of the overlay (RGB).
BOX_COLOR = (0, 255, 0)
LANDMARK_COLOR = (170, 170, 170)
EYE_COLOR = (0, 220, 255)
MOUTH_COLOR = (255, 60, 200)
POSE_COLORS = ((255, 60, 60), (60, 255, 60), (60, 120, 255))  # head axes x, y, z


def default_blueprint(live: bool = False) -> Any:
    """Video with overlays and the event table left; the driver states (a state timeline), driver plots and R
    in the middle; the controller's mode lanes and control plots right.

    ``live`` (a viewer is watching as the data arrives): the time cursor follows the newest data. Otherwise
    (a file) playback starts paused, so the frame under the cursor is decoded and shown at once.
    """
    # lazy: loads rerun (heavy, optional)
    import rerun.blueprint as rrb

    camera = rrb.Spatial2DView(origin=f"/{CAMERA}", name="Camera")
    # the event table: the frame (driver events) or the simulation time (controller events), the level and the
    # text in full. The wall-clock and entity-path columns were clipped to "03:26:..." and "/eve..."
    events = rrb.TextLogView(
        origin=f"/{EVENTS}", name="Events: driver (frame), controller (sim_time)",
        columns=rrb.TextLogColumns(timeline_columns=[TL_FRAME, TL_SIM], text_log_columns=["loglevel", "body"]),
    )
    eye = rrb.TimeSeriesView(origin="/driver/eye", name="Eyes: EFV, PERCLOS")
    mouth = rrb.TimeSeriesView(
        origin="/driver", contents=["/driver/mouth/**", "/driver/motion/**", f"/{FACE_PRESENT}"],
        name="Mouth MFV, motion H_F",
    )
    flags = rrb.TimeSeriesView(origin="/driver/flags", name="Driver flags")
    head = rrb.TimeSeriesView(origin="/driver/head", name="Head pose (deg)")
    states = rrb.StateTimelineView(origin=f"/{DRIVER_STATE}", name="Driver states, warning level")
    attention = rrb.TimeSeriesView(origin=f"/{ATTENTION}", name="Awareness [0, 1], glances (s)")
    reaction = rrb.TimeSeriesView(
        origin="/", contents=["/driver/reaction/**", f"/{CONTROL_R}", f"/{ETA}", f"/{ESTIMATE_AGE}"],
        name="R, R used, confidence, eta (machine authority)",
    )
    modes = rrb.StateTimelineView(origin=f"/{CONTROL_STATE}", name="Controller mode, hazard, driver warning")
    accel = rrb.TimeSeriesView(origin="/control/accel", name="Accelerations (m/s²)")
    gap = rrb.TimeSeriesView(origin="/control/gap", name="Gap (m)")
    speed = rrb.TimeSeriesView(origin="/control/speed", name="Speeds (m/s)")
    traffic = rrb.Spatial2DView(origin=f"/{TRAFFIC}", name="Traffic (SUMO, m from the ego, north up)")
    errors = rrb.TimeSeriesView(origin="/control/error", name="Errors")
    gains = rrb.TimeSeriesView(origin=f"/{GAINS}", name="Adaptive gains")
    latency = rrb.TimeSeriesView(origin="/latency", name="Stage latency (ms)")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(camera, events, row_shares=[3, 2]),
            rrb.Vertical(states, rrb.Tabs(attention, eye, mouth, flags, head), reaction, row_shares=[2, 2, 2]),
            rrb.Vertical(modes, accel, rrb.Tabs(gap, speed, traffic), rrb.Tabs(errors, gains, latency),
                         row_shares=[2, 3, 3, 3]),
            column_shares=[4, 3, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TL_WALL, play_state="following" if live else "paused"),
    )
