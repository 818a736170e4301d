"""Process entry points of ``hmvfas run`` (both processes on loopback) and ``hmvfas router``."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError
from bridge.launcher import RunPlan, check_source, hmvfas_argv, parent_watch_argv, plan_endpoint, run_children
from bridge.settings import load_bridge_config


def _opt(flag: str, value: Any) -> list[str]:
    return [] if value is None else [flag, str(value)]


class _Terminated(Exception):
    """SIGTERM reached ``hmvfas run``: unwind (children stopped, credentials removed), exit 143."""


def _raise_terminated(signum: int, frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the unwinding itself must not be interrupted
    raise _Terminated()


def main_run(args: argparse.Namespace) -> int:
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _main_run(args)
    except _Terminated:
        print("hmvfas run: terminated (SIGTERM): both processes stopped", file=sys.stderr, flush=True)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main_run(args: argparse.Namespace) -> int:
    from bridge.auth import load_credentials, run_credentials
    from bridge.recording import RecordingHost, config_from_args

    check_source(args.source)
    cfg = load_bridge_config(args.bridge_config)
    vehicle = args.vehicle or cfg.bridge.vehicle
    port, endpoint = plan_endpoint(args.port)
    out: Path = args.out
    startup = args.startup_timeout if args.startup_timeout is not None else cfg.run.startup_timeout_s
    common = [
        *_opt("--vehicle", vehicle),
        *_opt("--bridge-config", args.bridge_config),
        *_opt("--zenoh-config", args.zenoh_config),
        *parent_watch_argv(),
    ]
    rec = config_from_args(args)
    given = load_credentials(args.auth) if args.auth is not None else None
    with ExitStack() as stack:
        # fresh credentials for this run unless --auth: removed when this block ends (also on errors, SIGTERM)
        creds = given if given is not None else stack.enter_context(run_credentials())
        common += ["--auth", str(creds.dictionary_path), *(["--insecure"] if args.insecure else [])]
        host = stack.enter_context(RecordingHost(rec)) if rec.enabled else None
        ctrl = [
            *hmvfas_argv(),
            "control",
            "--listen",
            endpoint,
            "--scenario",
            args.scenario,
            "--controller",
            args.controller,
            *_opt("--config", args.config),
            *_opt("--duration", args.duration),
            "--time-scale",
            str(args.time_scale),
            *_opt("--stale-limit", args.stale_limit),
            "--rt-priority",
            str(args.rt_priority),
            "--wait-for-vision",
            str(startup),
            "--out",
            str(out / "control"),
            *common,
            *(host.child_argv("control") if host else []),
        ]
        vision = [
            *hmvfas_argv(),
            "vision",
            args.source,
            "--connect",
            endpoint,
            *(["--live"] if args.live else []),
            *(["--loop"] if args.loop else []),
            *_opt("--dms-config", args.dms_config),
            "--out",
            str(out / "vision"),
            "--nice",
            "5",
            *common,
            *(host.child_argv("vision") if host else []),
        ]
        print(
            f"hmvfas run: controller listens on {endpoint}; vision connects (peer to peer, no multicast, "
            f"authenticated as {creds.user!r})",
            file=sys.stderr,
            flush=True,
        )
        rc = run_children(RunPlan(ctrl, vision, port, cfg.run.shutdown_grace_s))
        rrd = host.finish() if host is not None else None
        if host is not None:
            host.wait_while_serving()
    print(f"hmvfas run: controller results in {out / 'control'} (summary.json, control_trace.csv)")
    print(f"hmvfas run: vision results in {out / 'vision'} (frames.csv, summary.json)")
    if rrd is not None:
        print(f"hmvfas run: Rerun recording {rrd} (open with: rerun {rrd})")
    return rc


def main_router(args: argparse.Namespace) -> int:
    from bridge.zsession import ZenohSettings, open_session

    listen = tuple(args.listen) or ("tcp/127.0.0.1:7447",)
    stop = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    session = open_session(ZenohSettings(mode="router", listen=listen, config_path=args.zenoh_config))
    try:
        print(f"hmvfas router: listening on {', '.join(listen)} (Ctrl-C to stop)", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    print("hmvfas router: stopped", flush=True)
    return 0


def check_parent(pid: int | None) -> None:
    """Raise BridgeError when the given parent process is gone (children of hmvfas run follow it)."""
    import os

    if pid is not None and os.getppid() != pid:
        raise BridgeError("the parent `hmvfas run` process is gone")
