"""Process entry point of ``hmvfas control``: the live controller over Zenoh, or the offline replay.

Outputs (``--out``, checked before the run; written atomically): ``control_trace.csv`` (one row per step: the
control_state message fields: mode, reason, hazard, the driver's warning level given, ...; streamed as the steps
run: :mod:`bridge.control_trace`) and ``summary.json`` (control metrics, mode transitions with reasons, steps per
mode / with the hazard flag / per warning level, deadline misses, receive statistics incl. accepted messages by
schema). A failed write ends in one line, exit 1.
A metrics table is printed at the end, also after Ctrl-C (the run is then marked interrupted).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, closing, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from bridge import keys
from bridge.control_trace import TraceWriter, trace_csv
from bridge.controller_node import RunResult, StepDriver, StepLogger, run_live, run_replay, wait_for_estimate
from bridge.errors import BridgeError
from bridge.logs import configure_logging
from bridge.process import StopSignals, check_parent, watch_parent
from bridge.receiver import DriverStateReceiver
from bridge.recording import ControlRecorder
from bridge.recording.config import RecordingConfig
from bridge.schema import ControlStateMsg, encode_control_state
from bridge.settings import load_bridge_config
from bridge.status import ControllerStatus
from bridge.zsession import ZenohOptions, build_config, describe_endpoints, open_session, settings_from_options
from control.config import load_config
from control.csvio import read_reaction_trace
from control.errors import ControlError
from control.infra.atomic import atomic_write
from control.infra.outputs import OutputWriteError, describe_os_error, output_dir_problem
from control.infra.provenance import Invocation
from control.provenance import control_provenance, run_inputs
from control.replay import replay_schedule, shortfall_warning, start_trace
from control.scenarios import load_lead
from control.watchdog import Watchdog

if TYPE_CHECKING:
    from bridge.recording import ControlRecorder
    from control.loop import SharedControlLoop

log = logging.getLogger("hmvfas.controller")


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def metrics_table(summary: dict[str, Any]) -> str:
    m = summary.get("metrics") or {}
    rows = [
        ("scenario / controller", f"{summary['scenario']} / {summary['controller']}"),
        ("mode", summary["run_mode"] + (" (interrupted)" if summary["interrupted"] else "")),
        ("steps run / planned", f"{summary['steps']} / {summary['steps_planned']} (dt {summary['dt_s']} s)"),
        ("collision", _fmt(summary["collision"])),
        ("min gap, m", _fmt(m.get("min_gap_m"))),
        ("max |e1|, m", _fmt(m.get("max_abs_e1_m"))),
        ("settled |e1|, m", _fmt(m.get("settled_abs_e1_m"))),
        ("max |a - aL|, m/s^2", _fmt(m.get("max_abs_accel_error_mps2"))),
        ("|a - aL| excl. 3 s, m/s^2", _fmt(m.get("accel_error_excl_3s_mps2"))),
        ("RMS jerk, m/s^3", _fmt(m.get("rms_jerk_mps3"))),
        ("final adaptive gains", _fmt(m.get("final_adaptive_gains"))),
        ("time in fail-safe, s", f"{summary['failsafe_time_s']:.2f} ({summary['failsafe_steps']} steps)"),
        ("mode transitions", str(len(summary["transitions"]))),
        ("steps per mode", ", ".join(f"{k} {v}" for k, v in summary["mode_steps"].items()) or "-"),
        ("hazard steps", str(summary["hazard_steps"])),
    ]
    if summary["run_mode"] == "live":
        rx = summary["receive"]
        rows += [
            (
                "deadline misses",
                f"{summary['deadline_misses']} ({100 * summary['deadline_miss_ratio']:.3f} %)",
            ),
            ("step start lateness p99, ms", _fmt((summary["start_lateness_p99_s"] or 0.0) * 1e3)),
            ("estimates accepted / rejected", f"{rx.get('accepted', 0)} / {rx.get('rejected', 0)}"),
            ("accepted by schema 1 / 2", " / ".join(str(v) for v in rx.get("accepted_by_schema", {}).values())),
            ("lost / out of order", f"{rx.get('lost', 0)} / {rx.get('out_of_order', 0)}"),
            ("source conflicts (s)", f"{rx.get('source_conflicts', 0)} ({rx.get('source_conflict_s', 0.0):.2f})"),
        ]
    width = max(len(k) for k, _ in rows)
    line = "-" * (width + 40)
    return "\n".join([line, *(f"{k:<{width}}  {v}" for k, v in rows), line])


def _build_loop(
    scenario: str,
    controller: str,
    config: Path | None,
    duration: float | None,
    plant: str = "builtin",
    world: tuple[str, Path] | None = None,
) -> SharedControlLoop:
    """The loop of a run; with ``plant`` "sumo" on a SUMO plant (control.sumo.live), closed by the caller
    through ``loop.plant.close()``."""
    # lazy: loads scipy (start-up time)
    from control.loop import SharedControlLoop

    overrides = {"sim": {"duration_s": float(duration)}} if duration is not None else None
    cfg = load_config(config, overrides)
    if plant == "sumo":
        # lazy: loads scipy (start-up time)
        from control.sumo.runs import live_parts

        lead, sumo = live_parts(cfg, scenario, world)
        return SharedControlLoop(lead, controller, cfg, plant=sumo)
    lead, _ = load_lead(scenario, cfg)
    return SharedControlLoop(lead, controller, cfg)


def _step_logger(recorder: ControlRecorder, loop: SharedControlLoop) -> StepLogger | None:
    """The recorder (None when disabled); on a SUMO plant with the top-down traffic view beside it."""
    if not recorder.enabled:
        return None
    # lazy: loads scipy (start-up time)
    from control.sumo.plant import SumoPlant

    if isinstance(loop.plant, SumoPlant):
        # lazy: loads scipy (start-up time)
        from bridge.recording.traffic import TrafficLogger

        return TrafficLogger(recorder, loop.plant, loop.config.sumo.view_radius_m)
    return recorder


class _Publisher:
    """Publishes each step on hmvfas/<vehicle>/control/state (never blocks the loop: DROP)."""

    def __init__(self, session: Any, vehicle: str) -> None:
        # lazy: loads zenoh (start-up time)
        import zenoh

        self._pub = session.declare_publisher(
            keys.control_state(vehicle),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )

    def __call__(self, msg: ControlStateMsg) -> None:
        self._pub.put(encode_control_state(msg))

    def close(self) -> None:
        self._pub.undeclare()


def replay_control(
    reaction_trace: Path,
    *,
    out: Path,
    scenario: str = "eq62",
    controller: str = "a-ftsmc",
    config: Path | None = None,
    duration: float | None = None,
    stale_limit: float | None = None,
    loop_trace: bool = False,
    trace_start: str = "first-row",
    vehicle: str | None = None,
    bridge_config: Path | None = None,
    recording: RecordingConfig | None = None,
    plant: str = "builtin",
    world: tuple[str, Path] | None = None,
) -> int:
    """``hmvfas control --reaction-trace``: the controller on a recorded estimate, on simulated time (no
    Zenoh); writes ``out`` and prints the metrics table. Returns the exit status (1 after a collision)."""


    check_out_dir(out)
    cfg = load_bridge_config(bridge_config)
    vehicle_id = keys.check_vehicle_id(vehicle or cfg.bridge.vehicle)
    stale = stale_limit if stale_limit is not None else cfg.bridge.stale_limit_s
    loop = _build_loop(scenario, controller, config, duration, plant, world)
    dt = float(loop.dt_s)
    n_steps = int(round(loop.config.sim.duration_s / dt))
    trace = start_trace(read_reaction_trace(reaction_trace), trace_start)
    writer = TraceWriter(out / TRACE_CSV, loop.gain_names)
    with (
        closing(loop.plant),
        _discard_on_error(writer),
        ControlRecorder(recording or RecordingConfig()) as recorder,
    ):
        logger = _step_logger(recorder, loop)
        if not loop_trace:
            warning = shortfall_warning(
                replay_schedule(trace, np.arange(n_steps, dtype=np.float64) * dt, stale_limit_s=stale),
                str(reaction_trace),
            )
            if warning:
                log.warning("%s", warning)
        driver = StepDriver(loop, Watchdog(stale), vehicle=vehicle_id, logger=logger, sink=writer)
        result = run_replay(driver, trace, n_steps, dt, loop_trace=loop_trace)
    info = _RunInfo(scenario, controller, "replay", reaction_trace, stale, 1.0, config, duration)
    return _write_results(out, _summary(info, loop, result, dt), writer)


@dataclass(frozen=True)
class ControlOptions:
    """What ``hmvfas control`` needs (built from its command line by bridge.cli.options); the field names are
    the command's option names. ``reaction_trace`` set: the offline replay (no Zenoh)."""

    out: Path = Path("out/control")
    scenario: str = "eq62"
    controller: str = "a-ftsmc"
    config: Path | None = None  # control configuration
    duration: float | None = None
    time_scale: float = 1.0
    stale_limit: float | None = None
    rt_priority: int = 0
    reaction_trace: Path | None = None
    loop_trace: bool = False
    trace_start: str = "first-row"
    wait_for_vision: float | None = None
    vehicle: str | None = None
    bridge_config: Path | None = None
    exit_with_parent: int | None = None  # set by hmvfas run: the parent's pid
    plant: str = "builtin"  # or "sumo" (--plant)
    world: tuple[str, Path] | None = None  # (ego, sumocfg) of --ego/--sumo-config (control.cli.check_plant_args)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    recording: RecordingConfig = field(default_factory=RecordingConfig)


