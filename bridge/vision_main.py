"""Process entry point of ``hmvfas vision``: the dms run session on a source, every estimate published.

The loop is :func:`dms.session.run_session` (the same as ``hmvfas dms``: end-of-stream events, decoded and
dropped counts, the optional output folder); this process adds a hook that publishes each estimate over
Zenoh, hands the frame to the Rerun recorder, reports each estimate on the heartbeat pipe of a supervising
``hmvfas run`` (``--heartbeat-fd``) and stops when that parent is gone.

It says where its session listens and what it dials, warns when no controller matches its publisher (Zenoh's
matching status: 1.5 s after the start if none ever did, and whenever the last one disappears), shows a
one-line status on a terminal (frame rate, R, the driver's state, controller match, peers) and exits 1 when
none of its estimates had a subscriber. Exit status: 0 done, 1 nothing received the estimates, 2 bad input,
130 SIGINT, 143 SIGTERM.
"""

from __future__ import annotations

import logging
import os
import select
import signal
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

from bridge import keys
from bridge.logs import configure_logging
from bridge.process import check_parent
from bridge.recording.config import RecordingConfig
from bridge.recording.vision import VisionRecorder
from bridge.settings import load_bridge_config
from bridge.snapshot_file import SnapshotKeeper, restore_driver
from bridge.status import zenoh_peers
from bridge.vision_node import VisionPublisher
from bridge.zsession import ZenohOptions, build_config, describe_endpoints, open_session, settings_from_options
from control.infra.provenance import Invocation
from control.infra.statusline import StatusLine
from dms.config import load_config
from dms.live_status import LiveStatus
from dms.pipeline import DmsPipeline, PipelineItem
from dms.session import SessionOptions, StopFlag, parse_source, run_session
from dms.state.temporal import DriverEvent

log = logging.getLogger("hmvfas.vision")

BEAT_BYTE = b"."  # heartbeat: one estimate published
DONE_BYTE = b"E"  # heartbeat: no more estimates on purpose (end of the source, or stopping)


class PublishHook:
    """The vision process's :class:`dms.session.SessionHook`: publish, record, report, watch the parent."""

    def __init__(
        self,
        publisher: VisionPublisher,
        recorder: VisionRecorder,
        parent_pid: int | None,
        pipeline: DmsPipeline | None = None,
        heartbeat_fd: int | None = None,
    ) -> None:
        self.publisher = publisher
        self.recorder = recorder
        self.parent_pid = parent_pid
        self.pipeline = pipeline  # for the driver-state events closed at the end of the stream
        self.heartbeat_fd = heartbeat_fd

    def on_item(self, item: PipelineItem) -> None:
        self.publisher.publish(item.record.to_driver_state(item.status))  # R, flags and the driver states
        self._beat()
        self.recorder.log(item.record, item.frame.image, item.face)
        if item.events or item.state_events:
            self.recorder.log_events([*item.events, *item.state_events])
        check_parent(self.parent_pid)

    def _beat(self) -> None:
        """One byte per published estimate to the supervising ``hmvfas run`` (never blocks: a full pipe
        already says "alive")."""
        if self.heartbeat_fd is None:
            return
        try:
            os.write(self.heartbeat_fd, BEAT_BYTE)
        except BlockingIOError:
            pass
        except OSError:  # the parent closed its end: it is gone (check_parent ends this process)
            self.heartbeat_fd = None

    def on_finish(self, events: list[DriverEvent]) -> None:
        closed = self.pipeline.finished_state_events if self.pipeline is not None else []
        self.recorder.log_events([*events, *closed])
        self.done()

    def done(self) -> None:
        """Tell the supervising ``hmvfas run`` that this process has stopped publishing on purpose (its source
        ended, or it stops): no hang from now on; its exit status says whether it failed."""
        if self.heartbeat_fd is None:
            return
        try:
            os.write(self.heartbeat_fd, DONE_BYTE)
        except OSError:  # a full pipe or a parent gone: the exit itself is seen anyway
            pass


class MatchReport:
    """Warns (one line) when no controller matches the publisher: ``grace_s`` after the start if none ever did,
    and each time the last one disappears; says so (info) when one appears."""

    def __init__(self, key: str, where: str, grace_s: float = 1.5) -> None:
        self.key = key
        self.where = where
        self.ever = False
        self.matched = False
        self._lock = threading.Lock()
        self._timer = threading.Timer(grace_s, self._check_start)
        self._timer.daemon = True

    def start(self, matched_now: bool) -> None:
        if matched_now:
            self.on_matching(True)
        self._timer.start()

    def on_matching(self, matched: bool) -> None:
        with self._lock:  # the listener and start() may both report the first match: one line per change
            if matched == self.matched:
                return
            self.matched = matched
            first = matched and not self.ever
            self.ever = self.ever or matched
        if matched:
            log.info("a controller subscribes to %s%s", self.key, "" if first else " again")
        else:
            log.warning(
                "no controller subscribes to %s any more: estimates go nowhere (controller stopped or link lost)",
                self.key,
            )

    def _check_start(self) -> None:
        with self._lock:
            ever = self.ever
        if not ever:
            log.warning(
                "no controller subscribes to %s (%s): estimates go nowhere until one does", self.key, self.where
            )

    def close(self) -> None:
        self._timer.cancel()


