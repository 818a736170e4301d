"""Process entry point of ``hmvfas vision``: the dms pipeline on a source, every estimate published."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError
from bridge.run_main import check_parent
from bridge.settings import load_bridge_config
from bridge.zsession import open_session, settings_from_args

log = logging.getLogger("hmvfas.vision")


def _source_spec(source: str) -> tuple[str | None, int | None]:
    """(path, None) for a file or folder, (None, index) for a camera index."""
    if source.isdigit():
        return None, int(source)
    if not Path(source).exists():
        raise BridgeError(f"video source not found: {source}")
    return source, None


def main_vision(args: argparse.Namespace) -> int:
    from bridge.recording import VisionRecorder, config_from_args
    from bridge.vision_node import VisionPublisher
    from dms.config import load_config
    from dms.pipeline import DmsPipeline, open_pipeline_source

    logging.basicConfig(level=logging.INFO, format="hmvfas vision: %(message)s", stream=sys.stderr)
    cfg = load_bridge_config(args.bridge_config)
    vehicle = args.vehicle or cfg.bridge.vehicle
    spec, camera = _source_spec(args.source)
    zsettings = settings_from_args(args, cfg.zenoh.lease_ms, role="vision")
    dms_cfg = load_config(args.dms_config)
    stop: dict[str, str | None] = {"reason": None}

    def _stop(signum: int, frame: object) -> None:
        stop["reason"] = signal.Signals(signum).name

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.nice:
        os.nice(max(0, int(args.nice)))
    t_load = time.monotonic()
    pipe = DmsPipeline(dms_cfg)  # model loading happens before the liveliness token appears
    log.info("pipeline ready in %.1f s (device %s)", time.monotonic() - t_load, pipe.device)
    published = 0
    with ExitStack() as stack:
        session = open_session(zsettings)
        stack.callback(session.close)
        pub = stack.enter_context(VisionPublisher(session, vehicle))
        recorder = stack.enter_context(VisionRecorder(config_from_args(args)))
        writer: Any = None
        if args.out is not None:
            from dms.outputs import RunWriter

            writer = RunWriter(
                Path(args.out),
                info={"source": args.source, "live": args.live, "loop": args.loop, "vehicle": vehicle},
            )
        src = stack.enter_context(
            open_pipeline_source(spec, dms_cfg, live=args.live, loop=args.loop, camera=camera)
        )
        src.interrupt = lambda: stop["reason"] is not None  # ends a wait on a stalled camera at Ctrl-C
        complete = False
        try:
            for item in pipe.run(src):
                pub.publish(item.record.to_driver_state())
                published += 1
                recorder.log(item.record, item.frame.image, item.face)
                if item.events:
                    recorder.log_events(item.events)
                if writer is not None:
                    writer.write(item.record)
                    if item.events:
                        writer.add_events(item.events)
                check_parent(args.exit_with_parent)
                if stop["reason"] is not None:
                    break
                if args.max_frames is not None and published >= args.max_frames:
                    stop["reason"] = "max_frames"
                    break
            else:
                complete = True
        finally:
            if writer is not None:
                if stop["reason"]:
                    writer.mark_stopped(stop["reason"])
                writer.close(complete=complete)
    log.info("published %d estimates%s", published, f" (stopped: {stop['reason']})" if stop["reason"] else "")
    return 0
