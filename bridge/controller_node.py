"""The controller process: the shared-control loop paced in real time, fed by the freshest valid estimate.

Each step (default 10 ms of simulation time, ``period = dt / time_scale`` of wall time):

1. take a :class:`~bridge.receiver.Snapshot` of the receiver (newest valid message, when it arrived, whether
   the vision liveliness token exists, and whether two streams claim the source: then the step is fail-safe
   with that reason and no estimate or condition is used);
2. the watchdog turns it into a mode: ``normal`` with the estimate's R, or ``failsafe`` (the loop is
   stepped with R = None, which the control loop declares as full machine authority, eta = 1) when the
   estimate is older than the stale limit (default 0.5 s), unknown, or the vision token is gone;
3. step the control loop with that R and the driver condition of the current estimate (a schema-2 message's
   driver states; None for schema 1 or when the newest message is older than the stale limit or the vision
   token is gone: :func:`bridge.condition.step_condition`), publish the controller state, hand it to the
   optional logger;
4. sleep until the next absolute deadline (never a busy wait, so Zenoh's callback threads keep the GIL).

A step that finishes after the start of the next period is a deadline miss (counted; the loop then runs the
late steps at once, so simulation time stays exact and the run ends at most a few periods late).
Mode changes are logged as one line each and kept in the summary. The same :class:`StepDriver` runs the
offline replay of a recorded estimate (``hmvfas control --reaction-trace frames.csv``) on a simulated clock.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from bridge.condition import step_condition
from bridge.receiver import DriverStateReceiver, Snapshot
from bridge.schema import ControlStateMsg
from control.csvio import ReactionTrace
from control.infra.histogram import LogHistogram
from control.replay import replay_schedule, step_conditions
from control.types import FAILSAFE, NORMAL, ControlState, DriverCondition, Mode, ModeChange, gain_names
from control.watchdog import Watchdog

log = logging.getLogger("hmvfas.controller")

TRACE_ENDED = "past the end of the reaction trace"
FREEZE_EVERY = 100  # steps between gc.freeze() calls in the live loop


class StepLoop(Protocol):
    """control.loop.SharedControlLoop: one step of plant and controllers for a given R (None = fail-safe)."""

    def step(
        self, reaction_time_s: float | None, reason: str | None, condition: DriverCondition | None = None
    ) -> ControlState: ...

    @property
    def last_transition(self) -> ModeChange | None:
        """The loop's mode change at its last step (its reason names why, also for a change back to normal)."""
        ...


class StepLogger(Protocol):
    """What the controller hands each step to (e.g. the Rerun controller logger)."""

    def log_step(self, msg: ControlStateMsg) -> None: ...

    def log_event(self, text: str, *, warn: bool = False, sim_time_s: float | None = None) -> None: ...


def to_message(
    state: ControlState,
    *,
    vehicle: str,
    seq: int,
    wall_time_s: float,
    reaction_time_s: float | None,
    mode: Mode,
    reason: str | None,
    estimate_age_s: float | None,
    condition: DriverCondition | None = None,
) -> ControlStateMsg:
    """Map one :class:`control.types.ControlState` to the wire message, field by field under the same name
    (non-finite values become 0 / None; ``mode``, ``reason`` and the R used are the driver's decision)."""

    def fin(x: float) -> float:
        return x if math.isfinite(x) else 0.0

    return ControlStateMsg(
        vehicle=vehicle,
        seq=seq,
        sim_time_s=fin(state.sim_time_s),
        wall_time_s=wall_time_s,
        reaction_time_s=reaction_time_s,
        eta=min(max(fin(state.eta), 0.0), 1.0),
        a_driver_mps2=fin(state.a_driver_mps2),
        a_machine_mps2=fin(state.a_machine_mps2),
        a_applied_mps2=fin(state.a_applied_mps2),
        a_mps2=fin(state.a_mps2),
        speed_mps=fin(state.speed_mps),
        lead_speed_mps=fin(state.lead_speed_mps),
        gap_m=fin(state.gap_m),
        desired_gap_m=fin(state.desired_gap_m),
        e1_m=fin(state.e1_m),
        e2_mps=fin(state.e2_mps),
        gains={name: g for name, g in zip(gain_names(len(state.gains)), state.gains, strict=True) if math.isfinite(g)},
        mode=mode,
        reason=reason,
        estimate_age_s=None if estimate_age_s is None or not math.isfinite(estimate_age_s) else estimate_age_s,
        hazard=state.hazard,
        warning_level=None if condition is None else condition.warning_level,
    )