def wait_for_go(fd: int, stop: StopFlag) -> bool:
    """A standby process (``--standby-fd``, set by ``hmvfas run``): its models are loaded and its session is
    open; block until the supervisor writes one byte (take over now: True) or closes the pipe, or a stop signal
    arrives (False)."""
    os.set_blocking(fd, True)
    log.info("standby: ready to take over")
    while not stop:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            continue
        try:
            data = os.read(fd, 1)
        except OSError:
            return False
        if data:
            log.info("standby: taking over")
        return bool(data)
    return False


@dataclass(frozen=True)
class VisionOptions:
    """What ``hmvfas vision`` needs (built from its command line by bridge.cli.options); the field names are
    the command's option names. ``config`` and ``sets``: the dms configuration file and its ``--set``
    overrides, as for ``hmvfas dms``."""

    source: str | None
    camera: int | None = None  # deprecated --camera N
    live: bool = False
    loop: bool = False
    config: Path | None = None
    sets: tuple[str, ...] = ()
    device: str | None = None
    out: Path | None = None
    max_frames: int | None = None
    nice: int = 0
    heartbeat_fd: int | None = None  # set by hmvfas run: one byte per published estimate
    standby_fd: int | None = None  # set by hmvfas run: a standby waits for one byte on it before it starts
    driver_snapshot: Path | None = None  # set by hmvfas run: the driver's calibration kept across restarts
    vehicle: str | None = None
    bridge_config: Path | None = None
    exit_with_parent: int | None = None  # set by hmvfas run: the parent's pid
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    recording: RecordingConfig = field(default_factory=RecordingConfig)


def _stop_on_signals() -> StopFlag:
    """A StopFlag that SIGINT and SIGTERM set (the session stops after the frame in progress)."""
    stop = StopFlag()

    def _stop(signum: int, frame: object) -> None:
        stop.reason = signal.Signals(signum).name

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    return stop


def _heartbeat_and_nice(args: VisionOptions) -> int | None:
    """The heartbeat pipe made non-blocking (None without one) and the CPU priority lowered by ``nice``."""
    heartbeat = args.heartbeat_fd
    if heartbeat is not None:
        os.set_blocking(heartbeat, False)
    if args.nice:
        os.nice(max(0, int(args.nice)))
    return heartbeat


def main_vision(args: VisionOptions) -> int:
    """``hmvfas vision``: the dms session on the source, every estimate published; the exit status."""

    configure_logging(role="vision")  # the level set by hmvfas -v/-q (or the parent's, for a child)
    cfg = load_bridge_config(args.bridge_config)
    vehicle = args.vehicle or cfg.bridge.vehicle
    source = parse_source(args.source, args.camera)
    zsettings = settings_from_options(args.zenoh, cfg.zenoh.lease_ms, role="vision")
    dms_cfg = load_config(args.config, list(args.sets))
    stop = _stop_on_signals()
    heartbeat = _heartbeat_and_nice(args)
    t_load = time.monotonic()
    pipe = DmsPipeline(dms_cfg, device=args.device)  # model loading happens before the liveliness token appears
    log.info("pipeline ready in %.1f s (device %s)", time.monotonic() - t_load, pipe.device)
    where = describe_endpoints(build_config(zsettings))
    with ExitStack() as stack:
        session = open_session(zsettings)
        stack.callback(session.close)
        standby = args.standby_fd
        if standby is not None and not wait_for_go(standby, stop):
            return 0  # a standby that was never needed: nothing published, nothing written
        snapshot_path = args.driver_snapshot
        if snapshot_path is not None:
            restore_driver(pipe, snapshot_path)
        report = MatchReport(keys.driver_state(vehicle), where)
        stack.callback(report.close)
        pub = stack.enter_context(
            VisionPublisher(session, vehicle, schema=cfg.bridge.driver_state_schema, on_matching=report.on_matching)
        )
        log.info("publishing on %s as source_id %s; session %s", keys.driver_state(vehicle), pub.source_id, where)
        report.start(pub.matched)
        recorder = stack.enter_context(VisionRecorder(args.recording))
        # the status line only for a process of its own on a terminal (hmvfas run's two children share one)
        line = StatusLine("hmvfas vision: ", enabled=False if args.exit_with_parent is not None else None)
        line.attach_logging()
        stack.callback(line.close)

        def extra() -> str:
            return f"controller {'yes' if pub.matched else 'NO'} | peers {zenoh_peers(session)}"

        options = SessionOptions(
            out_dir=args.out,
            live=args.live,
            loop=args.loop,
            progress=False,
            max_frames=args.max_frames,
            info={"vehicle": vehicle},
            invocation=Invocation("vision", None if args.config is None else str(args.config), args.sets),
        )
        result = run_session(
            source,
            dms_cfg,
            options,
            stop=stop,
            pipeline=pipe,
            hooks=[
                PublishHook(pub, recorder, args.exit_with_parent, pipe, heartbeat),
                LiveStatus(line, extra),
                *([SnapshotKeeper(pipe, snapshot_path)] if snapshot_path is not None else []),
            ],
        )
    stopped = f" (stopped: {result.stopped_by})" if result.stopped_by else ""
    log.info(
        "published %d estimates of %d decoded frames (%d dropped)%s",
        pub.published,
        result.frames_decoded,
        result.dropped_frames,
        stopped,
    )
    if stop.reason is not None:
        return 143 if stop.reason == "SIGTERM" else 130
    if pub.published and not pub.published_matched:
        log.error(
            "none of the %d estimates had a subscriber (no controller matched %s; %s)",
            pub.published,
            keys.driver_state(vehicle),
            where,
        )
        return 1
    return 0
