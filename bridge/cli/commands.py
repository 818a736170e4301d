"""Sub-commands owned by the bridge: ``control``, ``vision``, ``run`` and ``router`` (``demo``: :mod:`.demo`).

``vision`` and ``run`` take SOURCE and its options exactly as ``hmvfas dms`` does
(:func:`dms.pipeline_cli.add_source_arguments`: a bare integer is a camera, ``--config`` the dms
configuration, ``--device``); ``run`` names the controller's configuration ``--control-config``.
Heavy imports (zenoh, torch, rerun) happen inside the handlers so ``hmvfas --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bridge.auth import add_auth_arguments
from bridge.auth import register as register_auth
from bridge.cli.arguments import add_rerun_arguments, add_set_argument, add_zenoh_arguments
from bridge.errors import BridgeError
from control.types import TRACE_STARTS
from dms.pipeline_cli import add_source_arguments


def positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _add_rerun(p: argparse.ArgumentParser) -> None:
    add_rerun_arguments(p)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=None, help="vehicle id used in the key expressions (default: ego)")
    p.add_argument(
        "--bridge-config",
        type=Path,
        default=None,
        metavar="PATH.toml",
        help="bridge settings (stale limit, lease, ...; python -m bridge.settings prints them)",
    )
    p.add_argument("--exit-with-parent", type=int, default=None, help=argparse.SUPPRESS)


def _add_control_options(p: argparse.ArgumentParser, rt_priority: int = 0, config_flag: str = "--config") -> None:
    """The controller's options; ``run`` names its configuration ``--control-config`` (``--config`` is the
    dms configuration there, as for ``dms`` and ``vision``)."""
    p.add_argument(
        "--scenario", default="eq62", help="lead profile: eq62 (default), sudden, or a PATH.csv lead profile"
    )
    p.add_argument(
        "--controller",
        default="a-ftsmc",
        help="machine controller (default a-ftsmc; see `hmvfas simulate --help` for the list)",
    )
    p.add_argument(
        config_flag,
        type=Path,
        default=None,
        metavar="PATH.toml",
        help="control configuration (hmvfas simulate --print-config prints it)",
    )
    p.add_argument(
        "--duration",
        type=positive,
        default=None,
        metavar="S",
        help="scenario length in simulation seconds (default: the config's sim.duration_s, 100 s)",
    )
    p.add_argument(
        "--time-scale",
        type=positive,
        default=1.0,
        metavar="X",
        help="simulation seconds per wall-clock second (default 1 = real time; 2 runs twice as fast: "
        "the stale limit stays in wall-clock seconds)",
    )
    p.add_argument(
        "--stale-limit",
        type=positive,
        default=None,
        metavar="S",
        help="fail-safe when the newest valid R is older than this (wall-clock s, default 0.5)",
    )
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.cli import add_plant_args

    add_plant_args(p)
    p.add_argument(
        "--rt-priority",
        type=int,
        default=rt_priority,
        metavar="N",
        help="run the controller process with SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE, else a "
        f"warning and normal scheduling; 0 = normal scheduling; default {rt_priority})",
    )


def register(sub: Any) -> None:
    """The bridge's sub-commands on ``sub`` (the ``hmvfas`` sub-parsers), one function each, and ``auth``."""
    _register_control(sub)
    _register_vision(sub)
    _register_run(sub)
    _register_router(sub)
    register_auth(sub)  # hmvfas auth init


