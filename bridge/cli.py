"""The ``hmvfas`` command line: one entry point, sub-commands registered by each package.

Each package exposes ``register(subparsers)`` in its ``cli`` module; a registered sub-command sets
``func(args) -> int``. Heavy imports (torch, zenoh, rerun) happen inside the handlers, so ``hmvfas --help``
and ``hmvfas simulate`` stay fast and never load torch.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bridge.errors import BridgeError
from control.errors import ControlError
from dms.errors import DmsError
from models.errors import ModelError

USER_ERRORS: tuple[type[BaseException], ...] = (ControlError, DmsError, ModelError, BridgeError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hmvfas",
        description="HM-VFAS: human-machine shared vehicle-following assistance. Driver monitoring from video "
        "estimates the driver's reaction time R; the controller shares acceleration authority with the driver.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from control import cli as control_cli

    control_cli.register(sub)
    try:
        from dms import cli as dms_cli
    except ImportError:  # dms CLI not built yet
        pass
    else:
        dms_cli.register(sub)
    from bridge import commands

    commands.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"hmvfas {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hmvfas {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
