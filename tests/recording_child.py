"""A child process for the recording tests: ``python -m tests.recording_child ROLE [--rerun* flags]``.

ROLE ``vision`` logs 20 synthetic frames, ``control`` 30 controller steps (both exit 0); ``loop`` logs frames
until SIGINT (a handler sets a flag, as in ``hmvfas vision``), then closes the recorder and prints its stats
as JSON (exit 130), like a Ctrl-C'd process.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from bridge.cli.arguments import add_rerun_arguments
from bridge.cli.options import recording_config as config_from_args
from bridge.recording import ControlRecorder, VisionRecorder
from tests.recording_support import sample_frames, synthetic_control, synthetic_face, synthetic_record


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["vision", "control", "loop"])
    add_rerun_arguments(ap)
    args = ap.parse_args()
    cfg = config_from_args(args)
    t0 = time.time()
    if args.role == "control":
        with ControlRecorder(cfg) as crec:
            for k in range(30):
                crec.log(synthetic_control(k, t0, failsafe_from=20))
        return 0
    frames = sample_frames(20)
    h, w = frames[0].shape[:2]
    rec = VisionRecorder(cfg)
    if args.role == "vision":
        for i, img in enumerate(frames):
            rec.log(synthetic_record(i, t0), img, synthetic_face(i, w, h))
        rec.close()
        return 0
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: stop.append(signum))  # as hmvfas vision does
    print("ready", flush=True)
    i = 0
    while not stop:
        rec.log(synthetic_record(i, t0), frames[i % 20], synthetic_face(i % 20, w, h))
        i += 1
        time.sleep(0.005)
    rec.close()
    s = rec.stats
    print(json.dumps({"submitted": s.submitted, "handled": s.handled, "items_dropped": s.items_dropped,
                      "images_dropped": s.images_dropped, "frames": i}), flush=True)
    return 130


if __name__ == "__main__":
    sys.exit(main())
