"""Rerun diagnostics for both processes: one entity layout (``layout``), one recording.

Public API::

    add_rerun_arguments(parser)          # --rerun PATH.rrd, --rerun-spawn, --rerun-serve, --no-frames, ...
    config = config_from_args(args)      # -> RecordingConfig
    with VisionRecorder(config) as rec:  # vision process
        rec.log(frame_record, frame_bgr, face_result); rec.log_events(events)
    with ControlRecorder(config) as rec: # controller process
        rec.log(control_state); rec.log_mode_change("failsafe", "driver state stale")
    with RecordingHost(config) as host:  # parent of both (hmvfas run): child_argv(role), merge on exit
        ...

Heavy imports (rerun) happen when a recorder is created, not on import of this package.
"""

from bridge.recording.config import RecordingConfig, add_rerun_arguments, config_from_args
from bridge.recording.control import ControlRecorder
from bridge.recording.sinks import LiveViewer, RecordingHost, merge_rrd
from bridge.recording.vision import VisionRecorder

__all__ = [
    "ControlRecorder",
    "LiveViewer",
    "RecordingConfig",
    "RecordingHost",
    "VisionRecorder",
    "add_rerun_arguments",
    "config_from_args",
    "merge_rrd",
]
