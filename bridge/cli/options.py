"""The command line turned into typed options: the one place where an ``argparse.Namespace`` becomes the
options dataclass a process main takes (:class:`~bridge.controller_main.ControlOptions`,
:class:`~bridge.vision_main.VisionOptions`, :class:`~bridge.run_main.RunOptions`,
:class:`~bridge.run_main.RouterOptions`, :class:`~bridge.zsession.ZenohOptions`,
:class:`~bridge.recording.config.RecordingConfig`). The argument groups they read are
:mod:`bridge.cli.arguments`'s. The process code never sees argparse (tests/test_architecture.py).

It imports the process modules (and so torch, through the vision pipeline): bridge.cli.commands imports it in
its handlers only, so that ``hmvfas --help`` stays fast."""

from __future__ import annotations

import argparse

from bridge.controller_main import ControlOptions
from bridge.recording.config import RecordingConfig
from bridge.run_main import RouterOptions, RunOptions
from bridge.vision_main import VisionOptions
from bridge.zsession import ZenohOptions
from control.cli import check_plant_args


def recording_config(args: argparse.Namespace) -> RecordingConfig:
    """The ``RecordingConfig`` of the flags :func:`add_rerun_arguments` added."""
    return RecordingConfig(
        rrd_path=args.rerun,
        spawn=bool(args.rerun_spawn),
        serve=bool(args.rerun_serve),
        serve_bind=args.rerun_bind,
        web_port=int(args.rerun_web_port),
        grpc_port=int(args.rerun_grpc_port),
        connect_url=args.rerun_connect,
        recording_id=args.rerun_recording_id,
        frames=not args.no_frames,
        blur_faces=bool(args.blur_faces),
        jpeg_quality=int(args.rerun_jpeg_quality),
        queue_size=int(args.rerun_queue),
        compact=not args.rerun_part,
    )


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """The :class:`ZenohOptions` of the flags :func:`add_zenoh_arguments` added."""
    return ZenohOptions(
        mode=args.mode,
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        zenoh_config=args.zenoh_config,
        lease_ms=args.lease_ms,
        auth=args.auth,
        insecure=bool(args.insecure),
    )


def control_options(args: argparse.Namespace) -> ControlOptions:
    """``hmvfas control``'s options."""
    return ControlOptions(
        out=args.out,
        scenario=args.scenario,
        controller=args.controller,
        config=args.config,
        duration=args.duration,
        time_scale=args.time_scale,
        stale_limit=args.stale_limit,
        rt_priority=args.rt_priority,
        reaction_trace=args.reaction_trace,
        loop_trace=args.loop_trace,
        trace_start=args.trace_start,
        wait_for_vision=args.wait_for_vision,
        vehicle=args.vehicle,
        bridge_config=args.bridge_config,
        exit_with_parent=args.exit_with_parent,
        plant=args.plant,
        world=check_plant_args(args),
        zenoh=zenoh_options(args),
        recording=recording_config(args),
    )


def vision_options(args: argparse.Namespace) -> VisionOptions:
    """``hmvfas vision``'s options."""
    return VisionOptions(
        source=args.source,
        camera=args.camera,
        live=args.live,
        loop=args.loop,
        config=args.config,
        sets=tuple(args.sets),
        device=args.device,
        out=args.out,
        max_frames=args.max_frames,
        nice=args.nice,
        heartbeat_fd=args.heartbeat_fd,
        standby_fd=args.standby_fd,
        driver_snapshot=args.driver_snapshot,
        vehicle=args.vehicle,
        bridge_config=args.bridge_config,
        exit_with_parent=args.exit_with_parent,
        zenoh=zenoh_options(args),
        recording=recording_config(args),
    )


def run_options(args: argparse.Namespace) -> RunOptions:
    """``hmvfas run``'s options (the field names are the command's option names)."""
    return RunOptions(
        source=args.source,
        out=args.out,
        live=args.live,
        loop=args.loop,
        config=args.config,
        sets=tuple(args.sets),
        device=args.device,
        camera=args.camera,
        scenario=args.scenario,
        controller=args.controller,
        plant=args.plant,
        sumo_config=args.sumo_config,
        ego=args.ego,
        control_config=args.control_config,
        duration=args.duration,
        time_scale=args.time_scale,
        stale_limit=args.stale_limit,
        rt_priority=args.rt_priority,
        port=args.port,
        zenoh_config=args.zenoh_config,
        startup_timeout=args.startup_timeout,
        vehicle=args.vehicle,
        bridge_config=args.bridge_config,
        auth=args.auth,
        insecure=bool(args.insecure),
        recording=recording_config(args),
    )


def router_options(args: argparse.Namespace) -> RouterOptions:
    """``hmvfas router``'s options."""
    return RouterOptions(
        listen=tuple(args.listen),
        zenoh_config=args.zenoh_config,
        auth=args.auth,
        insecure=bool(args.insecure),
    )


__all__ = [
    "control_options",
    "recording_config",
    "router_options",
    "run_options",
    "vision_options",
    "zenoh_options",
]