def main_control(opts: ControlOptions) -> int:
    """``hmvfas control``: the replay of ``opts.reaction_trace``, or the live controller."""
    configure_logging(role="control")  # the level set by hmvfas -v/-q (or the parent's, for a child)
    if opts.reaction_trace is not None:
        return replay_control(
            opts.reaction_trace,
            out=opts.out,
            scenario=opts.scenario,
            controller=opts.controller,
            config=opts.config,
            duration=opts.duration,
            stale_limit=opts.stale_limit,
            loop_trace=opts.loop_trace,
            trace_start=opts.trace_start,
            vehicle=opts.vehicle,
            bridge_config=opts.bridge_config,
            recording=opts.recording,
            plant=opts.plant,
            world=opts.world,
        )
    return _control_live(opts)


def _control_live(opts: ControlOptions) -> int:
    """The live controller: wait for vision, run the scenario in real time, write the results (each resource
    entered on one ExitStack in the order it must be released: plant, trace writer, recorder, session,
    receiver, publisher, status line)."""
    check_out_dir(opts.out)
    cfg = load_bridge_config(opts.bridge_config)
    vehicle = keys.check_vehicle_id(opts.vehicle or cfg.bridge.vehicle)
    stale = opts.stale_limit if opts.stale_limit is not None else cfg.bridge.stale_limit_s
    wait_s = opts.wait_for_vision if opts.wait_for_vision is not None else cfg.bridge.wait_for_vision_s
    loop = _build_loop(opts.scenario, opts.controller, opts.config, opts.duration, opts.plant, opts.world)
    dt = float(loop.dt_s)
    n_steps = int(round(loop.config.sim.duration_s / dt))
    signals = StopSignals().install()  # signals.by: the signal that stopped the run (its summary's stopped_by)
    stop = signals.event
    if opts.rt_priority:
        _set_realtime(int(opts.rt_priority))  # before any thread exists: Zenoh's and Rerun's threads inherit it
    writer = TraceWriter(opts.out / TRACE_CSV, loop.gain_names)
    with ExitStack() as stack:
        stack.enter_context(closing(loop.plant))
        stack.enter_context(_discard_on_error(writer))
        recorder = stack.enter_context(ControlRecorder(opts.recording))
        logger = _step_logger(recorder, loop)

        zsettings = settings_from_options(opts.zenoh, cfg.zenoh.lease_ms, role="controller")
        session = open_session(zsettings)
        stack.callback(session.close)
        receiver = DriverStateReceiver(vehicle, clock_window_s=cfg.bridge.clock_window_s)
        receiver.attach(session)
        stack.callback(receiver.detach)
        publish = None
        if cfg.bridge.publish_control:
            pub = _Publisher(session, vehicle)
            stack.callback(pub.close)
            publish = pub
        check_parent(opts.exit_with_parent)
        watch_parent(opts.exit_with_parent, lambda: signals.stop("parent_gone"))
        log.info(
            "session %s; waiting up to %.0f s for the first valid estimate",
            describe_endpoints(build_config(zsettings)),
            wait_s,
        )
        waited = wait_for_estimate(receiver, session, wait_s, stop)
        without_vision = receiver.snapshot().last_valid_recv_s is None
        if without_vision and not stop.is_set():
            log.warning(
                "no valid estimate from vision after %.1f s: starting without vision, in fail-safe until one "
                "arrives (summary.json: started_without_vision)",
                waited,
            )
        # a one-line status on a terminal, for a process of its own (hmvfas run's two children share one)

        status = ControllerStatus(receiver, session, n_steps * dt, opts.exit_with_parent is None, publish)
        driver = StepDriver(loop, Watchdog(stale), vehicle=vehicle, logger=logger, publish=status.publish, sink=writer)
        driver.result.waited_for_vision_s = waited
        driver.result.started_without_vision = without_vision
        status.start(driver.result)
        stack.callback(status.close)
        log.info(
            "running %s with %s: %d steps of %.0f ms (time scale %g)",
            opts.scenario,
            opts.controller,
            n_steps,
            dt * 1e3,
            opts.time_scale,
        )
        # the loop needs the GIL back quickly from the Zenoh callback and logging threads (default 5 ms)
        sys.setswitchinterval(0.0005)
        result = run_live(driver, receiver, n_steps, dt / opts.time_scale, stop)
    info = _RunInfo(opts.scenario, opts.controller, "live", None, stale, opts.time_scale, opts.config, opts.duration)
    summary = _summary(info, loop, result, dt)
    # why the run ended early: SIGINT, SIGTERM, parent_gone or collision; None when the scenario ran to its end
    summary["stopped_by"] = signals.by or ("collision" if result.collided else None)
    rc = _write_results(opts.out, summary, writer)
    return 143 if rc == 130 and signals.by == "SIGTERM" else rc


