"""Zenoh configuration and session opening.

Defaults are safe for one machine: peer mode, multicast and gossip scouting off (nothing is discovered,
only the endpoints given are used), listen endpoints bound to loopback, and a short link lease (1 s instead of
Zenoh's 10 s) so that a hung peer is declared dead quickly. ``--zenoh-config PATH.json5`` loads a full Zenoh
configuration (TLS, access control, ...) as the base; without it, the file named by ``$ZENOH_CONFIG`` (Zenoh's
own convention) is; explicitly given ``--listen`` / ``--connect`` / ``--mode`` still win.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridge.auth import Credentials, check_open_session, load_credentials
from bridge.errors import BridgeError

MODES = ("peer", "client", "router")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # where a lone `hmvfas control` listens and `hmvfas vision` dials
CONFIG_ENV = "ZENOH_CONFIG"  # Zenoh's own variable for a configuration file (zenoh.Config.from_env)


def zenoh_config_path(given: Path | None) -> Path | None:
    """The Zenoh configuration file to use: ``--zenoh-config`` when given, else ``$ZENOH_CONFIG`` when set and
    not empty (a missing file named there is one line, BridgeError), else None (the built-in defaults)."""
    if given is not None:
        return given
    named = os.environ.get(CONFIG_ENV, "").strip()
    if not named:
        return None
    path = Path(named)
    if not path.is_file():
        raise BridgeError(f"${CONFIG_ENV} names {path}, which is not a file (unset it or give --zenoh-config)")
    return path


@dataclass(frozen=True)
class ZenohSettings:
    """How one process joins Zenoh. Endpoints look like ``tcp/127.0.0.1:7447``."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_path: Path | None = None  # a JSON5 Zenoh configuration used as the base
    lease_ms: int = 1000  # link lease: a silent peer is dropped after this long, ms
    keep_alive: int = 4  # keep-alive messages per lease period
    connect_retry_ms: int = 100  # first retry period of an unreachable connect endpoint, ms
    multicast: bool = False
    extra: dict[str, Any] = field(default_factory=dict)  # further "path/to/key": value insertions
    auth: Credentials | None = None  # usrpwd authentication (bridge.auth)
    listen_none: bool = False  # dial only: no listen endpoint at all (the vision process, see settings_from_options)


def _check_endpoint(ep: str) -> str:
    proto, sep, rest = ep.partition("/")
    if not sep or not proto or not rest:
        raise BridgeError(f"invalid Zenoh endpoint {ep!r}: expected PROTO/ADDRESS, e.g. tcp/127.0.0.1:7447")
    return ep


def build_config(settings: ZenohSettings) -> Any:
    """A ``zenoh.Config`` for ``settings`` (raises BridgeError for a bad file, endpoint or value)."""
    # lazy: loads zenoh (start-up time)
    import zenoh

    if settings.mode not in MODES:
        raise BridgeError(f"invalid Zenoh mode {settings.mode!r}: choose one of {', '.join(MODES)}")
    try:
        if settings.config_path is not None:
            path = Path(settings.config_path)
            if not path.is_file():
                raise BridgeError(f"Zenoh configuration {path} not found")
            cfg = zenoh.Config.from_file(str(path))
        else:
            cfg = zenoh.Config()
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
            cfg.insert_json5("scouting/gossip/enabled", json.dumps(settings.multicast))
            cfg.insert_json5("transport/link/tx/lease", str(int(settings.lease_ms)))
            cfg.insert_json5("transport/link/tx/keep_alive", str(int(settings.keep_alive)))
            retry = {
                "period_init_ms": int(settings.connect_retry_ms),
                "period_max_ms": 1000,
                "period_increase_factor": 2,
            }
            cfg.insert_json5("connect/retry", json.dumps(retry))
            if settings.listen_none and not settings.listen:
                cfg.insert_json5("listen/endpoints", json.dumps([]))
            elif not settings.listen and settings.mode != "client":
                # never listen on every interface by default (Zenoh's own default is tcp/[::]:0)
                cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        if settings.config_path is None or settings.mode != "peer":
            cfg.insert_json5("mode", json.dumps(settings.mode))
        if settings.listen:
            cfg.insert_json5("listen/endpoints", json.dumps([_check_endpoint(e) for e in settings.listen]))
        if settings.connect:
            cfg.insert_json5("connect/endpoints", json.dumps([_check_endpoint(e) for e in settings.connect]))
        for key, value in settings.extra.items():
            cfg.insert_json5(key, json.dumps(value))
        if settings.auth is not None:
            cfg.insert_json5("transport/auth/usrpwd", json.dumps(settings.auth.usrpwd()))
    except zenoh.ZError as exc:
        raise BridgeError(f"invalid Zenoh configuration: {exc}") from None
    return cfg