@dataclass(frozen=True)
class StepModeChange:
    """A mode change of the step driver: the control record (``change.t_s`` is sim time) and where in the run
    it happened."""

    step: int
    wall_time_s: float
    clock_s: float  # the driver's clock (time.monotonic() live, simulated time in replay), s
    change: ModeChange

    def as_dict(self) -> dict[str, Any]:
        """The summary's row: step, sim_time_s, wall_time_s, clock_s, from_mode, to_mode, reason."""
        c = self.change
        return {
            "step": self.step,
            "sim_time_s": c.t_s,
            "wall_time_s": self.wall_time_s,
            "clock_s": self.clock_s,
            "from_mode": c.from_mode,
            "to_mode": c.to_mode,
            "reason": c.reason,
        }


@dataclass
class RunResult:
    """Everything one controller run produced, in bounded memory: counters and a lateness histogram; the rows
    themselves go to the driver's ``sink`` as they are made (e.g. :class:`bridge.control_trace.TraceWriter`)."""

    transitions: list[StepModeChange] = field(default_factory=list)
    steps: int = 0
    steps_planned: int = 0
    failsafe_steps: int = 0
    min_gap_m: float | None = None
    last_sim_time_s: float | None = None
    deadline_misses: int = 0
    # step start - its deadline, s (live only): 1 % / 1 us bins, see control.infra.histogram
    start_lateness: LogHistogram = field(default_factory=LogHistogram)
    interrupted: bool = False
    collided: bool = False
    mode_steps: dict[str, int] = field(default_factory=dict)  # steps in each mode
    hazard_steps: int = 0  # steps with the hazard flag set
    warning_level_steps: dict[str, int] = field(default_factory=dict)  # steps per driver warning level given
    receive: dict[str, Any] = field(default_factory=dict)
    waited_for_vision_s: float = 0.0
    started_without_vision: bool = False  # the wait for the first valid estimate ended without one

    def count(self, msg: ControlStateMsg) -> None:
        """Add one step's row to the counters."""
        self.steps += 1
        self.failsafe_steps += msg.mode == FAILSAFE
        self.min_gap_m = msg.gap_m if self.min_gap_m is None else min(self.min_gap_m, msg.gap_m)
        self.last_sim_time_s = msg.sim_time_s
        self.mode_steps[msg.mode] = self.mode_steps.get(msg.mode, 0) + 1
        self.hazard_steps += msg.hazard
        if msg.warning_level is not None:
            self.warning_level_steps[msg.warning_level] = self.warning_level_steps.get(msg.warning_level, 0) + 1

    def summary(self, dt_s: float) -> dict[str, Any]:
        late = self.start_lateness
        return {
            "steps": self.steps,
            "steps_planned": self.steps_planned,
            "dt_s": dt_s,
            "interrupted": self.interrupted,
            "collision": self.collided,
            "min_gap_m": self.min_gap_m,
            "failsafe_steps": self.failsafe_steps,
            "failsafe_time_s": self.failsafe_steps * dt_s,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_ratio": self.deadline_misses / self.steps if self.steps else 0.0,
            "start_lateness_p50_s": late.quantile(0.5),
            "start_lateness_p99_s": late.quantile(0.99),
            "start_lateness_max_s": late.max,
            "start_lateness_resolution": f"{late.rel:.0%} of the value or {late.floor_s * 1e6:g} us",
            "waited_for_vision_s": self.waited_for_vision_s,
            "started_without_vision": self.started_without_vision,
            "transitions": [t.as_dict() for t in self.transitions],
            "mode_steps": dict(self.mode_steps),
            "hazard_steps": self.hazard_steps,
            "warning_level_steps": dict(self.warning_level_steps),
            "receive": self.receive,
        }