TRACE_CSV = "control_trace.csv"
SUMMARY_JSON = "summary.json"


def check_out_dir(out: Path) -> None:
    """Refuse an output folder that cannot be written before any work starts (one line, exit 2)."""
    problem = output_dir_problem(out)
    if problem is not None:
        raise BridgeError(problem)


@contextmanager
def _discard_on_error(writer: TraceWriter) -> Iterator[None]:
    """Remove the trace's work file when the run fails before it could be committed."""
    try:
        yield
    except BaseException:
        writer.discard()
        raise


def _write_results(out: Path, summary: dict[str, Any], writer: TraceWriter) -> int:
    """Commit control_trace.csv (streamed during the run), write summary.json, print the metrics table;
    the exit status. A failed write raises :class:`OutputWriteError` (exit 1) after the summary is tried."""
    trace_error: OutputWriteError | None = None
    try:
        writer.close()
    except OutputWriteError as exc:
        trace_error = exc
        summary["trace_error"] = str(exc)
    try:
        atomic_write(out / SUMMARY_JSON, json.dumps(summary, indent=2, allow_nan=False, default=str) + "\n")
    except OSError as exc:
        raise OutputWriteError(
            f"cannot write {out / SUMMARY_JSON}: {describe_os_error(exc)}" + (f"; {trace_error}" if trace_error else "")
        ) from None
    print(metrics_table(summary))
    if trace_error is not None:
        raise trace_error
    print(f"hmvfas control: results in {out} ({SUMMARY_JSON}, {TRACE_CSV})")
    if summary["collision"]:
        return 1
    return 130 if summary["interrupted"] else 0


