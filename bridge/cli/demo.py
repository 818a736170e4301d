"""``hmvfas demo`` (what ``make demo`` runs): the controller study, the whole system live, the offline replay.

It calls the command functions (:func:`control.cli.simulate`, :func:`bridge.run_main.run_system`,
:func:`bridge.controller_main.replay_control`) with typed options; it never goes through the parser.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bridge.cli.commands import positive
from bridge.errors import BridgeError

DEMO_SOURCE = Path("sample_videos") / "grid_joined_covered.mp4"  # relative to the working directory
DEMO_DURATION_S = 100.0  # the whole eq62 scenario, in real time
DEMO_REACTION_TIMES_S = (0.2, 1.2, 2.0)


def register(sub: Any) -> None:
    demo = sub.add_parser(
        "demo",
        help="the whole system on the bundled sample video (used by `make demo`)",
        description="First the controller study: `hmvfas simulate --scenario eq62 --reaction-time 0.2 1.2 2.0 "
        "--controller all --out OUT/simulate` (the comparison table and plots). Then "
        "`hmvfas run SOURCE --live --loop --scenario eq62` for "
        f"{DEMO_DURATION_S:.0f} s of the eq62 scenario in real time (about 2 minutes; shorten with "
        "--duration or speed up with --time-scale), recording both processes to OUT/demo.rrd; then replay "
        "the recorded frames.csv offline, compare the two runs, and print where the recording and the "
        "results are. The default clip (10.6 s, looped) has a 1.6 s covered-camera stretch, so the "
        "controller shows fail-safe and recovery.",
    )
    demo.add_argument(
        "source",
        nargs="?",
        default=str(DEMO_SOURCE),
        metavar="SOURCE",
        help=f"the video (or camera index) of the live part (default: {DEMO_SOURCE}, in the repository root)",
    )
    demo.add_argument(
        "--out", type=Path, default=Path("out/demo"), metavar="OUT", help="output folder (default: out/demo)"
    )
    demo.add_argument(
        "--duration",
        type=positive,
        default=DEMO_DURATION_S,
        metavar="S",
        help=f"simulated seconds of the eq62 scenario (default {DEMO_DURATION_S:.0f})",
    )
    demo.add_argument(
        "--time-scale",
        type=positive,
        default=1.0,
        metavar="X",
        help="simulation seconds per wall-clock second (default 1)",
    )
    demo.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    return run_demo(args.source, args.out, duration_s=args.duration, time_scale=args.time_scale)


def run_demo(source: str, out: Path, *, duration_s: float = DEMO_DURATION_S, time_scale: float = 1.0) -> int:
    """The three parts in turn; stops at the first that fails and returns its exit status."""
    # lazy: the command's code loads when it runs (CLI start-up): scipy, OpenCV
    from bridge.controller_main import replay_control
    from bridge.recording.config import RecordingConfig
    from bridge.run_main import RunOptions, run_system
    from control.cli import simulate
    from control.config import load_config
    from control.controllers import CONTROLLERS
    from control.scenarios import build_scenarios
    from dms.session import parse_source

    if source == str(DEMO_SOURCE) and not DEMO_SOURCE.exists():
        # installed without the repository (the clip is not package data): say what to do, in one line
        raise BridgeError(
            f"the demo clip {DEMO_SOURCE} is not here (the demo runs from the repository folder); "
            "cd there or give a video: hmvfas demo SOURCE"
        )
    parse_source(source)  # a missing clip is one line before the study runs, not after it
    rrd = out / "demo.rrd"
    # 1. The controller study (paper, Section IV): eq-62 comparison table for R = 0.2, 1.2, 2.0 s, with plots.
    r_text = " ".join(str(r) for r in DEMO_REACTION_TIMES_S)
    _say(
        f"controller comparison: hmvfas simulate --scenario eq62 --reaction-time {r_text} --controller all "
        f"--out {out / 'simulate'}",
        err=True,
    )
    cfg = load_config(None)
    scenarios = build_scenarios("eq62", cfg, list(DEMO_REACTION_TIMES_S), None)
    rc = simulate(cfg, list(CONTROLLERS), scenarios, out / "simulate")
    if rc != 0:
        return rc
    # 2. The whole system live on the sample video.
    _say(
        f"hmvfas run {source} --live --loop --scenario eq62 --duration {duration_s:g} --time-scale "
        f"{time_scale:g} --out {out} --rerun {rrd}",
        err=True,
    )
    run = RunOptions(
        source=source,
        live=True,
        loop=True,
        scenario="eq62",
        duration=duration_s,
        time_scale=time_scale,
        out=out,
        recording=RecordingConfig(rrd_path=rrd),
    )
    rc = run_system(run)
    if rc != 0:
        return rc
    # 3. The recorded estimate replayed offline through the same controller code.
    frames = out / "vision" / "frames.csv"
    _say(
        f"\nhmvfas demo: offline replay of the recorded estimate: hmvfas control --reaction-trace {frames} "
        f"--scenario eq62 --duration {duration_s:g} --trace-start first-estimate --out {out / 'replay'}",
        prefix=False,
    )
    # the live controller waited for the first valid estimate (the calibration) before its scenario started:
    # the replay starts at the same point of the trace
    rc = replay_control(frames, scenario="eq62", duration=duration_s, out=out / "replay", trace_start="first-estimate")
    _print_demo_comparison(out)
    print(f"\nhmvfas demo: controller study  {out / 'simulate'}/table.txt, eq62_R*.png, per-run trace CSVs")
    print(f"hmvfas demo: Rerun recording  {rrd}   (view: .venv/bin/rerun {rrd})")
    print(f"hmvfas demo: live controller   {out / 'control'}/summary.json, control_trace.csv")
    print(f"hmvfas demo: vision estimates  {out / 'vision'}/frames.csv, summary.json")
    print(f"hmvfas demo: offline replay    {out / 'replay'}/summary.json, control_trace.csv")
    return rc


def _say(text: str, *, err: bool = False, prefix: bool = True) -> None:
    print(("hmvfas demo: " if prefix else "") + text, file=sys.stderr if err else sys.stdout, flush=True)


def _print_demo_comparison(out: Path) -> None:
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
