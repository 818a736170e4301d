"""Sub-commands owned by the bridge: ``demo`` (and, later, ``control``, ``run``, ``router``)."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    demo = sub.add_parser(
        "demo",
        help="run the main job on the bundled sample video (used by `make demo`)",
        description="Run the demo: until the vision bridge exists, the eq-62 controller comparison "
        "for R = 0.2, 1.2 and 2.0 s, with plots written to --out.",
    )
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    demo.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from control import cli as control_cli

    return control_cli.main_simulate(
        ["--scenario", "eq62", "--reaction-time", "0.2", "1.2", "2.0", "--controller", "all", "--out", args.out]
    )
