"""Process entry points of ``hmvfas run`` (both processes on loopback) and ``hmvfas router``."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from bridge.auth import check_open_session, load_credentials, run_credentials
from bridge.errors import BridgeError
from bridge.launcher import RunOutcome, RunPlan, hmvfas_argv, parent_watch_argv, plan_endpoint, run_children
from bridge.process import StopSignals
from bridge.recording import RecordingHost
from bridge.recording.config import RecordingConfig
from bridge.settings import RunSection, load_bridge_config
from bridge.supervise import RestartPolicy
from bridge.zsession import ZenohSettings, build_config, describe_endpoints, open_session, zenoh_config_path
from control.infra.atomic import atomic_write
from control.infra.provenance import Invocation, build_provenance


def _opt(flag: str, value: Any) -> list[str]:
    return [] if value is None else [flag, str(value)]


class _Terminated(BaseException):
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
    sets: tuple[str, ...] = ()  # --set TABLE.KEY=VALUE of the dms configuration, handed to the vision process
    device: str | None = None
    camera: int | None = None  # deprecated --camera N
    scenario: str = "eq62"
    controller: str = "a-ftsmc"
    plant: str = "builtin"
    sumo_config: str | None = None
    ego: str | None = None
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


@dataclass(frozen=True)
class RouterOptions:
    """What ``hmvfas router`` needs (bridge.cli.options builds it from its command line)."""

    listen: tuple[str, ...] = ()  # none: tcp/127.0.0.1:7447
    zenoh_config: Path | None = None
    auth: Path | None = None
    insecure: bool = False


def main_run(opts: RunOptions) -> int:
    """``hmvfas run``; SIGTERM unwinds like Ctrl-C (children stopped, credentials removed) and exits 143."""
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return run_system(opts)
    except _Terminated:
        print("hmvfas run: terminated (SIGTERM): both processes stopped", file=sys.stderr, flush=True)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_system(args: RunOptions) -> int:
    """Both processes on loopback until the scenario ends or Ctrl-C; returns the exit status."""
    # lazy: loads OpenCV (start-up time)
    from dms.session import parse_source

    source = parse_source(args.source, args.camera)
    cfg = load_bridge_config(args.bridge_config)
    vehicle = args.vehicle or cfg.bridge.vehicle
    port, endpoint = plan_endpoint(args.port)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise BridgeError(f"--out {out} is a file: give a folder")
    t_start = time.time()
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
        # the driver's calibration, kept by each vision process for the next one (removed with the run)
        snapshot = stack.enter_context(private_run_folder()) / "driver_snapshot.json"
        common += ["--auth", str(creds.dictionary_path), *(["--insecure"] if args.insecure else [])]
        host = stack.enter_context(RecordingHost(rec)) if rec.enabled else None
        ctrl = _control_argv(args, endpoint, startup, out, [*common, *(host.child_argv("control") if host else [])])

        def vision_argv(instance: int) -> list[str]:
            """Instance 0 writes OUT/vision, restart n writes OUT/vision-restart-n (never over another's)."""
            return [
                *hmvfas_argv(),
                "vision",
                str(source.camera) if source.camera is not None else str(source.path),
                "--connect",
                endpoint,
                *(["--live"] if args.live else []),
                *(["--loop"] if args.loop else []),
                *_opt("--config", args.config),
                *(arg for s in args.sets for arg in ("--set", s)),
                *_opt("--device", args.device),
                "--out",
                str(out / vision_folder(instance)),
                "--nice",
                "5",
                "--driver-snapshot",
                str(snapshot),
                *common,
                *(host.child_argv("vision") if host else []),
            ]

        print(
            f"hmvfas run: controller listens on {endpoint}; vision connects (peer to peer, no multicast, "
            f"authenticated as {creds.user!r})",
            file=sys.stderr,
            flush=True,
        )
        plan = RunPlan(
            ctrl,
            vision_argv,
            port,
            cfg.run.shutdown_grace_s,
            restart_policy(cfg.run, startup),
            standby=cfg.run.vision_standby,
        )
        outcome = run_children(plan)
        rrd = host.finish() if host is not None else None
        if host is not None:
            host.wait_while_serving()
    return report_run(out, outcome, t_start, rrd)


def _control_argv(args: RunOptions, endpoint: str, startup_s: float, out: Path, common: list[str]) -> list[str]:
    """The controller child's command line: it listens on ``endpoint`` and waits ``startup_s`` for vision."""
    return [
        *hmvfas_argv(),
        "control",
        "--listen",
        endpoint,
        "--scenario",
        args.scenario,
        "--controller",
        args.controller,
        "--plant",
        args.plant,
        *_opt("--sumo-config", args.sumo_config),
        *_opt("--ego", args.ego),
        *_opt("--config", args.control_config),
        *_opt("--duration", args.duration),
        "--time-scale",
        str(args.time_scale),
        *_opt("--stale-limit", args.stale_limit),
        "--rt-priority",
        str(args.rt_priority),
        "--wait-for-vision",
        str(startup_s),
        "--out",
        str(out / "control"),
        *common,
    ]


@contextmanager
def private_run_folder() -> Iterator[Path]:
    """A folder only this user can enter (0700; in ``$XDG_RUNTIME_DIR`` when set, else the temporary folder),
    removed with everything in it when the block ends (also on errors and SIGTERM)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    folder = Path(tempfile.mkdtemp(prefix="hmvfas-run-", dir=base if base and os.path.isdir(base) else None))
    try:
        os.chmod(folder, 0o700)
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def vision_folder(instance: int) -> str:
    return "vision" if instance == 0 else f"vision-restart-{instance}"


def restart_policy(run: RunSection, startup_timeout_s: float) -> RestartPolicy:
    return RestartPolicy(
        hang_limit_s=run.vision_hang_limit_s,
        startup_timeout_s=startup_timeout_s,
        backoff_s=run.vision_restart_backoff_s,
        backoff_max_s=run.vision_restart_backoff_max_s,
        max_per_minute=run.vision_restarts_per_minute,
    )


def _written_since(path: Path, t_wall_s: float) -> bool:
    """True when ``path`` exists and was written by this run (a stale file of an earlier run does not count)."""
    try:
        return path.stat().st_mtime >= t_wall_s - 1.0
    except OSError:
        return False


def report_run(out: Path, outcome: RunOutcome, t_start_wall_s: float, rrd: Path | None) -> int:
    """OUT/summary.json (how the run ended, the vision restarts), the result lines of the outputs that exist,
    the one-line reason of a failed run last; returns the exit status."""

    control_ok = _written_since(out / "control" / "summary.json", t_start_wall_s)
    visions = [vision_folder(i) for i in range(outcome.vision_instances)]
    vision_ok = [v for v in visions if _written_since(out / v / "summary.json", t_start_wall_s)]
    summary = {
        "stopped_by": outcome.stopped_by,
        "exit_status": outcome.exit_status,
        "reason": outcome.reason,
        "controller_status": outcome.controller_status,
        "controller_results": "control" if control_ok else None,
        "vision_processes": outcome.vision_instances,
        "vision_results": vision_ok,
        "vision_restarts": len(outcome.restarts),
        "restarts": [asdict(r) for r in outcome.restarts],
        "started_at_wall_s": t_start_wall_s,
        "finished_at_wall_s": time.time(),
        # the run's own provenance; its processes' (configuration, inputs, models) are in control/ and vision*/
        "provenance": build_provenance(Invocation("run"), config={}, inputs=[]),
    }
    atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    if control_ok:
        print(f"hmvfas run: controller results in {out / 'control'} (summary.json, control_trace.csv)")
    else:
        print("hmvfas run: no controller results (the controller wrote none)", file=sys.stderr)
    for v in vision_ok:
        print(f"hmvfas run: vision results in {out / v} (frames.csv, summary.json)")
    if outcome.restarts:
        print(f"hmvfas run: {len(outcome.restarts)} vision restart(s); see {out / 'summary.json'}")
    if rrd is not None:
        print(f"hmvfas run: Rerun recording {rrd} (open with: rerun {rrd})")
    if outcome.stopped_by == "SIGTERM":
        print("hmvfas run: terminated (SIGTERM): both processes stopped", file=sys.stderr, flush=True)
    if outcome.reason is not None:
        print(f"hmvfas run: error: {outcome.reason}", file=sys.stderr, flush=True)
    return outcome.exit_status


def main_router(args: RouterOptions) -> int:
    """``hmvfas router`` until SIGINT (exit 130) or SIGTERM (exit 143); ``--auth``/``--insecure`` as for the
    other commands (an unauthenticated router is allowed on loopback only)."""

    listen = tuple(args.listen) or ("tcp/127.0.0.1:7447",)
    signals = StopSignals().install()
    auth = None if args.auth is None else load_credentials(args.auth)
    settings = ZenohSettings(mode="router", listen=listen, config_path=zenoh_config_path(args.zenoh_config), auth=auth)
    cfg = build_config(settings)
    check_open_session(cfg, insecure=args.insecure, prog="hmvfas router")
    session = open_session(settings)
    try:
        print(f"hmvfas router: {describe_endpoints(cfg)} (Ctrl-C to stop)", flush=True)
        while not signals.event.wait(0.5):
            pass
    finally:
        session.close()
    print(f"hmvfas router: stopped ({signals.by or 'stopped'})", flush=True)
    return 143 if signals.by == "SIGTERM" else 130
