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

import argparse
import logging
import os
import signal
import threading
import time
from contextlib import ExitStack

from bridge import keys
from bridge.logs import configure_logging
from bridge.process import check_parent
from bridge.recording.vision import VisionRecorder
from bridge.settings import load_bridge_config
from bridge.vision_node import VisionPublisher
from bridge.zsession import open_session, settings_from_args
from dms.pipeline import DmsPipeline, PipelineItem
from dms.session import StopFlag, parse_source
from dms.state.temporal import DriverEvent

log = logging.getLogger("hmvfas.vision")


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
            os.write(self.heartbeat_fd, b".")
        except BlockingIOError:
            pass
        except OSError:  # the parent closed its end: it is gone (check_parent ends this process)
            self.heartbeat_fd = None

    def on_finish(self, events: list[DriverEvent]) -> None:
        closed = self.pipeline.finished_state_events if self.pipeline is not None else []
        self.recorder.log_events([*events, *closed])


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


def main_vision(args: argparse.Namespace) -> int:
    from bridge.recording import config_from_args
    from bridge.status import zenoh_peers
    from bridge.zsession import build_config, describe_endpoints
    from control.infra.provenance import Invocation
    from control.infra.statusline import StatusLine
    from dms.config import load_config
    from dms.live_status import LiveStatus
    from dms.session import run_session

    configure_logging(role="vision")  # the level set by hmvfas -v/-q (or the parent's, for a child)
    cfg = load_bridge_config(args.bridge_config)
    vehicle = args.vehicle or cfg.bridge.vehicle
    source = parse_source(args.source, args.camera)
    zsettings = settings_from_args(args, cfg.zenoh.lease_ms, role="vision")
    dms_cfg = load_config(args.config)
    stop = StopFlag()

    def _stop(signum: int, frame: object) -> None:
        stop.reason = signal.Signals(signum).name

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    heartbeat = getattr(args, "heartbeat_fd", None)
    if heartbeat is not None:
        os.set_blocking(heartbeat, False)
    if args.nice:
        os.nice(max(0, int(args.nice)))
    t_load = time.monotonic()
    pipe = DmsPipeline(dms_cfg, device=args.device)  # model loading happens before the liveliness token appears
    log.info("pipeline ready in %.1f s (device %s)", time.monotonic() - t_load, pipe.device)
    where = describe_endpoints(build_config(zsettings))
    with ExitStack() as stack:
        session = open_session(zsettings)
        stack.callback(session.close)
        report = MatchReport(keys.driver_state(vehicle), where)
        stack.callback(report.close)
        pub = stack.enter_context(
            VisionPublisher(
                session, vehicle, schema=cfg.bridge.driver_state_schema, on_matching=report.on_matching
            )
        )
        log.info("publishing on %s; session %s", keys.driver_state(vehicle), where)
        report.start(pub.matched)
        recorder = stack.enter_context(VisionRecorder(config_from_args(args)))
        # the status line only for a process of its own on a terminal (hmvfas run's two children share one)
        line = StatusLine("hmvfas vision: ", enabled=False if args.exit_with_parent is not None else None)
        line.attach_logging()
        stack.callback(line.close)

        def extra() -> str:
            return f"controller {'yes' if pub.matched else 'NO'} | peers {zenoh_peers(session)}"

        result = run_session(
            source,
            dms_cfg,
            out_dir=args.out,
            live=args.live,
            loop=args.loop,
            progress=False,
            stop=stop,
            pipeline=pipe,
            max_frames=args.max_frames,
            hooks=[PublishHook(pub, recorder, args.exit_with_parent, pipe, heartbeat), LiveStatus(line, extra)],
            info={"vehicle": vehicle},
            invocation=Invocation("vision", None if args.config is None else str(args.config)),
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