def open_session(settings: ZenohSettings) -> Any:
    """Open a Zenoh session. An unreachable connect endpoint does not fail: the session keeps retrying."""
    # lazy: loads zenoh (start-up time)
    import zenoh

    cfg = build_config(settings)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise BridgeError(f"cannot open Zenoh session: {str(exc).splitlines()[0]}") from None


def _endpoints(cfg: Any, key: str) -> list[str]:
    try:
        value = json.loads(cfg.get_json(key))
        mode = json.loads(cfg.get_json("mode")) or "peer"
    except Exception:  # key absent
        return []
    if isinstance(value, dict):  # per-mode values: only this session's mode applies
        value = value.get(mode) or []
    return [str(e) for e in (value if isinstance(value, list) else [value])]


def describe_endpoints(cfg: Any) -> str:
    """Where a session listens and what it dials, from its effective configuration (file and options):
    ``listens on tcp/127.0.0.1:7447; dials tcp/10.0.0.2:7447``; port 0 reads "a free port"."""

    def show(ep: str) -> str:
        return f"{ep} (a free port)" if ep.split("#", 1)[0].endswith(":0") else ep

    listen = [show(e) for e in _endpoints(cfg, "listen/endpoints")]
    connect = _endpoints(cfg, "connect/endpoints")
    parts = ([f"listens on {', '.join(listen)}"] if listen else []) + (
        [f"dials {', '.join(connect)}"] if connect else []
    )
    return "; ".join(parts) or "no endpoints"


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it; a small race remains)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def wait_for_tcp(host: str, port: int, timeout_s: float) -> bool:
    """True once something accepts TCP connections on host:port, False after ``timeout_s``."""

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


@dataclass(frozen=True)
class ZenohOptions:
    """The Zenoh options of a command line (``--mode``, ``--listen``, ``--connect``, ``--zenoh-config``,
    ``--lease-ms``, ``--auth``, ``--insecure``; bridge.cli.options builds it), before the defaults of
    :func:`settings_from_options`."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: Path | None = None
    lease_ms: int | None = None  # None: the bridge configuration's [zenoh] lease_ms
    auth: Path | None = None  # credentials file (hmvfas auth init)
    insecure: bool = False  # allow non-loopback endpoints without credentials


def settings_from_options(opts: ZenohOptions, default_lease_ms: int = 1000, role: str = "") -> ZenohSettings:
    """ZenohSettings from a command line's :class:`ZenohOptions`.

    With no endpoint and no configuration file at all, a peer-mode ``role="controller"`` listens on
    :data:`DEFAULT_ENDPOINT` and a ``role="vision"`` connects to it, so ``hmvfas control`` and
    ``hmvfas vision SOURCE`` started in two terminals find each other (there is no scouting). A vision process
    without ``--listen`` and without a configuration file listens nowhere: it only dials, so no peer can dial it
    and subscribe to its driver state or query it (its estimates go to the peers it dialled).
    """
    lease = default_lease_ms if opts.lease_ms is None else int(opts.lease_ms)
    if lease <= 0:
        raise BridgeError("--lease-ms must be positive")
    listen, connect = tuple(opts.listen), tuple(opts.connect)
    config_path = zenoh_config_path(opts.zenoh_config)
    if not listen and not connect and config_path is None and opts.mode == "peer":
        if role == "controller":
            listen = (DEFAULT_ENDPOINT,)
        elif role == "vision":
            connect = (DEFAULT_ENDPOINT,)
    settings = ZenohSettings(
        mode=opts.mode,
        listen=listen,
        connect=connect,
        config_path=config_path,
        lease_ms=lease,
        auth=None if opts.auth is None else load_credentials(opts.auth),
        listen_none=role == "vision" and not listen and config_path is None and opts.mode == "peer",
    )
    # before any model loading or session: refuse an unauthenticated non-loopback session, announce an open one
    prog = {"controller": "hmvfas control", "vision": "hmvfas vision"}.get(role, "hmvfas")
    check_open_session(build_config(settings), insecure=opts.insecure, prog=prog)
    return settings