def _register_control(sub: Any) -> None:
    c = sub.add_parser(
        "control",
        help="the controller process: shared vehicle-following control fed by R over Zenoh",
        description="Run the vehicle-following loop at its step (10 ms) paced in real time, using the "
        "freshest valid driver reaction time R received over Zenoh (key hmvfas/<vehicle>/driver/state). "
        "When the estimate is stale, unknown, or the vision liveliness token is gone, the controller enters "
        "fail-safe (eta = 1) within the stale limit and leaves it when fresh estimates return. "
        "Driver states (driver_state schema 2) raise eta; an unresponsive driver starts the minimum-risk "
        "manoeuvre (mrm, then held_stop, hazard on) until the driver is responsive for [response] release_s. "
        "With --reaction-trace it replays a "
        "recorded frames.csv offline (no Zenoh, simulated clock). Prints a metrics table at the end; on a "
        "terminal a status line shows time, mode, R, eta, vision liveliness, peers and deadline misses. Exit "
        "status: 0 done, 1 collision, 2 bad input, 130 Ctrl-C, 143 SIGTERM.",
    )
    _add_control_options(c)
    c.add_argument(
        "--reaction-trace",
        type=Path,
        default=None,
        metavar="PATH.csv",
        help="offline replay: R from a CSV (timestamp_s/t_s, reaction_time_s; empty = unknown) and the driver "
        "states of a dms frames.csv when it has them; the first row is t = 0 and past its end R and states are "
        "unknown (fail-safe), as in hmvfas simulate --reaction-trace",
    )
    c.add_argument("--loop-trace", action="store_true", help="repeat the --reaction-trace (as --loop does live)")
    c.add_argument(
        "--trace-start",
        choices=TRACE_STARTS,
        default="first-row",
        help="with --reaction-trace: t = 0 at the trace's first row (default; a calibration at its start runs in "
        "fail-safe) or at its first known R (the rows before it dropped: as this live controller, which waits "
        "for its first valid estimate); the same option as hmvfas simulate's",
    )
    c.add_argument(
        "--wait-for-vision",
        type=float,
        default=None,
        metavar="S",
        help="wait up to S s for a first valid estimate before the scenario starts (default 10)",
    )
    c.add_argument(
        "--out",
        type=Path,
        default=Path("out/control"),
        metavar="OUT",
        help="output folder: control_trace.csv, summary.json (default out/control)",
    )
    _add_common(c)
    add_zenoh_arguments(c)
    _add_rerun(c)
    c.set_defaults(func=_control)


def _register_vision(sub: Any) -> None:
    v = sub.add_parser(
        "vision",
        help="the vision process: driver monitoring on a video/camera, estimates published over Zenoh",
        description="Run the driver-monitoring pipeline on SOURCE and publish each frame's estimate on "
        "hmvfas/<vehicle>/driver/state, with a liveliness token (hmvfas/<vehicle>/driver/alive) and a "
        "queryable answering the latest state. Warns when no controller subscribes (at the start and whenever "
        "the last one goes); on a terminal a status line shows fps, R, the driver's state, the controller match "
        "and the peers. Exit status: 0 done, 1 no controller received any estimate, 2 bad input, 130 Ctrl-C, "
        "143 SIGTERM.",
    )
    add_source_arguments(v)
    add_set_argument(v, "dms setting (as hmvfas dms --set)")
    v.add_argument("--out", type=Path, default=None, metavar="OUT", help="also write frames.csv / summary.json here")
    v.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N processed frames")
    v.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="lower this process's CPU priority by N (hmvfas run uses 5 so the controller's "
        "10 ms loop wins when the cores are busy; default 0)",
    )
    v.add_argument(
        "--driver-snapshot",
        type=Path,
        default=None,
        metavar="PATH.json",
        help="start from the calibrated driver in this file when it is valid (no recalibration), and keep it "
        "there (written atomically once calibrated, then every 5 s); hmvfas run gives each vision process one "
        "in its private folder, so a restarted one publishes R as soon as it sees the face",
    )
    v.add_argument("--heartbeat-fd", type=int, default=None, help=argparse.SUPPRESS)  # set by hmvfas run
    v.add_argument("--standby-fd", type=int, default=None, help=argparse.SUPPRESS)  # set by hmvfas run
    _add_common(v)
    add_zenoh_arguments(v)
    _add_rerun(v)
    v.set_defaults(func=_vision)


