"""ControlRecorder: the controller process's steps (authority, accelerations, speeds, gap, errors, gains,
fail-safe modes) in Rerun, on the ``sim_time`` timeline and the shared ``wall_time`` axis.

``state`` is a ``control.types.ControlState`` read by attribute name (t_s, reaction_time_s, eta,
a_driver_mps2, a_machine_mps2, u_mps2, a_mps2, v_mps, v_lead_mps, gap_m, desired_gap_m, e1_m, e2_mps,
adaptive_gains, mode, mode_reason, collision, and any ``*_ms`` latency).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bridge.recording import layout
from bridge.recording.common import Recorder, finite, latency_fields, text_of
from bridge.recording.config import RecordingConfig

# entity path -> field names, first present wins (control.types.ControlState, then ControlStateMsg)
CONTROL_SCALARS: dict[str, tuple[str, ...]] = {
    layout.CONTROL_R: ("reaction_time_s",),
    layout.ETA: ("eta",),
    layout.A_DRIVER: ("a_driver_mps2",),
    layout.A_MACHINE: ("a_machine_mps2",),
    layout.U_APPLIED: ("u_mps2", "a_applied_mps2"),
    layout.A_ACTUAL: ("a_mps2",),
    layout.V_EGO: ("v_mps", "speed_mps"),
    layout.V_LEAD: ("v_lead_mps", "lead_speed_mps"),
    layout.GAP: ("gap_m",),
    layout.DESIRED_GAP: ("desired_gap_m",),
    layout.E1: ("e1_m",),
    layout.E2: ("e2_mps",),
    layout.ESTIMATE_AGE: ("estimate_age_s",),
}
CONTROL_SERIES = {p: layout.SERIES[p] for p in CONTROL_SCALARS}


def first_attr(obj: Any, names: tuple[str, ...]) -> Any:
    """The first of ``names`` that ``obj`` has and is not None (None when none is)."""
    for name in names:
        value = getattr(obj, name, None)
        if value is not None:
            return value
    return None
NOMINAL_MODES = ("nominal", "normal", "shared")


@dataclass(frozen=True)
class _StateItem:
    state: Any
    wall_time_s: float


@dataclass(frozen=True)
class _TextItem:
    text: str
    level: str
    wall_time_s: float


@dataclass(frozen=True)
class _ModeItem:
    t_s: float | None
    old_mode: str | None
    new_mode: str
    reason: str | None
    wall_time_s: float


def gain_items(gains: Any) -> list[tuple[str, float]]:
    """(name, value) of adaptive gains given as a mapping, a dataclass/object, or a sequence (k0, k1, ...)."""
    if gains is None:
        return []
    if isinstance(gains, Mapping):
        pairs = [(str(k), v) for k, v in gains.items()]
    elif hasattr(gains, "__dataclass_fields__") or hasattr(gains, "__dict__"):
        pairs = [(k, v) for k, v in vars(gains).items() if not k.startswith("_")]
    else:
        arr = np.asarray(gains, dtype=np.float64).reshape(-1)
        pairs = [(f"k{i}", v) for i, v in enumerate(arr)]
    out = []
    for name, value in pairs:
        v = finite(value)
        if v is not None:
            out.append((name, v))
    return out


BATCH_ROWS = 50  # steps per send_columns call (0.5 s at 100 Hz)
BATCH_S = 0.25  # and at least this often, s (live viewers stay current)


def step_row(state: Any) -> dict[str, float]:
    """{entity path: value} of one step's finite scalars, gains and latencies."""
    row: dict[str, float] = {}
    for path, names in CONTROL_SCALARS.items():
        v = finite(first_attr(state, names))
        if v is not None:
            row[path] = v
    for name, value in gain_items(first_attr(state, ("adaptive_gains", "gains"))):
        row[f"{layout.GAINS}/{name}"] = value
    for stage, ms in latency_fields(state):
        row[f"{layout.CONTROL_LATENCY}/{stage}"] = ms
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
        if self.enabled:
            self._style(CONTROL_SERIES)

    # --- hot path -----------------------------------------------------------------------------
    def log(self, state: Any, wall_time_s: float | None = None) -> bool:
        """Queue one controller step. False when it was dropped (the logging thread is behind)."""
        if not self.enabled:
            return False
        if wall_time_s is None:
            wall_time_s = finite(getattr(state, "wall_time_s", None)) or time.time()
        return self._submit(_StateItem(state, wall_time_s))

    def log_step(self, msg: Any) -> None:
        """``bridge.controller_node.StepLogger``: one step (a ControlStateMsg or a ControlState)."""
        self.log(msg)

    def log_event(self, text: str, *, warn: bool = False, wall_time_s: float | None = None) -> None:
        """``StepLogger``: a controller event line (mode changes, ...); switches off automatic mode events."""
        if not self.enabled:
            return
        self._auto_mode_events = False
        wall = time.time() if wall_time_s is None else wall_time_s
        self._submit(_TextItem(text, "WARN" if warn else "INFO", wall), droppable=False)

    def log_mode_change(self, new_mode: Any, reason: str | None = None, *, old_mode: Any = None,
                        t_s: float | None = None, wall_time_s: float | None = None) -> None:
        """Queue a fail-safe mode change as a text log entry (never dropped). Mode changes seen in
        successive ``log(state)`` calls are logged automatically until the first explicit call."""
        if not self.enabled:
            return
        self._auto_mode_events = False
        wall = time.time() if wall_time_s is None else wall_time_s
        self._submit(_ModeItem(t_s, None if old_mode is None else text_of(old_mode), text_of(new_mode),
                               reason, wall), droppable=False)

    # --- worker -----------------------------------------------------------------------------
    def _handle(self, item: _StateItem | _ModeItem | _TextItem) -> None:
        if not isinstance(item, _StateItem):
            self._flush()
        if isinstance(item, _TextItem):
            import rerun as rr

            self.stream.set_time(layout.TL_WALL, timestamp=item.wall_time_s)
            self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(item.text, level=item.level))
        elif isinstance(item, _ModeItem):
            self._set_times(item.wall_time_s, item.t_s)
            self._mode_event(item.old_mode if item.old_mode is not None else self._mode, item.new_mode,
                             item.reason)
        else:
            self._handle_state(item)

    def _set_times(self, wall: float, t_s: Any) -> None:
        self.stream.set_time(layout.TL_WALL, timestamp=wall)
        t = finite(t_s)
        if t is not None:
            self.stream.set_time(layout.TL_SIM, duration=t)

    def _flush(self) -> None:
        """Send the buffered steps, one ``send_columns`` per entity (logging thread, or after it ended)."""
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

    def _mode_event(self, old: str | None, new: str, reason: Any) -> None:
        import rerun as rr

        if new == self._mode:
            return
        text = f"mode {old or 'start'} -> {new}" + (f": {reason}" if reason else "")
        self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(text, level=mode_level(new)))
        self._mode = new

    def _handle_state(self, item: _StateItem) -> None:
        import rerun as rr

        st = item.state
        t = finite(first_attr(st, ("t_s", "sim_time_s")))
        row = step_row(st)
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
        mode = getattr(st, "mode", None)
        if mode is not None and self._auto_mode_events:
            self._mode_event(self._mode, text_of(mode), first_attr(st, ("mode_reason", "reason")))
        collided = bool(getattr(st, "collision", False))
        gap_now = finite(getattr(st, "gap_m", None))
        if not hasattr(st, "collision") and gap_now is not None:
            collided = gap_now <= 0.0
        if collided and not self._collided:
            gap = finite(getattr(st, "gap_m", None))
            where = f" (gap {gap:.2f} m)" if gap is not None else ""
            self.stream.log(layout.CONTROL_EVENTS, rr.TextLog(f"collision{where}", level="ERROR"))
            self._collided = True