class StepDriver:
    """Watchdog + control loop + bookkeeping for one step; shared by the live run and the replay."""

    def __init__(
        self,
        loop: StepLoop,
        watchdog: Watchdog,
        *,
        vehicle: str,
        logger: StepLogger | None = None,
        publish: Callable[[ControlStateMsg], None] | None = None,
        sink: Callable[[ControlStateMsg], None] | None = None,
    ) -> None:
        """``sink`` receives every row (the trace writer; a list's ``append`` in tests)."""
        self.loop = loop
        self.sink = sink
        self.watchdog = watchdog
        self.vehicle = vehicle
        self.logger = logger
        self.publish = publish
        self.result = RunResult()
        self._mode: Mode | None = None

    def step(
        self,
        k: int,
        clock_s: float,
        wall_time_s: float,
        reaction_time_s: float | None,
        last_valid_s: float | None,
        vision_alive: bool,
        condition: DriverCondition | None = None,
        *,
        reason: str | None = None,
    ) -> ControlStateMsg:
        """One step; ``condition``: the driver states of the current estimate (None: unknown or schema 1; the
        caller applies :func:`bridge.condition.step_condition`), handed to the loop unchanged; ``reason`` forces
        fail-safe with that reason (e.g. past the end of a replayed trace)."""
        mode, why = self.watchdog.evaluate(clock_s, last_valid_s, reaction_time_s, vision_alive)
        if reason is not None:
            mode, why = FAILSAFE, reason
        reason = why
        r_used = reaction_time_s if mode == NORMAL else None
        state = self.loop.step(r_used, None if mode == NORMAL else (reason or "fail-safe"), condition=condition)
        if state.mode != mode:  # the loop is the authority on what it applied (e.g. it rejected the R)
            mode, reason = state.mode, state.reason or reason
            r_used = None if mode == FAILSAFE else r_used
        age = None if last_valid_s is None else max(clock_s - last_valid_s, 0.0)
        msg = to_message(
            state,
            vehicle=self.vehicle,
            seq=k,
            wall_time_s=wall_time_s,
            reaction_time_s=r_used,
            mode=mode,
            reason=reason if mode != NORMAL else None,
            estimate_age_s=age,
            condition=condition,
        )
        if mode != self._mode:
            why = reason if mode != NORMAL else None
            loop_change = self.loop.last_transition
            if why is None and loop_change is not None and loop_change.to_mode == mode:
                why = loop_change.reason  # e.g. "driver responsive for 3 s", "estimate valid again"
            change = ModeChange(msg.sim_time_s, self._mode or "start", mode, why)
            self.result.transitions.append(StepModeChange(k, wall_time_s, clock_s, change))
            text = f"t={msg.sim_time_s:.2f} s: {change.message}"
            log.log(logging.WARNING if mode != NORMAL else logging.INFO, text)
            if self.logger is not None:
                self.logger.log_event(text, warn=mode != NORMAL, sim_time_s=msg.sim_time_s)
            self._mode = mode
        self.result.count(msg)
        if self.sink is not None:
            self.sink(msg)
        if state.collision or msg.gap_m <= 0.0:
            self.result.collided = True
        if self.publish is not None:
            self.publish(msg)
        if self.logger is not None:
            self.logger.log_step(msg)
        return msg


def wait_for_estimate(
    receiver: DriverStateReceiver,
    session: Any,
    timeout_s: float,
    stop: threading.Event,
    report_every_s: float = 5.0,
) -> float:
    """Wait until a valid estimate arrives (asking the queryable now and then), saying on stderr every
    ``report_every_s`` that it still waits; returns the time waited, s."""
    t0 = time.monotonic()
    next_query = t0
    next_report = t0 + report_every_s
    while not stop.is_set():
        now = time.monotonic()
        if receiver.snapshot().last_valid_recv_s is not None or now - t0 >= timeout_s:
            break
        if now >= next_query:
            receiver.fetch_latest(session, timeout_s=0.2)
            next_query = time.monotonic() + 0.5
        if now >= next_report:
            snap = receiver.snapshot()
            heard = "its token is there but no valid estimate yet" if snap.vision_alive else "nothing heard from it"
            log.info("waiting for vision (%.0f s of at most %.0f s): %s", now - t0, timeout_s, heard)
            next_report += report_every_s
        stop.wait(0.02)
    return time.monotonic() - t0


