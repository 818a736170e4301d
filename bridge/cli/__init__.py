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
import io
import os
import re
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from bridge.cli import commands, demo, info
from bridge.errors import BridgeError
from bridge.logs import configure_logging, level_from_flags
from control import cli as control_cli
from control.errors import ControlError
from control.infra.outputs import OutputWriteError
from dms import cli as dms_cli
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
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    control_cli.register(sub)
    dms_cli.register(sub)
    commands.register(sub)
    demo.register(sub)
    info.register(sub)
    add_diagnostics_options(parser)  # last: on every sub-command registered above
    return parser


VERBOSE_HELP = (
    "more diagnostics on stderr: debug messages (the device, the weights and their hashes, whether the native "
    "kernels are used and why, the configuration file in effect)"
)
QUIET_HELP = "fewer diagnostics: -q warnings and errors, -qq errors only"


def add_diagnostics_options(parser: argparse.ArgumentParser, depth: int = 0) -> None:
    """``-v/--verbose`` and ``-q/--quiet`` on ``parser`` and on every sub-command below it, so that they work
    before or after the sub-command (``hmvfas -v dms CLIP``, ``hmvfas dms CLIP -q``). Each level counts into
    its own attribute (``verbose``, ``verbose_1``, ...: argparse copies a sub-command's namespace over its
    parent's, so one shared attribute would lose the count given before the sub-command);
    :func:`diagnostics_flags` adds them up."""
    suffix = f"_{depth}" if depth else ""
    default: Any = 0 if depth == 0 else argparse.SUPPRESS
    parser.add_argument("-v", "--verbose", dest=f"verbose{suffix}", action="count", default=default, help=VERBOSE_HELP)
    parser.add_argument("-q", "--quiet", dest=f"quiet{suffix}", action="count", default=default, help=QUIET_HELP)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in {id(p): p for p in action.choices.values()}.values():  # aliases share a parser
                add_diagnostics_options(child, depth + 1)


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """``parser.parse_args``, but an unknown argument is reported by the sub-command it was given to, with that
    command's usage (``hmvfas simulate: error: unrecognized arguments: --duration 1``), not the top level's."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        leaf = parser
        while True:
            sub = next((a for a in leaf._actions if isinstance(a, argparse._SubParsersAction)), None)
            name = None if sub is None else getattr(args, str(sub.dest), None)
            if sub is None or name not in sub.choices:
                break
            leaf = sub.choices[name]
        leaf.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def diagnostics_flags(args: argparse.Namespace) -> tuple[int, int]:
    """(-v count, -q count) given anywhere on the command line (see :func:`add_diagnostics_options`)."""
    found = vars(args)

    def total(name: str) -> int:
        return sum(int(v) for k, v in found.items() if k == name or re.fullmatch(rf"{name}_\d+", k))

    return total("verbose"), total("quiet")


def _version() -> str:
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


STDOUT_CLOSED = 141  # 128 + SIGPIPE: what a shell reports for a command stopped by a closed pipe


def _stdout_closed() -> int:
    """The reader of stdout went away (``hmvfas scenarios run --json | head``): stop quietly. As Python's
    documentation of SIGPIPE recommends, stdout is pointed at devnull so that the flush at interpreter exit
    does not raise the same error again (a second traceback)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stdout is not a file descriptor (in-process callers): nothing left to flush into the pipe
    return STDOUT_CLOSED


def _reraise_closed_pipe(exc: BaseException) -> None:
    """A command that wrapped the closed stdout's BrokenPipeError in its own error (``except OSError``) still
    ends quietly: the BrokenPipeError is raised again for :func:`main`."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, BrokenPipeError):
            raise seen
        seen = seen.__cause__ or seen.__context__


def main(argv: Sequence[str] | None = None) -> int:
    """The ``hmvfas`` console script. Exit status: 0 done, 1 failed (e.g. a collision), 2 bad input (one line),
    130 Ctrl-C (SIGINT), 141 stdout closed by its reader (quietly), 143 SIGTERM."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            status = _main(argv)
        finally:  # flushed here, inside the handler below (also for --help and --version: SystemExit)
            sys.stdout.flush()
        return status
    except BrokenPipeError:
        return _stdout_closed()
    finally:  # called in-process (tests, embedding): leave the caller's handlers as they were
        for s, h in previous.items():
            if h is not None:
                signal.signal(s, h)


def _main(argv: Sequence[str] | None) -> int:
    _tolerate_any_file_name()
    stop = _StopSignals()
    command: str | None = None
    try:
        stop.install()
        parser = build_parser()
        args = parse_args(parser, argv)
        command = args.command
        configure_logging(level_from_flags(*diagnostics_flags(args)))
        if command in NATIVE_COMMANDS:
            with stop.deferred():
                # lazy: loads OpenCV, torch (start-up time)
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
        _reraise_closed_pipe(exc)
        print(f"hmvfas{f' {command}' if command else ''}: error: {exc}", file=sys.stderr)
        return 2
    except OutputWriteError as exc:  # a write failed mid-run (disk full, permission, vanished folder)
        if stop.received is not None:
            return stop.status(command, terminated=False)
        _reraise_closed_pipe(exc)
        print(f"hmvfas{f' {command}' if command else ''}: error: {exc}", file=sys.stderr)
        return 1
    except Exception:
        if stop.received is not None:
            return stop.status(command, terminated=False)
        raise
