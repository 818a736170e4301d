"""A stand-in vision process: publishes synthetic driver states at a fixed rate over Zenoh.

For transport tests, the benchmark and controller studies without a camera::

    python -m tests.synthetic_vision --connect tcp/127.0.0.1:7447 --rate 30 --reaction-time 1.2 --count 300

Each message has seq 0, 1, 2, ..., face present, confidence 1 and the given R (``--reaction-time none`` sends
"unknown"), in ``driver_state`` schema ``--schema`` (2 by default: with ``--driver unresponsive`` it carries
:func:`unresponsive_status`, the states of a driver asleep and unresponsive, and with ``--recover-after N`` from
message N on :func:`attentive_status`; ``--driver none``: states null).
Pacing uses absolute deadlines with ``time.sleep`` (never a busy wait). Exits 0 after ``--count``
messages (0 = run until SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import replace

from bridge.cli.arguments import add_zenoh_arguments
from bridge.cli.options import zenoh_options
from bridge.zsession import open_session, settings_from_options
from dms.state.driver_states import DriverStatus
from dms.types import FrameFlags

UNRESPONSIVE_FLAGS = FrameFlags(
    eye_closed=True,
    blink_active=False,
    yawn_active=False,
    long_closure_active=True,
    looking_away=False,
    calibrated=True,
)


def unresponsive_status(t_s: float) -> DriverStatus:
    """A driver asleep at the wheel for 10 s + ``t_s``: eyes closed, no head movement, awareness spent."""
    return DriverStatus(
        timestamp_s=t_s,
        gaze_yaw_deg=None,
        gaze_pitch_deg=None,
        gaze_source="none",
        road_yaw_deg=0.0,
        road_pitch_deg=-5.0,
        road_zone_learnt=True,
        eyes_off_road=None,
        eyes_off_road_s=0.0,
        glance_away_window_s=0.0,
        distracted=False,
        distraction_reason=None,
        fatigue_level="sleep",
        drowsy_reason="perclos",
        no_face_s=0.0,
        unobserved=False,
        unresponsive_s=10.0 + t_s,
        unresponsive=True,
        awareness=0.0,
        warning_level="critical",
        warning_reason="unresponsive",
    )


ATTENTIVE_FLAGS = replace(UNRESPONSIVE_FLAGS, eye_closed=False, long_closure_active=False)


def attentive_status(t_s: float) -> DriverStatus:
    """An attentive driver: eyes on the road, no fatigue, full awareness, no warning."""
    return replace(
        unresponsive_status(t_s),
        gaze_yaw_deg=0.0,
        gaze_pitch_deg=-5.0,
        gaze_source="iris",
        eyes_off_road=False,
        fatigue_level="none",
        drowsy_reason=None,
        unresponsive_s=0.0,
        unresponsive=False,
        awareness=1.0,
        warning_level="none",
        warning_reason=None,
    )


def _reaction_time(text: str) -> float | None:
    return None if text.lower() in ("none", "unknown", "") else float(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tests.synthetic_vision", description=__doc__.split("\n")[0])
    p.add_argument("--vehicle", default="ego", help="vehicle id (default ego)")
    p.add_argument("--rate", type=float, default=30.0, help="messages per second (default 30)")
    p.add_argument("--count", type=int, default=0, help="messages to send, 0 = until stopped (default 0)")
    p.add_argument(
        "--reaction-time",
        type=_reaction_time,
        default=1.2,
        metavar="R|none",
        help="reaction time to publish, s, or 'none' for unknown (default 1.2)",
    )
    p.add_argument("--schema", type=int, choices=(1, 2), default=2, help="driver_state schema (default 2)")
    p.add_argument(
        "--driver",
        choices=("none", "unresponsive"),
        default="none",
        help="driver states to send in schema 2: none (states null, default) or unresponsive",
    )
    p.add_argument(
        "--recover-after",
        type=int,
        default=None,
        metavar="N",
        help="with --driver unresponsive: from message N on the driver is attentive again (a driver who recovers)",
    )
    p.add_argument(
        "--wait-subscriber",
        type=float,
        default=10.0,
        help="wait up to this long for a subscriber before publishing, s (default 10)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=0.2,
        help="extra wait after the subscriber appears, s (first puts on a new link can be lost)",
    )
    p.add_argument("--linger", type=float, default=0.3, help="stay connected this long after the last put, s")
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from bridge.vision_node import VisionPublisher
    from dms.types import DriverState

    args = build_parser().parse_args(argv)
    stop = {"flag": False}

    def _stop(signum: int, frame: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    session = open_session(settings_from_options(zenoh_options(args)))
    try:
        with VisionPublisher(session, args.vehicle, schema=args.schema) as pub:
            matched = pub.wait_for_subscriber(args.wait_subscriber)
            time.sleep(args.settle)
            print(f"synthetic_vision ready matched={matched}", flush=True)
            period = 1.0 / args.rate
            t0 = time.monotonic()
            k = 0
            while not stop["flag"] and (args.count <= 0 or k < args.count):
                delay = t0 + k * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                r = args.reaction_time
                states = args.driver == "unresponsive"
                unresponsive = states and (args.recover_after is None or k < args.recover_after)
                status = None
                if states:
                    status = unresponsive_status(k * period) if unresponsive else attentive_status(k * period)
                pub.publish(
                    DriverState(
                        sequence=k,
                        source_timestamp_s=k * period,
                        wall_time_s=time.time(),
                        face_present=r is not None,
                        reaction_time_s=r,
                        confidence=1.0 if r is not None else 0.0,
                        unknown_reason=None if r is not None else "synthetic unknown",
                        features={"perclos": 0.1},
                        flags=None if not states else (UNRESPONSIVE_FLAGS if unresponsive else ATTENTIVE_FLAGS),
                        status=status,
                    )
                )
                k += 1
            time.sleep(args.linger)
            print(f"synthetic_vision sent={k}", flush=True)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
