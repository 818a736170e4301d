"""The ``hmvfas`` command line: one entry point, sub-commands registered by each package.

Layout of this subpackage (below the process entry points it calls, never imported by them):

- ``bridge.cli`` (here): :func:`main` (the console script) and :func:`build_parser`;
- :mod:`bridge.cli.commands`: the bridge's sub-commands ``control``, ``vision``, ``run``, ``router``;
- :mod:`bridge.cli.demo`: ``hmvfas demo``, which calls the command functions directly (no parser);
- :mod:`bridge.cli.info`: ``hmvfas info OUT``, the provenance of an output folder.

Each package exposes ``register(subparsers)`` in its ``cli`` module (``control.cli``, ``dms.cli``); a
registered sub-command sets ``func(args) -> int``. Heavy imports (torch, zenoh, rerun) happen inside the
handlers, so ``hmvfas --help`` and ``hmvfas simulate`` stay fast and never load torch.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from bridge.errors import BridgeError
from control.errors import ControlError
from control.infra.outputs import OutputWriteError
from dms.errors import DmsError
from models.errors import ModelError

USER_ERRORS: tuple[type[BaseException], ...] = (ControlError, DmsError, ModelError, BridgeError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hmvfas",
        description="HM-VFAS: human-machine shared vehicle-following assistance. Driver monitoring from video "
        "estimates the driver's reaction time R; the controller shares acceleration authority with the driver.",
    )
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more diagnostics on stderr (debug messages)"
    )
    parser.add_argument(
        "-q", "--quiet", action="count", default=0, help="fewer diagnostics: -q warnings and errors, -qq errors only"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from bridge.cli import commands, demo, info
    from control import cli as control_cli
    from dms import cli as dms_cli

    control_cli.register(sub)
    dms_cli.register(sub)
    commands.register(sub)
    demo.register(sub)
    info.register(sub)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hmvfas")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked (keeps start-up lean)."""

    def __init__(self, option_strings: Sequence[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(f"hmvfas {_version()}")
        parser.exit()


def _tolerate_any_file_name() -> None:
    """A file name that is not valid UTF-8 (surrogate escapes) printed on a strict UTF-8 terminal would raise
    UnicodeEncodeError: stdout writes its original bytes, stderr a backslash escape."""
    for stream, errors in ((sys.stdout, "surrogateescape"), (sys.stderr, "backslashreplace")):
        if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
            stream.reconfigure(errors=errors)


class Terminated(BaseException):
    """SIGTERM reached a command that installs no handler of its own: unwind like Ctrl-C, exit 143 (a
    BaseException, like KeyboardInterrupt, so that no `except Exception` on the way swallows it)."""


# the commands that load torch and OpenCV in this process (hmvfas run's children are vision and control)
NATIVE_COMMANDS = frozenset({"dms", "vision"})


class _StopSignals:
    """Ctrl-C -> KeyboardInterrupt (exit 130), SIGTERM -> :class:`Terminated` (exit 143) for every command (a
    long-running command replaces them with its own stop flag), remembering which one came: a stop signal that
    lands inside an import can surface as another exception (numpy turns it into an ImportError), and the
    command must still end as interrupted, in one line, not with that exception's traceback."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._deferring = False

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """Hold a stop signal back while the block runs (recorded, raised at its end): an exception thrown
        into torch's C++ start-up (its import) aborts the process (SIGABRT) instead of unwinding."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
        if self.received == signal.SIGTERM:
            raise Terminated()
        if self.received is not None:
            raise KeyboardInterrupt

    def install(self) -> None:
        """Set the handlers, then unblock both signals: ``hmvfas run`` starts its children with them blocked,
        so one sent during interpreter start-up arrives here, not as a traceback."""
        signal.signal(signal.SIGINT, self._interrupt)
        signal.signal(signal.SIGTERM, self._terminate)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))

    def _interrupt(self, signum: int, frame: object) -> None:
        self.received = self.received or signum
        if not self._deferring:
            raise KeyboardInterrupt

    def _terminate(self, signum: int, frame: object) -> None:
        self.received = self.received or signum
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the unwinding itself must not be interrupted
        if not self._deferring:
            raise Terminated()

    def status(self, command: str | None, terminated: bool) -> int:
        """Print the one line and return 130 (SIGINT) or 143 (SIGTERM)."""
        term = terminated or self.received == signal.SIGTERM
        who = f"hmvfas {command}" if command else "hmvfas"
        what = ("terminated (SIGTERM)" if term else "interrupted") if command else (
            "terminated while starting" if term else "interrupted while starting"
        )
        print(f"{who}: {what}", file=sys.stderr)
        return 143 if term else 130


def main(argv: Sequence[str] | None = None) -> int:
    """The ``hmvfas`` console script. Exit status: 0 done, 1 failed (e.g. a collision), 2 bad input (one line),
    130 Ctrl-C (SIGINT), 143 SIGTERM."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _main(argv)
    finally:  # called in-process (tests, embedding): leave the caller's handlers as they were
        for s, h in previous.items():
            if h is not None:
                signal.signal(s, h)


def _main(argv: Sequence[str] | None) -> int:
    from bridge.logs import configure_logging, level_from_flags

    _tolerate_any_file_name()
    stop = _StopSignals()
    command: str | None = None
    try:
        stop.install()
        parser = build_parser()
        args = parser.parse_args(argv)
        command = args.command
        configure_logging(level_from_flags(args.verbose, args.quiet))
        if command in NATIVE_COMMANDS:
            with stop.deferred():
                import cv2  # noqa: F401  (loaded here, with stop signals held back: see _StopSignals.deferred)
                import torch  # noqa: F401
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return stop.status(command, terminated=False)
    except Terminated:
        return stop.status(command, terminated=True)
    except USER_ERRORS as exc:
        if stop.received is not None:  # a stop signal inside an import, re-raised as another error
            return stop.status(command, terminated=False)
        print(f"hmvfas{f' {command}' if command else ''}: error: {exc}", file=sys.stderr)
        return 2
    except OutputWriteError as exc:  # a write failed mid-run (disk full, permission, vanished folder)
        if stop.received is not None:
            return stop.status(command, terminated=False)
        print(f"hmvfas{f' {command}' if command else ''}: error: {exc}", file=sys.stderr)
        return 1
    except Exception:
        if stop.received is not None:
            return stop.status(command, terminated=False)
        raise
