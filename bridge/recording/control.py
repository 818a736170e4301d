"""ControlRecorder: the controller process's steps (authority, accelerations, speeds, gap, errors, gains; the
mode, hazard flag and driver warning level as state lanes; mode changes with their reasons) in Rerun, on the
``sim_time`` timeline and the shared ``wall_time`` axis.

Each step is a :class:`bridge.schema.ControlStateMsg` (the message the controller publishes); every entity's
leaf is the message field it shows (``control/accel/a_applied_mps2`` <- ``msg.a_applied_mps2``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from bridge.recording import layout
from bridge.recording.common import Recorder
from bridge.recording.config import RecordingConfig
from bridge.schema import ControlStateMsg

# entity path -> the message field it shows (typed: renaming a field is a type error here, not a silent gap)
CONTROL_SCALARS: dict[str, Callable[[ControlStateMsg], float | None]] = {
    layout.CONTROL_R: lambda m: m.reaction_time_s,
    layout.ETA: lambda m: m.eta,
    layout.A_DRIVER: lambda m: m.a_driver_mps2,
    layout.A_MACHINE: lambda m: m.a_machine_mps2,
    layout.A_APPLIED: lambda m: m.a_applied_mps2,
    layout.A_ACTUAL: lambda m: m.a_mps2,
    layout.SPEED: lambda m: m.speed_mps,
    layout.LEAD_SPEED: lambda m: m.lead_speed_mps,
    layout.GAP: lambda m: m.gap_m,
    layout.DESIRED_GAP: lambda m: m.desired_gap_m,
    layout.E1: lambda m: m.e1_m,
    layout.E2: lambda m: m.e2_mps,
    layout.ESTIMATE_AGE: lambda m: m.estimate_age_s,
}
CONTROL_SERIES = {p: layout.SERIES[p] for p in CONTROL_SCALARS}
# state lane -> its raw value (layout.STATES) from the message field of the same name; "" = none given
CONTROL_STATES: dict[str, Callable[[ControlStateMsg], str]] = {
    layout.MODE: lambda m: m.mode,
    layout.HAZARD: lambda m: "true" if m.hazard else "false",
    layout.CONTROL_WARNING: lambda m: m.warning_level or "",
}
NOMINAL_MODES = ("normal",)


@dataclass(frozen=True)
class _StateItem:
    state: ControlStateMsg
    wall_time_s: float


@dataclass(frozen=True)
class _TextItem:
    text: str
    level: str
    wall_time_s: float
    sim_time_s: float | None = None


@dataclass(frozen=True)
class _ModeItem:
    sim_time_s: float | None
    old_mode: str | None
    new_mode: str
    reason: str | None
    wall_time_s: float


BATCH_ROWS = 50  # steps per send_columns call (0.5 s at 100 Hz)
BATCH_S = 0.25  # and at least this often, s (live viewers stay current)


def step_row(msg: ControlStateMsg) -> dict[str, float]:
    """{entity path: value} of one step's finite scalars and adaptive gains."""
    row: dict[str, float] = {}
    for path, field_of in CONTROL_SCALARS.items():
        v = field_of(msg)
        if v is not None and math.isfinite(v):
            row[path] = float(v)
    for name, value in msg.gains.items():
        if math.isfinite(value):
            row[f"{layout.GAINS}/{name}"] = value
    return row


def mode_level(mode: str) -> str:
    return "INFO" if mode.lower() in NOMINAL_MODES else "WARN"


