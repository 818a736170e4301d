"""``hmvfas simulate`` and ``hmvfas sweep`` (and ``hmvfas scenarios``, :mod:`control.suite.cli`; registered into the
hmvfas CLI), plus :func:`simulate`, the study as
a function (``hmvfas demo`` calls it)."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from control.errors import ControlError
from control.infra.provenance import Invocation, file_identity
from control.types import MODES, TRACE_STARTS, gain_names

if TYPE_CHECKING:
    from control.params import ControlConfig
    from control.scenarios import Scenario

CONTROLLER_HELP = (
    "driver|a-ftsmc|ftsmc|pid|hinf|a-ftsmc-no-ism|all, with --plant sumo also SUMO's own models as the ego: "
    "sumo-krauss|sumo-idm|sumo-acc|sumo-cacc (in all) (comma-separated list allowed)"
)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        default="eq62",
        help="eq62, sudden, or PATH.csv lead profile (t_s, lead_speed_mps [, reaction_time_s]); with --plant sumo "
        "also the traffic worlds ring, onramp, queue (SUMO traffic; constant R)  (default eq62)",
    )
    p.add_argument("--controller", default="all", help=f"{CONTROLLER_HELP} (default all)")
    p.add_argument(
        "--config", default=None, metavar="PATH.toml", help="TOML overriding the defaults (see --print-config)"
    )
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print every effective setting (defaults, --config, --set) as commented TOML with units and exit",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one parameter (repeatable), e.g. --set allocation.k2=4",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")


def add_simulate_args(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.add_argument(
        "--reaction-time",
        nargs="+",
        default=None,
        metavar="R",
        help="constant driver reaction time(s) in s, one run each (default 0.2 1.2 2.0)",
    )
    p.add_argument(
        "--reaction-trace",
        default=None,
        metavar="PATH.csv",
        help="R(t) trace: t_s or timestamp_s, reaction_time_s (empty/NaN = unknown -> fail-safe); "
        "a dms frames.csv works, and its driver-state columns (distracted, fatigue_level, unresponsive, ...) "
        "drive the response (authority floor, minimum-risk manoeuvre). Its first row is t = 0; past its end R "
        "and states are unknown (fail-safe), as in hmvfas control --reaction-trace",
    )
    p.add_argument(
        "--stale-limit",
        type=float,
        default=None,
        metavar="S",
        help="with --reaction-trace: R unknown (fail-safe) where the newest known R is older than S s "
        "(a gap in the trace; default 0.5, the controller's [bridge] stale_limit_s)",
    )
    p.add_argument(
        "--trace-start",
        choices=TRACE_STARTS,
        default="first-row",
        help="with --reaction-trace: t = 0 at the trace's first row (default; a calibration at its start runs in "
        "fail-safe) or at its first known R (the rows before it dropped: as a live controller that waited for "
        "its first valid estimate); the same option as hmvfas control's",
    )
    p.add_argument("--out", default=None, metavar="OUT", help="write per-run trace CSVs, plots, table, JSON")
    p.add_argument("--no-plots", action="store_true", help="with --out: skip the PNG plots")
    add_plant_args(p)


def add_plant_args(p: argparse.ArgumentParser) -> None:
    """--plant, --sumo-config, --ego (simulate, scenarios run, control)."""
    # lazy: loads scipy (start-up time)
    from control.plant import PLANTS

    p.add_argument(
        "--plant",
        choices=PLANTS,
        default="builtin",
        help="the vehicle and its world: builtin (the paper's point mass behind the scripted lead; default) or "
        "sumo (Eclipse SUMO, the hmvfas[sumo] extra: ego and lead as SUMO vehicles on a generated straight "
        "road, SUMO traffic in the traffic scenarios, or --sumo-config)",
    )
    p.add_argument(
        "--sumo-config",
        default=None,
        metavar="PATH.sumocfg",
        help="with --plant sumo: drive vehicle --ego of this SUMO scenario (all other vehicles are SUMO's) for "
        "sim.duration_s from the ego's departure; SUMO's step length is set to sim.dt_s",
    )
    p.add_argument("--ego", default=None, metavar="VEHICLE_ID", help="with --sumo-config: the vehicle HM-VFAS drives")


def add_sweep_args(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.add_argument("--r-min", type=float, default=0.0, help="lower end of the R search range, s (default 0)")
    p.add_argument("--r-max", type=float, default=3.0, help="upper end of the R search range, s (default 3)")
    p.add_argument("--coarse", type=int, default=31, help="coarse grid points (default 31)")
    p.add_argument("--points", type=int, default=7, help="interior points per refinement round (default 7)")
    p.add_argument("--tol", type=float, default=1e-3, help="bracket width to stop at, s (default 0.001)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="SECTION.KEY=V1,V2,...",
        help="parameter grid (repeatable; the cartesian product is swept), e.g. pid.kp=0.3,0.6",
    )


def register(sub: Any) -> None:
    sim = sub.add_parser(
        "simulate",
        help="simulate vehicle following and compare controllers",
        description="Simulate the shared-control vehicle-following scenarios and print the "
        "comparison table (control-spec.md section 4 metrics).",
    )
    add_simulate_args(sim)
    sim.set_defaults(func=cmd_simulate)
    sw = sub.add_parser(
        "sweep",
        help="collision boundary R* per controller",
        description="Find the smallest reaction time R* at which each controller collides "
        "(vectorised runs, grid + k-section).",
    )
    add_sweep_args(sw)
    sw.set_defaults(func=cmd_sweep)
    # lazy: loads scipy (start-up time)
    from control.suite import cli as suite_cli

    suite_cli.register(sub)


def _controllers(text: str, plant: str = "builtin") -> list[str]:
    # lazy: loads scipy (start-up time)
    from control.controllers import CONTROLLERS, check_name
    from control.plant import PEER_NAMES

    every = list(CONTROLLERS) + (list(PEER_NAMES) if plant == "sumo" else [])
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ControlError("empty --controller")
    out: list[str] = []
    for n in names:
        if n in PEER_NAMES and plant != "sumo":
            raise ControlError(f"controller {n} is SUMO's own model: it needs --plant sumo")
        for name in every if n == "all" else [n if n in PEER_NAMES else check_name(n)]:
            if name not in out:
                out.append(name)
    return out


def _worlds() -> tuple[str, ...]:
    # lazy: loads scipy (start-up time)
    from control.sumo.traffic import WORLDS

    return WORLDS


def check_plant_args(args: argparse.Namespace) -> tuple[str, Path] | None:
    """(ego, sumocfg) of --sumo-config/--ego, None without; refuses a bad combination in one line, and
    --plant sumo without SUMO installed says how to install it."""
    if args.plant == "sumo":
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.sumo.api import missing

        problem = missing()
        if problem is not None:
            raise ControlError(problem)
    if args.sumo_config is None:
        if args.ego is not None:
            raise ControlError("--ego names a vehicle of --sumo-config: give both")
        return None
    if args.plant != "sumo":
        raise ControlError("--sumo-config needs --plant sumo")
    if args.ego is None:
        raise ControlError("--sumo-config needs --ego VEHICLE_ID (the vehicle HM-VFAS drives)")
    path = Path(args.sumo_config)
    if not path.is_file():
        raise ControlError(f"--sumo-config {path}: no such file")
    return str(args.ego), path


def _reaction_times(values: list[str] | None) -> list[float] | None:
    if values is None:
        return None
    out = []
    for v in values:
        try:
            r = float(v)
        except ValueError:
            raise ControlError(f"--reaction-time {v!r} is not a number") from None
        if not math.isfinite(r) or r < 0.0:
            raise ControlError(f"--reaction-time must be finite and >= 0 s, got {v}")
        out.append(r)
    return out


def _config(args: argparse.Namespace) -> Any:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.config import load_config

    return load_config(args.config, args.sets)


def _print_config(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.config import config_to_toml

    print(config_to_toml(_config(args)), end="")
    return 0


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", name)


def cmd_simulate(args: argparse.Namespace) -> int:
    if args.print_config:
        return _print_config(args)
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.replay import DEFAULT_STALE_LIMIT_S
    from control.scenarios import build_scenarios

    if args.out:
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.infra.outputs import output_dir_problem

        problem = output_dir_problem(args.out)
        if problem is not None:  # refused before any run
            raise ControlError(problem)
    cfg = _config(args)
    own_world = check_plant_args(args)
    world: tuple[str, Path] | str | None = own_world
    names = _controllers(args.controller, args.plant)
    stale = DEFAULT_STALE_LIMIT_S if args.stale_limit is None else args.stale_limit
    if not (math.isfinite(stale) and stale > 0.0):
        raise ControlError(f"--stale-limit must be a positive number of seconds, got {stale}")
    if own_world is not None:
        # lazy: loads scipy (start-up time)
        from control.sumo.runs import sumocfg_scenarios

        peers = [n for n in names if n.startswith("sumo-")]
        if peers and args.controller != "all":
            raise ControlError(f"{peers[0]} needs a generated world (the ego's type is the user's in --sumo-config)")
        names = [n for n in names if not n.startswith("sumo-")]
        scenarios = sumocfg_scenarios(
            own_world[1], cfg, _reaction_times(args.reaction_time), args.reaction_trace, stale, args.trace_start
        )
    elif args.plant == "sumo" and args.scenario in _worlds():
        # lazy: loads scipy (start-up time)
        from control.sumo.runs import world_scenarios

        if args.reaction_trace is not None:
            raise ControlError(f"--scenario {args.scenario} runs constant R: give --reaction-time")
        scenarios = world_scenarios(args.scenario, cfg, _reaction_times(args.reaction_time))
        world = args.scenario
    else:
        scenarios = build_scenarios(
            args.scenario,
            cfg,
            _reaction_times(args.reaction_time),
            args.reaction_trace,
            stale_limit_s=stale,
            trace_start=args.trace_start,
        )
    for sc in scenarios:
        if sc.warning:
            print(f"hmvfas simulate: warning: {sc.warning}", file=sys.stderr)
    out = Path(args.out) if args.out else None
    try:
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.provenance import run_inputs

        invocation = Invocation("simulate", None if args.config is None else str(args.config), tuple(args.sets))
        inputs = run_inputs(args.scenario, args.reaction_trace)
        if isinstance(world, tuple):  # --sumo-config PATH.sumocfg
            inputs.append({**file_identity(world[1]), "role": "SUMO configuration"})
        return simulate(
            cfg,
            names,
            scenarios,
            out,
            plots=not args.no_plots,
            as_json=args.json,
            plant=args.plant,
            world=world,
            invocation=invocation,
            inputs=inputs,
        )
    except BrokenPipeError:  # stdout's reader went away: the entry point stops quietly (bridge.cli.main)
        raise
    except OSError as exc:  # disk full, permission, the folder gone: one line, exit 1
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.infra.outputs import OutputWriteError, describe_os_error

        raise OutputWriteError(f"cannot write to {out}: {describe_os_error(exc)}") from None


def simulate(
    cfg: ControlConfig,
    names: Sequence[str],
    scenarios: Sequence[Scenario],
    out: Path | None,
    *,
    plots: bool = True,
    as_json: bool = False,
    plant: str = "builtin",
    world: tuple[str, Path] | str | None = None,
    invocation: Invocation | None = None,
    inputs: Sequence[dict[str, Any]] = (),
) -> int:
    """``hmvfas simulate`` as a function: every scenario with every controller; the table (or JSON) on stdout,
    and with ``out`` the trace CSVs, plots, ``table.txt`` and ``summary.json`` (``{"runs": [one object per run],
    "provenance": ...}``; ``invocation`` and ``inputs`` go into the provenance). Returns the exit status.
    ``plant``: "builtin" or "sumo" (:mod:`control.plant`); ``world`` (with sumo): None = the generated straight
    road, a traffic world's name (ring, onramp, queue), or (ego, FILE.sumocfg) of --sumo-config."""
    # lazy: the command's code loads when it runs (CLI start-up): scipy
    from control import report
    from control.csvio import write_csv_atomic
    from control.infra.atomic import atomic_write
    from control.simulate import FIELDS, run_with_metrics, trace_metrics

    metrics = []
    for sc in scenarios:
        traces = []
        for name in names:
            if plant == "sumo":
                # lazy: loads scipy (start-up time)
                from control.sumo.runs import run_sumo

                tr = run_sumo(sc, name, cfg, world)
                m = trace_metrics(tr, sc.lead)
            else:
                tr, m = run_with_metrics(sc, name, cfg)
            metrics.append(m)
            traces.append(tr)
            if out is not None:
                header = [*FIELDS, "reported_r_s", "failsafe", "mode", "hazard"]
                header += list(gain_names(tr.gains.shape[1]))
                cols = [tr[f] for f in FIELDS]
                rows = (
                    [
                        *(c[i] for c in cols),
                        tr.reported_r_s[i],
                        int(tr.failsafe[i]),
                        MODES[tr.modes[i]],
                        int(tr.hazard[i]),
                        *tr.gains[i],
                    ]
                    for i in range(tr.n)
                )
                write_csv_atomic(out / _safe(f"{sc.name}_R{sc.label}_{name}.csv"), header, rows)
        if out is not None and plots:
            # lazy: loads scipy (start-up time)
            from control.plots import plot_runs

            plot_runs(traces, out / _safe(f"{sc.name}_R{sc.label}.png"), f"{sc.name}, R = {sc.label} s")
    text = report.table(metrics)
    if out is not None:
        atomic_write(out / "table.txt", text + "\n\n" + report.LEGEND + "\n")
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.provenance import control_provenance

        where = world[1] if isinstance(world, tuple) else world
        plant_block = {"name": plant, "world": None if where is None else str(where)}
        provenance = control_provenance(cfg, invocation or Invocation("simulate"), inputs, {"plant": plant_block})
        summary = {"runs": [m.to_json() for m in metrics], "provenance": provenance}
        atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    if as_json:
        print(report.to_json(metrics))
    else:
        print(text)
        print()
        print(report.LEGEND)
        if out is not None:
            print(f"\nwrote traces, plots, table.txt and summary.json to {out}")
    return 0


