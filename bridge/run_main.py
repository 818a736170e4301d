"""Process entry points of ``hmvfas run`` (both processes on loopback) and ``hmvfas router``."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from contextlib import ExitStack
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from bridge.launcher import RunPlan, hmvfas_argv, parent_watch_argv, plan_endpoint, run_children
from bridge.recording.config import RecordingConfig
from bridge.settings import load_bridge_config


def _opt(flag: str, value: Any) -> list[str]:
    return [] if value is None else [flag, str(value)]


class _Terminated(Exception):
    """SIGTERM reached ``hmvfas run``: unwind (children stopped, credentials removed), exit 143."""


def _raise_terminated(signum: int, frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the unwinding itself must not be interrupted
    raise _Terminated()


@dataclass(frozen=True)
class RunOptions:
    """What ``hmvfas run`` needs; the field names are the command's option names (``--control-config`` ->
    ``control_config``). ``config`` and ``device`` are the vision side's, as for ``hmvfas dms``."""

    source: str | None
    out: Path = Path("out/run")
    live: bool = False
    loop: bool = False
    config: Path | None = None
    device: str | None = None
    camera: int | None = None  # deprecated --camera N
    scenario: str = "eq62"
    controller: str = "a-ftsmc"
    control_config: Path | None = None
    duration: float | None = None
    time_scale: float = 1.0
    stale_limit: float | None = None
    rt_priority: int = 10
    port: int | None = None
    zenoh_config: Path | None = None
    startup_timeout: float | None = None
    vehicle: str | None = None
    bridge_config: Path | None = None
    auth: Path | None = None  # credentials file (hmvfas auth init); None = fresh credentials for this run
    insecure: bool = False  # allow non-loopback endpoints without credentials
    recording: RecordingConfig = field(default_factory=RecordingConfig)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options of a parsed ``hmvfas run`` command line."""
        from bridge.recording import config_from_args

        names = [f.name for f in fields(cls) if f.name != "recording"]
        return cls(**{n: getattr(args, n) for n in names}, recording=config_from_args(args))


def main_run(args: argparse.Namespace) -> int:
    """``hmvfas run``; SIGTERM unwinds like Ctrl-C (children stopped, credentials removed) and exits 143."""
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return run_system(RunOptions.from_args(args))
    except _Terminated:
        print("hmvfas run: terminated (SIGTERM): both processes stopped", file=sys.stderr, flush=True)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_system(args: RunOptions) -> int:
    """Both processes on loopback until the scenario ends or Ctrl-C; returns the exit status."""
    from bridge.auth import load_credentials, run_credentials
    from bridge.recording import RecordingHost
    from dms.session import parse_source

    source = parse_source(args.source, args.camera)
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
    rec = args.recording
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
            *_opt("--config", args.control_config),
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
            str(source.camera) if source.camera is not None else str(source.path),
            "--connect",
            endpoint,
            *(["--live"] if args.live else []),
            *(["--loop"] if args.loop else []),
            *_opt("--config", args.config),
            *_opt("--device", args.device),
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