def _set_realtime(priority: int) -> None:
    """SCHED_FIFO for this process's threads: called before Zenoh and Rerun start theirs, which inherit it.

    The loop sleeps between steps and the whole process uses a few % of one core, so it cannot starve the
    machine (and Linux throttles real-time tasks at 95 % of each second anyway).
    """
    if not 1 <= priority <= 99:
        raise BridgeError(f"--rt-priority must be in 1..99, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        log.warning("could not set SCHED_FIFO priority %d (%s): normal scheduling", priority, exc)
    else:
        log.info("controller runs with SCHED_FIFO priority %d", priority)


@dataclass(frozen=True)
class _RunInfo:
    """How a controller run was started (the summary's header)."""

    scenario: str
    controller: str
    run_mode: Literal["live", "replay"]
    reaction_trace: Path | None
    stale_limit_s: float
    time_scale: float
    config_file: Path | None = None  # --config (the provenance's)
    duration_s: float | None = None  # --duration, an override of sim.duration_s


def _summary(info: _RunInfo, loop: SharedControlLoop, result: RunResult, dt: float) -> dict[str, Any]:
    s = result.summary(dt)
    try:
        metrics = loop.metrics().to_json()
    except ControlError:
        metrics = None
    s.update(
        {
            "scenario": info.scenario,
            "controller": info.controller,
            "run_mode": info.run_mode,
            "reaction_trace": None if info.reaction_trace is None else str(info.reaction_trace),
            "stale_limit_s": info.stale_limit_s,
            "time_scale": info.time_scale,
            "metrics": _finite_json(metrics),
            "finished_at_wall_s": time.time(),
            "plant": loop.plant.name,
            "traffic": loop.plant.traffic,
            "provenance": _provenance(info, loop),
        }
    )
    # lazy: loads scipy (start-up time)
    from control.sumo.plant import SumoPlant

    if isinstance(loop.plant, SumoPlant):  # collisions among SUMO traffic (the ego's own is "collision")
        s["sumo_collisions"] = [
            {"t_s": round(c.t_s, 3), "collider": c.collider, "victim": c.victim, "type": c.kind}
            for c in loop.plant.collisions
        ]
    return s


def _provenance(info: _RunInfo, loop: SharedControlLoop) -> dict[str, Any]:

    overrides = () if info.duration_s is None else (f"sim.duration_s={float(info.duration_s)!r}",)
    invocation = Invocation("control", None if info.config_file is None else str(info.config_file), overrides)
    return control_provenance(loop.config, invocation, run_inputs(info.scenario, info.reaction_trace))


def _finite_json(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_json(v) for v in obj]
    return obj


__all__ = ["main_control", "metrics_table", "replay_control", "trace_csv"]
