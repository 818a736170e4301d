"""The one semantics of replaying a recorded reaction-time trace (``simulate --reaction-trace`` and
``control --reaction-trace`` both use :func:`replay_schedule`, so they give the same run for the same trace).

Rules, for step times ``t`` of the scenario:

- **time origin** (``start``, :data:`TRACE_STARTS`): ``first-row`` (the default): the trace's first row is t = 0
  (whatever its timestamp says; a dms ``frames.csv`` starts at the clip's clock) and the rows before the first
  known R are kept: R is unknown there (fail-safe), the scenario runs through the calibration.
  ``first-estimate``: t = 0 at the first row with a known R, the rows before it dropped (:func:`start_trace`): what
  a live controller saw that waited for its first valid estimate before its scenario started (``hmvfas run``,
  ``hmvfas control --wait-for-vision``), so the replay of a live run's ``frames.csv`` starts where the live run
  did (``hmvfas demo`` compares the two). A trace without any known R starts at its first row either way.
- **inside the trace**: R is the newest row at or before t (zero-order hold), unknown where that row's R is
  empty/NaN, and unknown where the newest *known* R is older than ``stale_limit_s`` (a gap in the trace: the
  live watchdog's rule, :func:`control.watchdog.assess`).
- **past the end** (t >= last row + one frame period, the median row spacing): R is unknown, i.e. fail-safe
  (eta = 1). A recording that stopped says nothing about the driver after it; holding its last R would claim
  knowledge nobody has, and the live controller likewise goes to fail-safe when the vision process ends.
- ``loop``: the trace repeats with period ``span_s`` (``control --loop-trace``); it never ends.
- **driver states** (a trace with the state columns of a dms ``frames.csv``, :data:`control.csvio.CONDITION_COLUMNS`):
  the step's condition is the newest row's, by the same rule: None where that row has no states, where the
  newest row is older than ``stale_limit_s`` (a gap: the live rule of :func:`bridge.condition.step_condition`,
  whose newest message must be current) and past the end. A row with states but R unknown still gives its
  condition (an unobserved or unresponsive driver has no R), as live. A trace without the columns gives None at
  every step: R alone decides (schema-1 behaviour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.csvio import ReactionTrace
from control.errors import ControlError
from control.types import TRACE_STARTS, DriverCondition

DEFAULT_STALE_LIMIT_S = 0.5  # the same default as [bridge] stale_limit_s (a test keeps them equal)
_EPS_S = 1e-9  # a row at t counts at step time t (float noise of k * dt)


@dataclass(frozen=True)
class ReplaySchedule:
    """Per step: ``reaction_s`` the R to use (NaN = unknown -> fail-safe), ``row_r_s`` the R of the newest row
    (NaN if unknown or none), ``valid_time_s`` the time of the newest known R (NaN: none yet), ``ended`` past
    the end of the trace, ``condition_row`` the row of the step's driver condition (-1: None; see
    :func:`step_conditions`). ``span_s``: the trace covers [0, span_s)."""

    times_s: NDArray[np.float64]
    reaction_s: NDArray[np.float64]
    row_r_s: NDArray[np.float64]
    valid_time_s: NDArray[np.float64]
    ended: NDArray[np.bool_]
    span_s: float
    stale_limit_s: float
    condition_row: NDArray[np.int64]  # the row whose driver condition the step gets, -1: none (see the rules)


def start_trace(trace: ReactionTrace, start: str = "first-row") -> ReactionTrace:
    """The trace from its time origin (see the module's rules): unchanged for ``first-row``; for
    ``first-estimate`` the rows from the first known R on, their times shifted so that it is t = 0."""
    if start not in TRACE_STARTS:
        raise ControlError(f"unknown trace start {start!r}: choose one of {', '.join(TRACE_STARTS)}")
    known = np.flatnonzero(np.isfinite(trace.r_s))
    if start == "first-row" or known.size == 0 or known[0] == 0:
        return trace
    i = int(known[0])
    return ReactionTrace(
        t_s=trace.t_s[i:] - trace.t_s[i],
        r_s=trace.r_s[i:],
        source=trace.source,
        conditions=None if trace.conditions is None else trace.conditions[i:],
    )


def trace_span_s(trace: ReactionTrace, single_row_period_s: float = DEFAULT_STALE_LIMIT_S) -> float:
    """Time covered by the trace: its last row plus one frame period (the median spacing of its rows;
    ``single_row_period_s`` for a trace of one row)."""
    t = trace.t_s - trace.t_s[0]
    if t.shape[0] < 2:
        return single_row_period_s
    return float(t[-1]) + float(np.median(np.diff(t)))


def replay_schedule(
    trace: ReactionTrace,
    times_s: NDArray[np.float64],
    *,
    stale_limit_s: float = DEFAULT_STALE_LIMIT_S,
    loop: bool = False,
) -> ReplaySchedule:
    """R at each of ``times_s`` under the rules of this module (``trace.t_s`` starts at 0, as
    :func:`control.csvio.read_reaction_trace` gives it)."""
    t = trace.t_s - trace.t_s[0]
    r = trace.r_s
    n = t.shape[0]
    span = trace_span_s(trace, stale_limit_s)
    times = np.asarray(times_s, dtype=np.float64)
    if loop and span > 0.0:
        cycle = np.floor((times + _EPS_S) / span)
        local = times - cycle * span
        ended = np.zeros(times.shape, dtype=bool)
    else:
        cycle = np.zeros(times.shape)
        local = times
        ended = times >= span - _EPS_S
    idx = np.searchsorted(t, local + _EPS_S, side="right") - 1  # newest row at or before t (-1: none)
    known = np.isfinite(r)
    last_known = np.maximum.accumulate(np.where(known, np.arange(n), -1))  # newest known row <= i
    row_r = np.where(idx >= 0, r[np.clip(idx, 0, n - 1)], math.nan)
    lk = np.where(idx >= 0, last_known[np.clip(idx, 0, n - 1)], -1)
    valid_t = np.where(lk >= 0, t[np.clip(lk, 0, n - 1)] + cycle * span, math.nan)
    if loop and n and last_known[-1] >= 0:  # no known row yet in this cycle: the previous cycle's last one
        prev = (lk < 0) & (cycle > 0)
        valid_t = np.where(prev, t[last_known[-1]] + (cycle - 1) * span, valid_t)
    fresh = np.isfinite(valid_t) & ~((times - valid_t) > stale_limit_s)
    reaction = np.where(known[np.clip(idx, 0, n - 1)] & (idx >= 0) & fresh & ~ended, row_r, math.nan)
    row_t = np.where(idx >= 0, t[np.clip(idx, 0, n - 1)] + cycle * span, math.nan)
    has_state = np.zeros(n, dtype=bool)
    if trace.conditions is not None:
        has_state = np.array([c is not None for c in trace.conditions], dtype=bool)
    row_current = (idx >= 0) & ~((times - row_t) > stale_limit_s) & ~ended
    cond_row = np.where(row_current & has_state[np.clip(idx, 0, n - 1)], idx, -1).astype(np.int64)
    return ReplaySchedule(
        times_s=times,
        reaction_s=reaction,
        row_r_s=np.where(ended, math.nan, row_r),
        valid_time_s=valid_t,
        ended=ended,
        span_s=span,
        stale_limit_s=stale_limit_s,
        condition_row=cond_row,
    )


def step_conditions(trace: ReactionTrace, schedule: ReplaySchedule) -> list[DriverCondition | None] | None:
    """The driver condition of each step of ``schedule`` (None where the rules give none); None for a trace
    without the state columns."""
    if trace.conditions is None:
        return None
    conds = trace.conditions
    return [None if i < 0 else conds[i] for i in schedule.condition_row.tolist()]


def shortfall_warning(schedule: ReplaySchedule, source: str) -> str | None:
    """The one-line warning when the trace ends before the scenario does (None when it covers it)."""
    if not schedule.ended.any():
        return None
    end_s = float(schedule.times_s[-1]) if schedule.times_s.size else 0.0
    return (
        f"reaction trace {source} covers {schedule.span_s:.2f} s, the scenario runs to t = {end_s:.2f} s: "
        f"R unknown (fail-safe) from t = {schedule.span_s:.2f} s"
    )
