"""Rerun diagnostics for both processes: one entity layout (``layout``), one recording.

Public API::

    config = RecordingConfig(...)        # from --rerun PATH.rrd, --rerun-spawn, ... (bridge.cli.options)
    with VisionRecorder(config) as rec:  # vision process
        rec.log(frame_record, frame_bgr, face_result); rec.log_events(events)
    with ControlRecorder(config) as rec: # controller process
        rec.log(control_state); rec.log_mode_change("failsafe", "driver state stale")
    with RecordingHost(config) as host:  # parent of both (hmvfas run): child_argv(role), merge on exit
        ...

Heavy imports (rerun) happen when a recorder is created, not on import of this package.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from bridge.recording.config import RecordingConfig

if TYPE_CHECKING:
    from bridge.recording.control import ControlRecorder
    from bridge.recording.sinks import LiveViewer, RecordingHost, optimize_rrd
    from bridge.recording.vision import VisionRecorder

# loaded on first use, so the CLI's flags (config only) do not import numpy/cv2
_LAZY = {
    "ControlRecorder": "bridge.recording.control",
    "VisionRecorder": "bridge.recording.vision",
    "LiveViewer": "bridge.recording.sinks",
    "RecordingHost": "bridge.recording.sinks",
    "optimize_rrd": "bridge.recording.sinks",
    "layout": "bridge.recording.layout",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = import_module(_LAZY[name])
        return module if name == "layout" else getattr(module, name)
    raise AttributeError(f"module 'bridge.recording' has no attribute {name!r}")


__all__ = [
    "ControlRecorder",
    "LiveViewer",
    "RecordingConfig",
    "RecordingHost",
    "VisionRecorder",
    "optimize_rrd",
]
