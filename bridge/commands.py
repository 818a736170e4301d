"""Sub-commands owned by the bridge: ``control``, ``vision``, ``run``, ``router`` and ``demo``.

Heavy imports (zenoh, torch, rerun) happen inside the handlers so ``hmvfas --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_CLIP = REPO_ROOT / "sample_videos" / "grid_joined_covered.mp4"
DEMO_DURATION_S = 100.0  # the whole eq62 scenario, in real time


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _add_rerun(p: argparse.ArgumentParser) -> None:
    from bridge.recording.config import add_rerun_arguments

    add_rerun_arguments(p)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=None, help="vehicle id used in the key expressions (default: ego)")
    p.add_argument(
        "--bridge-config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="bridge settings overriding bridge/defaults.toml (stale limit, lease, ...)",
    )
    p.add_argument("--exit-with-parent", type=int, default=None, help=argparse.SUPPRESS)


def _add_control_options(p: argparse.ArgumentParser, rt_priority: int = 0) -> None:
    p.add_argument(
        "--scenario", default="eq62", help="lead profile: eq62 (default), sudden, or a PATH.csv lead profile"
    )
    p.add_argument(
        "--controller",
        default="a-ftsmc",
        help="machine controller (default a-ftsmc; see `hmvfas simulate --help` for the list)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="control configuration overriding control/defaults.toml",
    )
    p.add_argument(
        "--duration",
        type=_positive,
        default=None,
        metavar="S",
        help="scenario length in simulation seconds (default: the config's sim.duration_s, 100 s)",
    )
    p.add_argument(
        "--time-scale",
        type=_positive,
        default=1.0,
        metavar="X",
        help="simulation seconds per wall-clock second (default 1 = real time; 2 runs twice as fast: "
        "the stale limit stays in wall-clock seconds)",
    )
    p.add_argument(
        "--stale-limit",
        type=_positive,
        default=None,
        metavar="S",
        help="fail-safe when the newest valid R is older than this (wall-clock s, default 0.5)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=rt_priority,
        metavar="N",
        help="run the controller process with SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE, else a "
        f"warning and normal scheduling; 0 = normal scheduling; default {rt_priority})",
    )


def register(sub: Any) -> None:
    from bridge.auth import add_auth_arguments
    from bridge.auth import register as register_auth
    from bridge.zsession import add_zenoh_arguments

    # ---------------------------------------------------------------- control
    c = sub.add_parser(
        "control",
        help="the controller process: shared vehicle-following control fed by R over Zenoh",
        description="Run the vehicle-following loop at its step (10 ms) paced in real time, using the "
        "freshest valid driver reaction time R received over Zenoh (key hmvfas/<vehicle>/driver/state). "
        "When the estimate is stale, unknown, or the vision liveliness token is gone, the controller enters "
        "fail-safe (eta = 1) within the stale limit and leaves it when fresh estimates return. "
        "With --reaction-trace it replays a "
        "recorded frames.csv offline (no Zenoh, simulated clock). Prints a metrics table at the end.",
    )
    _add_control_options(c)
    c.add_argument(
        "--reaction-trace",
        type=Path,
        default=None,
        metavar="frames.csv",
        help="offline replay: R from a CSV (timestamp_s/t_s, reaction_time_s; empty = unknown)",
    )
    c.add_argument(
        "--loop-trace", action="store_true", help="repeat the --reaction-trace (as --loop does live)"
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
        help="output folder: control_trace.csv, summary.json (default out/control)",
    )
    _add_common(c)
    add_zenoh_arguments(c)
    _add_rerun(c)
    c.set_defaults(func=_control)

    # ---------------------------------------------------------------- vision
    v = sub.add_parser(
        "vision",
        help="the vision process: driver monitoring on a video/camera, estimates published over Zenoh",
        description="Run the driver-monitoring pipeline on SOURCE and publish each frame's estimate on "
        "hmvfas/<vehicle>/driver/state, with a liveliness token (hmvfas/<vehicle>/driver/alive) and a "
        "queryable answering the latest state.",
    )
    _add_source_arguments(v)
    v.add_argument("--out", type=Path, default=None, help="also write frames.csv / summary.json here")
    v.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    v.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="lower this process's CPU priority by N (hmvfas run uses 5 so the controller's "
        "10 ms loop wins when the cores are busy; default 0)",
    )
    _add_common(v)
    add_zenoh_arguments(v)
    _add_rerun(v)
    v.set_defaults(func=_vision)

    # ---------------------------------------------------------------- run
    r = sub.add_parser(
        "run",
        help="the whole system: vision + controller processes joined over Zenoh on loopback",
        description="Start the controller and the vision process, connected peer to peer on 127.0.0.1 "
        "(no multicast, no router). Ctrl-C stops both cleanly. With --rerun both processes write one "
        "recording.",
    )
    _add_source_arguments(r)
    _add_control_options(r, rt_priority=10)
    r.add_argument(
        "--out",
        type=Path,
        default=Path("out/run"),
        help="output folder: control/ (trace, summary) and vision/ (frames.csv) (default out/run)",
    )
    r.add_argument("--port", type=int, default=None, help="loopback TCP port for Zenoh (default: a free one)")
    r.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="PATH.json5",
        help="Zenoh configuration given to both processes",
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

    # ---------------------------------------------------------------- router
    ro = sub.add_parser(
        "router",
        help="a Zenoh router in a Python process (for several machines)",
        description="Run a Zenoh router until Ctrl-C. Other processes join it with "
        "`--mode client --connect tcp/HOST:PORT` (or as peers with --connect).",
    )
    ro.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to bind (default tcp/127.0.0.1:7447; use tcp/0.0.0.0:7447 for the network)",
    )
    ro.add_argument(
        "--zenoh-config", type=Path, default=None, metavar="PATH.json5", help="Zenoh configuration"
    )
    ro.set_defaults(func=_router)

    # ---------------------------------------------------------------- demo
    demo = sub.add_parser(
        "demo",
        help="the whole system on the bundled sample video (used by `make demo`)",
        description="First the controller study: `hmvfas simulate --scenario eq62 --reaction-time 0.2 1.2 2.0 "
        "--controller all --out OUT/simulate` (the comparison table and plots). Then "
        f"`hmvfas run {DEMO_CLIP.relative_to(REPO_ROOT)} --live --loop --scenario eq62` for "
        f"{DEMO_DURATION_S:.0f} s of the eq62 scenario in real time (about 2 minutes; shorten with "
        "--duration or speed up with --time-scale), recording both processes to OUT/demo.rrd; then replay "
        "the recorded frames.csv offline, compare the two runs, and print where the recording and the "
        "results are. The clip (10.6 s, looped) has a 1.6 s covered-camera stretch, so the controller "
        "shows fail-safe and recovery.",
    )
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default: out/demo)")
    demo.add_argument(
        "--duration",
        type=_positive,
        default=DEMO_DURATION_S,
        metavar="S",
        help=f"simulated seconds of the eq62 scenario (default {DEMO_DURATION_S:.0f})",
    )
    demo.add_argument(
        "--time-scale",
        type=_positive,
        default=1.0,
        metavar="X",
        help="simulation seconds per wall-clock second (default 1)",
    )
    demo.set_defaults(func=_demo)
    register_auth(sub)  # hmvfas auth init


def _control(args: argparse.Namespace) -> int:
    from bridge.controller_main import main_control

    return main_control(args)


def _vision(args: argparse.Namespace) -> int:
    from bridge.vision_main import main_vision

    return main_vision(args)


def _run(args: argparse.Namespace) -> int:
    from bridge.run_main import main_run

    return main_run(args)


def _router(args: argparse.Namespace) -> int:
    from bridge.run_main import main_router

    return main_router(args)


def _add_source_arguments(p: argparse.ArgumentParser) -> None:
    """The video-source options shared by ``vision`` and ``run``."""
    p.add_argument("source", help="video file, image folder, or camera index (0, 1, ...)")
    p.add_argument("--live", action="store_true", help="release file frames at their timestamps (as a camera)")
    p.add_argument("--loop", action="store_true", help="restart a file source at its end (for long scenarios)")
    p.add_argument(
        "--dms-config",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="driver-monitoring configuration overriding dms/defaults.toml",
    )


def _demo(args: argparse.Namespace) -> int:
    from bridge.cli import build_parser

    out: Path = args.out
    rrd = out / "demo.rrd"
    from control import cli as control_cli

    # 1. The controller study (paper, Section IV): eq-62 comparison table for R = 0.2, 1.2, 2.0 s, with plots.
    sim_argv = ["--scenario", "eq62", "--reaction-time", "0.2", "1.2", "2.0", "--controller", "all"]
    sim_argv += ["--out", str(out / "simulate")]
    print("hmvfas demo: controller comparison: hmvfas simulate " + " ".join(sim_argv), file=sys.stderr, flush=True)
    rc = control_cli.main_simulate(sim_argv)
    if rc != 0:
        return rc
    # 2. The whole system live on the sample video.
    argv = [
        "run",
        str(DEMO_CLIP),
        "--live",
        "--loop",
        "--scenario",
        "eq62",
        "--duration",
        str(args.duration),
        "--time-scale",
        str(args.time_scale),
        "--out",
        str(out),
        "--rerun",
        str(rrd),
    ]
    print("hmvfas demo: " + " ".join(["hmvfas", *argv]), file=sys.stderr, flush=True)
    parser = build_parser()
    run_args = parser.parse_args(argv)
    rc = int(run_args.func(run_args))
    if rc != 0:
        return rc
    frames = out / "vision" / "frames.csv"
    replay_argv = [
        "control",
        "--reaction-trace",
        str(frames),
        "--scenario",
        "eq62",
        "--duration",
        str(args.duration),
        "--out",
        str(out / "replay"),
    ]
    print(
        "\nhmvfas demo: offline replay of the recorded estimate: hmvfas " + " ".join(replay_argv), flush=True
    )
    replay_args = parser.parse_args(replay_argv)
    rc = int(replay_args.func(replay_args))
    _print_demo_comparison(out)
    print(f"\nhmvfas demo: controller study  {out / 'simulate'}/table.txt, eq62_R*.png, per-run trace CSVs")
    print(f"hmvfas demo: Rerun recording  {rrd}   (view: .venv/bin/rerun {rrd})")
    print(f"hmvfas demo: live controller   {out / 'control'}/summary.json, control_trace.csv")
    print(f"hmvfas demo: vision estimates  {out / 'vision'}/frames.csv, summary.json")
    print(f"hmvfas demo: offline replay    {out / 'replay'}/summary.json, control_trace.csv")
    return rc


def _print_demo_comparison(out: Path) -> None:
    import json

    try:
        live = json.loads((out / "control" / "summary.json").read_text())
        rep = json.loads((out / "replay" / "summary.json").read_text())
    except (OSError, ValueError):
        return
    rows = [
        ("steps", "steps"),
        ("fail-safe time, s", "failsafe_time_s"),
        ("mode transitions", None),
        ("collision", "collision"),
        ("min gap, m", "min_gap_m"),
    ]
    print("\nhmvfas demo: live run vs offline replay of its frames.csv (equal up to timing jitter)")
    for label, key in rows:
        a = len(live["transitions"]) if key is None else live[key]
        b = len(rep["transitions"]) if key is None else rep[key]
        fa = f"{a:.3f}" if isinstance(a, float) else str(a)
        fb = f"{b:.3f}" if isinstance(b, float) else str(b)
        print(f"  {label:<20} live {fa:>10}   replay {fb:>10}")