def run_live(
    driver: StepDriver, receiver: DriverStateReceiver, n_steps: int, period_s: float, stop: threading.Event
) -> RunResult:
    """Pace ``n_steps`` steps in real time (absolute deadlines, sleep-based) until done or ``stop`` is set.

    Every ``FREEZE_EVERY`` steps the objects that survived so far are moved to the garbage collector's
    permanent generation (``gc.freeze``), so a full collection never rescans the long-lived objects (modules,
    Zenoh and Rerun state): a gen-2 pass once took tens of ms, more than a period. The run keeps no step
    history (rows go to the driver's sink, statistics are counters and a histogram), so memory stays flat.
    """
    res = driver.result
    res.steps_planned = n_steps
    gc.collect()
    gc.freeze()
    t0 = time.monotonic()
    for k in range(n_steps):
        if stop.is_set():
            res.interrupted = True
            break
        if k % FREEZE_EVERY == FREEZE_EVERY - 1:
            gc.freeze()
        deadline = t0 + k * period_s
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        start = time.monotonic()
        res.start_lateness.add(max(start - deadline, 0.0))
        snap: Snapshot = receiver.snapshot()
        r = snap.latest.reaction_time_s if snap.latest is not None else None
        cond = step_condition(snap.latest, snap.latest_recv_s, start, snap.vision_alive, driver.watchdog.stale_limit_s)
        if snap.conflict is not None:  # two streams claim the source: neither is used (bridge.follow)
            r, cond = None, None
        msg = driver.step(
            k, start, time.time(), r, snap.last_valid_recv_s, snap.vision_alive, cond, reason=snap.conflict
        )
        if time.monotonic() > deadline + period_s:
            res.deadline_misses += 1
        if res.collided:
            log.error("collision at t=%.2f s: stopping", msg.sim_time_s)
            break
    res.receive = receiver.stats()
    gc.unfreeze()
    return res


def run_replay(
    driver: StepDriver,
    trace: ReactionTrace,
    n_steps: int,
    dt_s: float,
    *,
    loop_trace: bool = False,
) -> RunResult:
    """Re-run the controller on a recorded estimate, on simulated time, by the replay rules of
    :mod:`control.replay` (the same as ``hmvfas simulate --reaction-trace``): the first row is t = 0, at step k
    (t = k dt) the estimate is the newest row with time <= t, the watchdog sees the time of the newest known R
    as the arrival time of the last valid estimate (gaps longer than the stale limit and unknown rows give
    fail-safe exactly as a live run would), and past the end of the trace the step is fail-safe ("past the end
    of the reaction trace"). A trace with driver states (a dms frames.csv) gives each step the condition of
    :func:`control.replay.step_conditions` (None in a gap and past the end). ``loop_trace`` repeats the trace
    (like --loop)."""
    res = driver.result
    res.steps_planned = n_steps
    times = np.arange(n_steps, dtype=np.float64) * dt_s
    sched = replay_schedule(trace, times, stale_limit_s=driver.watchdog.stale_limit_s, loop=loop_trace)
    row_r = sched.row_r_s.tolist()
    valid_t = sched.valid_time_s.tolist()
    ended = sched.ended.tolist()
    conds = step_conditions(trace, sched)
    for k in range(n_steps):
        now = float(times[k])
        r = None if math.isnan(row_r[k]) else row_r[k]
        last_valid = None if math.isnan(valid_t[k]) else valid_t[k]
        cond = None if conds is None else conds[k]
        driver.step(k, now, now, r, last_valid, True, cond, reason=TRACE_ENDED if ended[k] else None)
        if res.collided:
            break
    return res