def _register_run(sub: Any) -> None:
    r = sub.add_parser(
        "run",
        help="the whole system: vision + controller processes joined over Zenoh on loopback",
        description="Start the controller and the vision process, connected peer to peer on 127.0.0.1 "
        "(no multicast, no router), authenticated with fresh credentials, and supervise them: a vision process "
        "that dies or hangs (no estimate for [run] vision_hang_limit_s, 2 s) is restarted, the first time at once "
        "by a standby process that keeps the driver's calibration, then with backoff (1, 2, 4 ... s; at most [run] "
        "vision_restarts_per_minute, 5, then the run stops) while the controller stays in fail-safe; a vision "
        "process that reaches the end of its file is done, not restarted; a dead controller stops vision. "
        "OUT/summary.json says how the run ended and lists the restarts. With --rerun both processes write one "
        "recording. Exit status: 0 done, 1 the controller died or the vision restarts ran out, 2 bad input, 130 "
        "Ctrl-C, 143 SIGTERM (both processes stopped cleanly).",
    )
    add_source_arguments(r)
    add_set_argument(r, "dms setting of the vision process (as hmvfas dms --set)")
    _add_control_options(r, rt_priority=10, config_flag="--control-config")
    r.add_argument(
        "--out",
        type=Path,
        default=Path("out/run"),
        metavar="OUT",
        help="output folder: control/ (trace, summary), vision/ (frames.csv; vision-restart-N/ after restarts) "
        "and summary.json (how the run ended, the restarts) (default out/run)",
    )
    r.add_argument("--port", type=int, default=None, help="loopback TCP port for Zenoh (default: a free one)")
    r.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="PATH.json5",
        help="Zenoh configuration given to both processes (default $ZENOH_CONFIG when set: they inherit it)",
    )
    r.add_argument(
        "--startup-timeout",
        type=float,
        default=None,
        metavar="S",
        help="longest wait for the first estimate (model loading) before the scenario starts",
    )
    _add_common(r)
    _add_rerun(r)
    add_auth_arguments(r)  # --auth PATH (default: fresh credentials for each run), --insecure
    r.set_defaults(func=_run)


def _register_router(sub: Any) -> None:
    ro = sub.add_parser(
        "router",
        help="a Zenoh router in a Python process (for several machines)",
        description="Run a Zenoh router until Ctrl-C (exit 130) or SIGTERM (exit 143). Other processes join it "
        "with `--mode client --connect tcp/HOST:PORT` (or as peers with --connect); with --auth PATH they must "
        "present the same credentials. Without credentials it listens on loopback only (unless --insecure).",
    )
    ro.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to bind (default tcp/127.0.0.1:7447; use tcp/0.0.0.0:7447 for the network)",
    )
    ro.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="PATH.json5",
        help="Zenoh configuration (default $ZENOH_CONFIG when set)",
    )
    add_auth_arguments(ro)  # --auth PATH (clients and peers must present it), --insecure
    ro.set_defaults(func=_router)


# The handlers import the process modules when they run (zenoh, torch through the vision pipeline), so that
# `hmvfas --help` stays fast; bridge.cli.options turns the parsed command line into the typed options.
def _control(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up): OpenCV
    from bridge.cli.options import control_options
    from bridge.controller_main import main_control

    return main_control(control_options(args))


def check_out(out: Path | None) -> None:
    """An output folder that cannot be written is refused before any work (one line, exit 2)."""
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.infra.outputs import output_dir_problem

    problem = None if out is None else output_dir_problem(out)
    if problem is not None:
        raise BridgeError(problem)


def _vision(args: argparse.Namespace) -> int:
    # lazy: loads OpenCV (start-up time)
    from bridge.cli.options import vision_options
    from bridge.vision_main import main_vision

    check_out(args.out)
    return main_vision(vision_options(args))


def _run(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up): OpenCV
    from bridge.cli.options import run_options
    from bridge.run_main import main_run

    check_out(args.out)
    return main_run(run_options(args))


def _router(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up): OpenCV
    from bridge.cli.options import router_options
    from bridge.run_main import main_router

    return main_router(router_options(args))