class ControlRecorder(Recorder):
    """Logs the controller process. Disabled (every call a no-op) when the config has no sink."""

    def __init__(self, config: RecordingConfig) -> None:
        # steps are buffered on the logging thread and sent as columns: ~10x cheaper than rr.log per step
        self._rows: list[tuple[float, float, dict[str, float]]] = []  # (wall s, sim s, {path: value})
        self._rows_since = 0.0
        super().__init__(config, self._handle, name="rerun-control", on_idle=self._flush)
        self._mode: str | None = None
        self._collided = False
        self._auto_mode_events = True  # off once the caller reports mode changes itself
        self._last_states: dict[str, str] = {}  # (worker thread) state lane -> value logged last
        if self.enabled:
            self._style(CONTROL_SERIES)
            self._style_states({p: layout.STATES[p] for p in CONTROL_STATES})

    # --- hot path -----------------------------------------------------------------------------
    def log(self, msg: ControlStateMsg, wall_time_s: float | None = None) -> bool:
        """Queue one controller step. False when it was dropped (the logging thread is behind)."""
        if not self.enabled:
            return False
        wall = msg.wall_time_s if wall_time_s is None else wall_time_s
        return self._submit(_StateItem(msg, wall))

    def log_step(self, msg: ControlStateMsg) -> None:
        """``bridge.controller_node.StepLogger``: one step."""
        self.log(msg)

    def log_event(self, text: str, *, warn: bool = False, wall_time_s: float | None = None,
                  sim_time_s: float | None = None) -> None:
        """``StepLogger``: a controller event line (mode changes, ...) at ``sim_time_s`` when given (the event
        table's time column); switches off automatic mode events."""
        if not self.enabled:
            return
        self._auto_mode_events = False
        wall = time.time() if wall_time_s is None else wall_time_s
        self._submit(_TextItem(text, "WARN" if warn else "INFO", wall, sim_time_s), droppable=False)

    def log_mode_change(self, new_mode: str, reason: str | None = None, *, old_mode: str | None = None,
                        sim_time_s: float | None = None, wall_time_s: float | None = None) -> None:
        """Queue a fail-safe mode change as a text log entry (never dropped). Mode changes seen in
        successive ``log(state)`` calls are logged automatically until the first explicit call."""
        if not self.enabled:
            return
        self._auto_mode_events = False
        wall = time.time() if wall_time_s is None else wall_time_s
        self._submit(_ModeItem(sim_time_s, old_mode, new_mode, reason, wall), droppable=False)

    # --- worker -----------------------------------------------------------------------------
    def _handle(self, item: _StateItem | _ModeItem | _TextItem) -> None:
        if not isinstance(item, _StateItem):
            self._flush()
        if isinstance(item, _TextItem):
            # lazy: loads rerun (heavy, optional)
            import rerun as rr

            self._set_times(item.wall_time_s, item.sim_time_s)
            self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(item.text, level=item.level))
        elif isinstance(item, _ModeItem):
            self._set_times(item.wall_time_s, item.sim_time_s)
            self._mode_event(item.old_mode if item.old_mode is not None else self._mode, item.new_mode,
                             item.reason)
        else:
            self._handle_state(item)

    def _set_times(self, wall: float, sim_time_s: float | None) -> None:
        self.stream.set_time(layout.TL_WALL, timestamp=wall)
        if sim_time_s is not None and math.isfinite(sim_time_s):
            self.stream.set_time(layout.TL_SIM, duration=sim_time_s)

    def _flush(self) -> None:
        """Send the buffered steps, one ``send_columns`` per entity (logging thread, or after it ended)."""
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        rows, self._rows = self._rows, []
        if not rows or self.stream is None:
            return
        paths: dict[str, None] = {}
        for _, _, row in rows:
            paths.update(dict.fromkeys(row))
        for path in paths:
            sel = [(w, t, r[path]) for w, t, r in rows if path in r]
            self.stream.send_columns(
                path,
                indexes=[rr.TimeColumn(layout.TL_SIM, duration=[t for _, t, _ in sel]),
                         rr.TimeColumn(layout.TL_WALL, timestamp=[w for w, _, _ in sel])],
                columns=rr.Scalars.columns(scalars=[v for _, _, v in sel]),
            )

    def _mode_event(self, old: str | None, new: str, reason: str | None) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        if new == self._mode:
            return
        text = f"mode {old or 'start'} -> {new}" + (f": {reason}" if reason else "")
        self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(text, level=mode_level(new)))
        self._mode = new

    def _handle_state(self, item: _StateItem) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        msg = item.state
        t = msg.sim_time_s if math.isfinite(msg.sim_time_s) else None
        row = step_row(msg)
        if t is None:  # no simulation time: log the row on the wall-clock axis alone
            self._set_times(item.wall_time_s, None)
            for path, value in row.items():
                self.stream.log(path, rr.Scalars(value))
        else:
            if not self._rows:
                self._rows_since = time.monotonic()
            self._rows.append((item.wall_time_s, t, row))
            if len(self._rows) >= BATCH_ROWS or time.monotonic() - self._rows_since >= BATCH_S:
                self._flush()
        self._set_times(item.wall_time_s, t)
        for path, value_of in CONTROL_STATES.items():  # mode, hazard, warning level: a StateChange on change
            lane = value_of(msg)
            if self._last_states.get(path) != lane:
                self.stream.log(path, rr.StateChange(state=lane))
                self._last_states[path] = lane
        if self._auto_mode_events:
            self._mode_event(self._mode, msg.mode, msg.reason)
        if msg.gap_m <= 0.0 and not self._collided:
            self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(f"collision (gap {msg.gap_m:.2f} m)", level="ERROR"))
            self._collided = True
