"""The argument groups several commands share: ``--rerun*`` (and the privacy flags), Zenoh
(``--connect/--listen/--mode/--zenoh-config/--lease-ms`` and ``--auth``), ``--set``. Light: importing it
loads no process code (bridge.cli.options turns what they parse into typed options)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from bridge.auth import add_auth_arguments
from bridge.recording.config import DEFAULT_GRPC_PORT, DEFAULT_JPEG_QUALITY, DEFAULT_QUEUE_SIZE, DEFAULT_WEB_PORT
from bridge.zsession import CONFIG_ENV, DEFAULT_ENDPOINT, MODES


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--rerun*`` flags (and the privacy flags) to a sub-command's parser."""
    g = parser.add_argument_group("Rerun diagnostics (video, face, signals and decisions on one timeline)")
    g.add_argument("--rerun", metavar="PATH.rrd", type=Path, default=None,
                   help="write a Rerun recording to PATH.rrd (open it later with `rerun PATH.rrd`)")
    g.add_argument("--rerun-spawn", action="store_true",
                   help="start the native Rerun viewer and stream to it")
    g.add_argument("--rerun-serve", action="store_true",
                   help="serve the Rerun web viewer (http://BIND:WEB_PORT) and stream to it")
    g.add_argument("--rerun-bind", default="127.0.0.1", metavar="ADDR",
                   help="address the web viewer binds to (default 127.0.0.1: this machine only)")
    g.add_argument("--rerun-web-port", type=int, default=DEFAULT_WEB_PORT, metavar="PORT",
                   help=f"web viewer HTTP port (default {DEFAULT_WEB_PORT})")
    g.add_argument("--rerun-grpc-port", type=int, default=DEFAULT_GRPC_PORT, metavar="PORT",
                   help=f"gRPC port of the viewer/proxy (default {DEFAULT_GRPC_PORT})")
    g.add_argument("--no-frames", action="store_true",
                   help="privacy: log everything except the camera images (driver video is personal data)")
    g.add_argument("--blur-faces", action="store_true",
                   help="privacy: blur the face region of logged frames "
                   "(the whole frame when no face is found)")
    g.add_argument("--rerun-jpeg-quality", type=int, default=DEFAULT_JPEG_QUALITY, metavar="Q",
                   help="JPEG quality of logged frames, 1..100; 0 logs raw images "
                   f"(default {DEFAULT_JPEG_QUALITY})")
    g.add_argument("--rerun-queue", type=int, default=DEFAULT_QUEUE_SIZE, metavar="N",
                   help="frames buffered for the logging thread before frames are dropped "
                   f"(default {DEFAULT_QUEUE_SIZE})")
    # Set by `hmvfas run` for its child processes: one recording id, and the live proxy to stream to.
    g.add_argument("--rerun-recording-id", default=None, help=argparse.SUPPRESS)
    g.add_argument("--rerun-connect", default=None, help=argparse.SUPPRESS)
    g.add_argument("--rerun-part", action="store_true", help=argparse.SUPPRESS)  # the parent compacts the parts


def add_zenoh_arguments(parser: Any, *, default_mode: str = "peer") -> None:
    """The shared ``--connect/--listen/--mode/--zenoh-config`` options."""
    g = parser.add_argument_group("Zenoh")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to dial, e.g. tcp/192.168.1.10:7447 (repeatable; with no endpoint at all, "
        f"hmvfas vision dials {DEFAULT_ENDPOINT})",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to bind, e.g. tcp/0.0.0.0:7447 (repeatable; with no endpoint at all, hmvfas control "
        f"listens on {DEFAULT_ENDPOINT}; otherwise the default is loopback, random port)",
    )
    g.add_argument("--mode", choices=MODES, default=default_mode, help=f"Zenoh mode (default {default_mode})")
    g.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="PATH.json5",
        help=f"full Zenoh configuration (TLS, access control; default ${CONFIG_ENV} when set); "
        "--connect/--listen/--mode override it",
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        help="link lease: a hung peer is declared gone after this long (ms, default 1000)",
    )
    add_auth_arguments(parser)


def add_set_argument(p: argparse.ArgumentParser, what: str = "setting") -> None:
    """``--set TABLE.KEY=VALUE`` (repeatable), as ``hmvfas dms`` has it."""
    p.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE", help=f"override one {what}"
    )