def _grid_configs(cfg: Any, specs: list[str]) -> tuple[list[Any], list[str]]:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.config import apply_overrides
    from control.infra.tomlconfig import assignments_to_mapping, parse_assignment

    axes: list[tuple[str, list[Any]]] = []
    for spec in specs:
        key, value = parse_assignment(spec.replace("=", "=[", 1) + "]", ControlError)
        if not isinstance(value, list) or not value:
            raise ControlError(f"--grid {spec!r}: expected SECTION.KEY=V1,V2,...")
        axes.append((key, value))
    if not axes:
        return [cfg], ["default"]
    cfgs, labels = [], []
    for combo in itertools.product(*(vals for _, vals in axes)):
        chosen = [(key, val) for (key, _), val in zip(axes, combo, strict=True)]
        cfgs.append(apply_overrides(cfg, assignments_to_mapping(chosen)))
        labels.append(",".join(f"{key}={val}" for key, val in chosen))
    return cfgs, labels


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.print_config:
        return _print_config(args)
    # lazy: the command's code loads when it runs (CLI start-up): scipy
    from control import report
    from control.scenarios import load_lead
    from control.sweep import boundary

    cfg = _config(args)
    names = _controllers(args.controller)
    if args.scenario == "sudden":
        raise ControlError("sweep searches a constant R: use --scenario eq62 or a lead-profile CSV")
    for v in (args.r_min, args.r_max, args.tol):
        if not math.isfinite(v) or v < 0.0:
            raise ControlError(f"sweep range/tolerance must be finite and >= 0, got {v}")
    lead, _ = load_lead(args.scenario, cfg)
    cfgs, labels = _grid_configs(cfg, args.grid)
    bounds = []
    for name in names:
        bounds += boundary(name, lead, cfgs, args.r_min, args.r_max, args.coarse, args.points, args.tol)
    if args.json:
        print(json.dumps(report.boundary_rows(bounds, labels), indent=2))
    else:
        print(report.boundary_table(bounds, labels))
    return 0
