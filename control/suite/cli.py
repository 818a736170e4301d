"""``hmvfas scenarios list|run``: the driver-state scenario suite (registered by :mod:`control.cli`).

``run`` prints one row per scenario (pass/fail, first warning and mode times, minimum gap, largest MRM
deceleration, end state) and the failed checks; ``--json`` prints the summary as JSON instead; ``--out OUT``
writes ``summary.json``, ``table.txt`` and one ``<name>.png`` timeline per scenario (atomically); progress goes
to the ``hmvfas.scenarios`` logger (stderr; ``-q`` hides it). Exit status 0 when every scenario passes, 1
otherwise. numpy and the control package only (no torch).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from control.errors import ControlError
from control.plant import PLANTS

log = logging.getLogger("hmvfas.scenarios")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "scenarios",
        help="driver-state scenario suite: warnings, authority and the minimum-risk manoeuvre",
        description="Named driver-state scenarios (a long glance, time-sharing, microsleep, sleep, an "
        "unresponsive driver, recovery, a stale estimate, R rising, a schema-1 source) with a lead profile, "
        "run offline through the live controller's step with synthetic driver states; each checks the "
        "warnings and modes it expects by their latest allowed times and that nothing collides.",
    )
    ss = p.add_subparsers(dest="scenarios_command", required=True, metavar="ACTION")
    ls = ss.add_parser("list", help="list the scenarios", description="List the scenarios with a description.")
    ls.add_argument("--json", action="store_true", help="print JSON instead of the list")
    ls.add_argument("--plant", choices=PLANTS, default="builtin", help="sumo: also the SUMO traffic scenarios")
    ls.set_defaults(func=cmd_list)
    run = ss.add_parser(
        "run",
        help="run scenarios and check their expectations",
        description="Run the named scenarios (default: all) and check them; exit status 1 if any fails.",
    )
    run.add_argument("names", nargs="*", metavar="NAME", help="scenarios to run (default: all; see `list`)")
    run.add_argument("--json", action="store_true", help="print the summary as JSON instead of the table")
    run.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="OUT",
        help="write summary.json, table.txt and one NAME.png timeline per scenario",
    )
    run.add_argument("--no-plots", action="store_true", help="with --out: skip the PNG timelines")
    run.add_argument("--controller", default="a-ftsmc", help="machine controller (default a-ftsmc)")
    run.add_argument(
        "--config",
        default=None,
        metavar="PATH.toml",
        help="control configuration (hmvfas simulate --print-config prints it)",
    )
    run.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one parameter (repeatable), e.g. --set response.mrm_decel_mps2=1.5",
    )
    run.add_argument(
        "--print-config",
        action="store_true",
        help="print every effective setting (defaults, --config, --set) as commented TOML and exit",
    )
    run.add_argument(
        "--plant",
        choices=PLANTS,
        default="builtin",
        help="builtin (default) or sumo: every scenario on Eclipse SUMO (the hmvfas[sumo] extra; its scripted lead on"
        " a generated straight road) plus the traffic scenarios among SUMO-driven vehicles (ring_waves,"
        " onramp_cut_in, mrm_in_traffic; \"traffic\": true in the JSON)",
    )
    run.set_defaults(func=cmd_run)


def _scenarios(names: list[str] | None, plant: str = "builtin") -> list[Any]:
    """The DriveScenarios and (with --plant sumo) TrafficScenarios called ``names`` (all when empty)."""
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.suite.catalogue import SCENARIOS, by_name
    from control.suite.traffic import TRAFFIC_SCENARIOS

    traffic = {t.name: t for t in TRAFFIC_SCENARIOS} if plant == "sumo" else {}
    if not names:
        return [*SCENARIOS, *traffic.values()]
    try:
        return [traffic[n] if n in traffic else by_name([n])[0] for n in names]
    except ValueError as exc:
        extra = f"; with --plant sumo also {', '.join(t.name for t in TRAFFIC_SCENARIOS)}" if not traffic else ""
        raise ControlError(f"{exc}{extra}") from None


def cmd_list(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.suite.traffic import TrafficScenario

    scs = _scenarios(None, args.plant)
    drives = [s.drive if isinstance(s, TrafficScenario) else s for s in scs]
    if args.json:
        print(
            json.dumps(
                [
                    {
                        "name": d.name,
                        "description": d.description,
                        "duration_s": d.duration_s,
                        "lead": "traffic" if isinstance(s, TrafficScenario) else d.lead,
                        "traffic": isinstance(s, TrafficScenario),
                    }
                    for s, d in zip(scs, drives, strict=True)
                ],
                indent=2,
            )
        )
    else:
        width = max(len(d.name) for d in drives)
        for s, d in zip(scs, drives, strict=True):
            tag = " [SUMO traffic]" if isinstance(s, TrafficScenario) else ""
            print(f"{d.name:<{width}}  {d.description}{tag}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.config import load_config
    from control.controllers import check_name
    from control.infra.atomic import atomic_write
    from control.suite.report import table, to_json
    from control.suite.runner import evaluate

    cfg = load_config(args.config, args.sets)
    if args.print_config:
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.config import config_to_toml

        print(config_to_toml(cfg), end="")
        return 0
    controller = check_name(args.controller)
    if controller == "driver":
        raise ControlError("the scenario suite needs a machine controller (the driver-only run has no response)")
    if args.plant == "sumo":
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.sumo.api import missing

        problem = missing()
        if problem is not None:
            raise ControlError(problem)
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.suite.traffic import TrafficScenario, evaluate_traffic

    scs = _scenarios(args.names, args.plant)
    results = []
    for i, sc in enumerate(scs, start=1):
        log.info("[%d/%d] %s", i, len(scs), sc.name)
        if isinstance(sc, TrafficScenario):
            res = evaluate_traffic(sc, cfg, controller)
        elif args.plant == "sumo":
            res = _evaluate_on_sumo(sc, cfg, controller)
        else:
            res = evaluate(sc, cfg, controller)
        results.append(res)
        if args.out is not None and not args.no_plots:
            # lazy: the command's code loads when it runs (CLI start-up)
            from control.suite.plot import plot_result

            plot_result(res, args.out / f"{res.scenario.name}.png")
    text = table(results)
    if args.out is not None:
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.infra.provenance import Invocation
        from control.provenance import control_provenance

        invocation = Invocation("scenarios run", None if args.config is None else str(args.config), tuple(args.sets))
        provenance = control_provenance(cfg, invocation)
        atomic_write(args.out / "summary.json", to_json(results, controller, provenance) + "\n")
        atomic_write(args.out / "table.txt", text + "\n")
    if args.json:
        print(to_json(results, controller))
    else:
        print(text)
        if args.out is not None:
            print(f"\nwrote summary.json, table.txt{'' if args.no_plots else ' and the timelines'} to {args.out}")
    return 0 if all(r.passed for r in results) else 1


def _evaluate_on_sumo(sc: Any, cfg: Any, controller: str) -> Any:
    """A driver-state scenario on the SUMO plant: its scripted lead on a generated straight road."""
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.suite.runner import evaluate, lead_for
    from control.sumo.plant import scripted_plant

    plant = scripted_plant(cfg, lead_for(sc, cfg))
    try:
        return evaluate(sc, cfg, controller, plant)
    finally:
        plant.close()
