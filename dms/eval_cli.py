"""``hmvfas eval``: evaluations of the driver-monitoring stage (``hmvfas eval blinks PATH [--json]``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

BLINKS_DESCRIPTION = """\
Score blink detection against ZJU Eyeblink .tag annotations, at the event level.
PATH is a video or a folder searched recursively for videos with a same-named .tag file beside them.
Protocol: video frames rebuilt from container timestamps (V frames), tag frame N -> video frame
round((N - 1) V / T) for T annotated frames, a detected blink (or long closure) matches a labelled one
when they overlap with 3 frames of slack, each labelled blink at most once. Prints precision, recall and
F1 per clip and overall (pooled counts); --json prints
{"clips": [{"name", "precision", "recall", "f1", "true_blinks", "detected_blinks"}],
 "overall": {"precision", "recall", "f1"}}."""


def register(sub: Any) -> None:
    p = sub.add_parser("eval", help="evaluate the driver-monitoring stage on labelled data")
    esub = p.add_subparsers(dest="eval_command", metavar="WHAT")
    esub.required = True
    b = esub.add_parser(
        "blinks",
        help="blink detection precision/recall/F1 against ZJU .tag files",
        description=BLINKS_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument("path", metavar="PATH", help="a video, or a folder searched recursively")
    b.add_argument("--json", action="store_true", help="print the result as JSON")
    b.add_argument("--device", default="cpu", help="torch device for the face stage (default: cpu)")
    b.add_argument(
        "--config",
        metavar="TOML",
        help="dms configuration (the format of hmvfas dms --config): its [face] and [temporal] tables apply",
    )
    b.set_defaults(func=_blinks)


def _blinks(args: argparse.Namespace) -> int:
    from dms import eval_blinks
    from dms.config import load_config
    from dms.errors import DmsError

    cfg = load_config(args.config)
    clips = eval_blinks.find_clips(Path(args.path))
    if not clips:
        raise DmsError(f"no videos with a .tag file beside them under {args.path}")
    # A fresh face stage per clip: its tracking state must not carry over between videos.
    scores = [
        eval_blinks.score_clip(p, eval_blinks.face_stage_processor(args.device, cfg.face), cfg.temporal)
        for p in clips
    ]
    if args.json:
        print(json.dumps(eval_blinks.report_json(scores), indent=2))
    else:
        print(eval_blinks.report_text(scores))
    return 0
