"""Process entry point of ``hmvfas vision``: the dms run session on a source, every estimate published.

The loop is :func:`dms.session.run_session` (the same as ``hmvfas dms``: end-of-stream events, decoded and
dropped counts, the optional output folder); this process adds a hook that publishes each estimate over
Zenoh, hands the frame to the Rerun recorder and stops when the parent ``hmvfas run`` is gone.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import time
from contextlib import ExitStack

from bridge.logs import configure_logging
from bridge.process import check_parent
from bridge.recording.vision import VisionRecorder
from bridge.settings import load_bridge_config
from bridge.vision_node import VisionPublisher
from bridge.zsession import open_session, settings_from_args
from dms.pipeline import DmsPipeline, PipelineItem
from dms.session import StopFlag, parse_source
from dms.temporal import DriverEvent

log = logging.getLogger("hmvfas.vision")


class PublishHook:
    """The vision process's :class:`dms.session.SessionHook`: publish, record, watch the parent."""

    def __init__(
        self,
        publisher: VisionPublisher,
        recorder: VisionRecorder,
        parent_pid: int | None,
        pipeline: DmsPipeline | None = None,
    ) -> None:
        self.publisher = publisher
        self.recorder = recorder
        self.parent_pid = parent_pid
        self.pipeline = pipeline  # for the driver-state events closed at the end of the stream

    def on_item(self, item: PipelineItem) -> None:
        self.publisher.publish(item.record.to_driver_state(item.status))  # R, flags and the driver states
        self.recorder.log(item.record, item.frame.image, item.face)
        if item.events or item.state_events:
            self.recorder.log_events([*item.events, *item.state_events])
        check_parent(self.parent_pid)

    def on_finish(self, events: list[DriverEvent]) -> None:
        closed = self.pipeline.finished_state_events if self.pipeline is not None else []
        self.recorder.log_events([*events, *closed])


def main_vision(args: argparse.Namespace) -> int:
    from bridge.recording import config_from_args
    from dms.config import load_config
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
    if args.nice:
        os.nice(max(0, int(args.nice)))
    t_load = time.monotonic()
    pipe = DmsPipeline(dms_cfg, device=args.device)  # model loading happens before the liveliness token appears
    log.info("pipeline ready in %.1f s (device %s)", time.monotonic() - t_load, pipe.device)
    with ExitStack() as stack:
        session = open_session(zsettings)
        stack.callback(session.close)
        pub = stack.enter_context(VisionPublisher(session, vehicle, schema=cfg.bridge.driver_state_schema))
        recorder = stack.enter_context(VisionRecorder(config_from_args(args)))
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
            hooks=[PublishHook(pub, recorder, args.exit_with_parent, pipe)],
            info={"vehicle": vehicle},
        )
    stopped = f" (stopped: {result.stopped_by})" if result.stopped_by else ""
    log.info(
        "published %d estimates of %d decoded frames (%d dropped)%s",
        pub.published,
        result.frames_decoded,
        result.dropped_frames,
        stopped,
    )
    return 0
