"""``hmvfas eval``: event-level evaluations of the driver-monitoring stage against labels.

``hmvfas eval blinks PATH``: blinks (and long closures) against blinkmatters ``.tag`` files.
``hmvfas eval events PATH --kind KIND``: any event kind the pipeline emits against CSV interval labels.
``hmvfas eval head-pose LABELS.csv --source PATH | --predictions FRAMES.csv``: head yaw (and pitch) against
labelled images or frames.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

PROTOCOL = """\
Protocol: the video's frames are rebuilt from container timestamps (V frames; null frames repeat the previous
one) and run through the face stage, features and temporal stage as configured. Tag frame N maps to video frame
round((N - b) V / T), b the ID of the clip's first frame (1; 0 for files numbered from 0), T the ID range
last ID - b + 1 (--mapping ids, the default) or the number of annotated rows (--mapping rows). Only detections
whose onset lies inside the annotated span (first to last annotated frame; a CSV covers the whole video) are
scored. A detection matches a labelled event when they overlap with --slack-frames (3) of tolerance, one to
one (a maximum matching). Precision, recall and F1 per clip and overall (pooled counts); the text report
names the worst clips with their misses and extra detections. --json prints {"clips": [{"name", "precision",
"recall", "f1", "true_events", "detected_events", "matched", "span", "labelled", "detected", "matches",
"unmatched_labelled", "unmatched_detected", "excluded_detected", ...}], "overall", "settings"}: every event
with frames and seconds and the index of its match. Exit status 0, or 2 on bad input (one line)."""

BLINKS_DESCRIPTION = (
    """\
Score blink detection against blinkmatters .tag annotations (ZJU, Eyeblink8, Talking Face, Researcher's
Night), at the event level. PATH is a video or a folder searched recursively for videos with a same-named
.tag file beside them (or one video with --labels FILE, a .tag or a CSV start_s,end_s[,kind]). A detected
blink or long closure counts as a detected blink.
"""
    + PROTOCOL
)

EVENTS_DESCRIPTION = (
    """\
Score the events of the chosen kinds (--kind, e.g. yawn, or blink,long_closure) against labelled intervals
in a CSV file: one row start_s,end_s[,kind] per event (seconds from the start of the video, optional header
line, # comments). Rows without a kind count as the first --kind; rows of other kinds are ignored. PATH is a
video with --labels FILE, or a folder searched recursively for videos with a same-named .csv beside them.
"""
    + PROTOCOL
)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _common(p: argparse.ArgumentParser) -> None:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.eval.blinks import DEFAULT_MAPPING, MAPPINGS, SLACK_FRAMES
    from dms.pipeline_cli import add_device_argument

    p.add_argument("path", metavar="PATH", help="a video, or a folder searched recursively")
    p.add_argument("--labels", type=Path, metavar="FILE", help="label file of a single video (.tag or .csv)")
    p.add_argument(
        "--mapping",
        choices=MAPPINGS,
        default=DEFAULT_MAPPING,
        help=f"T of the tag -> video frame mapping: the ID range or the row count (default: {DEFAULT_MAPPING})",
    )
    p.add_argument(
        "--slack-frames",
        type=_non_negative_int,
        default=SLACK_FRAMES,
        metavar="N",
        help=f"frames of tolerance when matching events (default: {SLACK_FRAMES})",
    )
    p.add_argument("--json", action="store_true", help="print every clip's events and matches as JSON")
    p.add_argument("--plots", type=Path, metavar="DIR", help="write one PNG per clip into DIR")
    p.add_argument("--jobs", type=_positive_int, default=1, metavar="N", help="worker processes across clips")
    add_device_argument(p)
    p.add_argument(
        "--config",
        type=Path,
        metavar="PATH.toml",
        help="dms configuration (as for hmvfas dms): its [face], [temporal] and [pipeline] tables apply",
    )


HEAD_POSE_DESCRIPTION = """\
Score the head pose against labelled images or frames. LABELS.csv has a header with image (a file name) or
frame (a 0-based frame index), yaw_deg and optionally pitch_deg, in the conventions of frames.csv: yaw + = nose
towards image right (the subject turns to their left), pitch + = nose up; # lines are comments. The predictions
come from running the pipeline on --source (an image folder or a video; images are processed one by one,
face_mode per_frame) or from a frames.csv written earlier (--predictions), matched on image_name or frame_index.
Reports the yaw (and pitch) mean absolute error, bias, RMSE and Pearson r over the labels with a prediction
(coverage = their share), the mean prediction per label value, and the right / frontal / left confusion: right
when yaw < -threshold, left when yaw > threshold (the subject's sides), frontal between, for labels and
predictions alike, with per-class recall and balanced accuracy. --column yaw_from_neutral_deg scores the
angles relative to the driver's neutral pose instead. Exit status 0, or 2 on bad input (one line)."""


def _threshold(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 90.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 90] deg, got {text}")
    return v


def register(sub: Any) -> None:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.eval.blinks import EVENT_KINDS

    p = sub.add_parser("eval", help="evaluate the driver-monitoring stage on labelled data")
    esub = p.add_subparsers(dest="eval_command", metavar="WHAT")
    esub.required = True
    b = esub.add_parser(
        "blinks",
        help="blink detection precision/recall/F1 against .tag files",
        description=BLINKS_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(b)
    b.set_defaults(func=_blinks)
    e = esub.add_parser(
        "events",
        help="any event kind's precision/recall/F1 against CSV interval labels",
        description=EVENTS_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(e)
    e.add_argument(
        "--kind",
        required=True,
        metavar="KIND[,KIND]",
        help=f"event kinds to score, comma-separated: {', '.join(EVENT_KINDS)}",
    )
    e.set_defaults(func=_events)
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.eval.head_pose import DEFAULT_THRESHOLD_DEG
    from dms.pipeline_cli import add_device_argument

    h = esub.add_parser(
        "head-pose",
        help="head yaw/pitch MAE, correlation and left/frontal/right confusion against labelled images or frames",
        description=HEAD_POSE_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    h.add_argument("labels", type=Path, metavar="LABELS.csv", help="image|frame,yaw_deg[,pitch_deg] per row")
    src = h.add_mutually_exclusive_group(required=True)
    src.add_argument("--source", type=Path, metavar="PATH", help="image folder or video to run the pipeline on")
    src.add_argument("--predictions", type=Path, metavar="FRAMES.csv", help="a frames.csv to score instead")
    h.add_argument(
        "--threshold-deg",
        type=_threshold,
        default=DEFAULT_THRESHOLD_DEG,
        metavar="DEG",
        help=f"|yaw| above this is left or right, else frontal (default: {DEFAULT_THRESHOLD_DEG:g})",
    )
    h.add_argument(
        "--column",
        choices=("yaw_deg", "yaw_from_neutral_deg"),
        default="yaw_deg",
        help="predicted yaw column (pitch: the matching pitch column; default: yaw_deg)",
    )
    h.add_argument("--json", action="store_true", help="print the scores as JSON")
    add_device_argument(h)
    h.add_argument("--config", type=Path, metavar="PATH.toml", help="dms configuration (as for hmvfas dms)")
    h.set_defaults(func=_head_pose)


def _kinds(text: str) -> tuple[str, ...]:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.errors import DmsError
    from dms.eval.blinks import EVENT_KINDS

    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    unknown = [k for k in kinds if k not in EVENT_KINDS]
    if not kinds or unknown:
        bad = ",".join(unknown) if unknown else repr(text)
        raise DmsError(f"--kind: unknown event kind {bad} (known: {', '.join(EVENT_KINDS)})")
    return tuple(dict.fromkeys(kinds))


def _blinks(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.eval.blinks import BLINK_KINDS

    return _run(args, BLINK_KINDS, ".tag")


def _events(args: argparse.Namespace) -> int:
    return _run(args, _kinds(args.kind), ".csv")


def _clips(args: argparse.Namespace, suffix: str) -> list[tuple[Path, Path]]:
    """(video, label file) pairs."""
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.errors import DmsError
    from dms.eval.blinks import VIDEO_SUFFIXES, find_clips

    root = Path(args.path)
    if args.labels is not None:
        if not root.is_file():
            raise DmsError(f"--labels needs PATH to be one video, not {root}")
        if root.suffix.lower() not in VIDEO_SUFFIXES:
            raise DmsError(f"{root}: not a video ({', '.join(VIDEO_SUFFIXES)})")
        if not Path(args.labels).is_file():
            raise DmsError(f"no such label file: {args.labels}")
        return [(root, Path(args.labels))]
    clips = find_clips(root, suffix)
    if not clips:
        raise DmsError(f"no videos with a {suffix} file beside them under {root}")
    return [(v, v.with_suffix(suffix)) for v in clips]


def _plot_names(videos: list[Path]) -> list[str]:
    """One PNG name per clip: the video's stem, made unique with its folder where stems repeat."""
    stems = [v.stem for v in videos]
    out = []
    for v in videos:
        name = v.stem if stems.count(v.stem) == 1 else f"{v.parent.name}_{v.stem}_{v.suffix.lstrip('.')}"
        out.append(f"{name}.png")
    return out


def _run(args: argparse.Namespace, kinds: tuple[str, ...], suffix: str) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.config import load_config
    from dms.eval.blinks import LabelSpec, check_labels, score_trace
    from dms.eval.jobs import FaceStageFactory, run_traces
    from dms.eval.report import report_json, report_text

    cfg = load_config(args.config)
    pairs = _clips(args, suffix)
    videos = [v for v, _ in pairs]
    specs = [LabelSpec(str(lab)) for _, lab in pairs]
    # read every label file before the (long) video work, so a bad one fails at once
    for spec in specs:
        check_labels(spec, kinds)
    traces = run_traces(videos, FaceStageFactory(cfg, args.device), cfg.temporal, jobs=args.jobs)
    scores = [score_trace(t, s, kinds, args.mapping, args.slack_frames) for t, s in zip(traces, specs, strict=True)]
    written: list[Path] = []
    if args.plots is not None:
        # lazy: the command's code loads when it runs (CLI start-up)
        from dms.eval.plots import write_plot

        for name, trace, score in zip(_plot_names(videos), traces, scores, strict=True):
            written.append(write_plot(Path(args.plots), trace, score, name))
    if args.json:
        settings = {"kinds": list(kinds), "mapping": args.mapping, "slack_frames": args.slack_frames}
        print(json.dumps(report_json(scores, settings), indent=2))
    else:
        print(report_text(scores))
        if written:
            print(f"\nplots: {len(written)} PNG in {args.plots}")
    return 0


def _head_pose(args: argparse.Namespace) -> int:

    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.config import load_config
    from dms.errors import DmsError
    from dms.eval.head_pose import predictions_from_rows, read_labels, score_head_pose, score_json, score_text

    key_col, labels = read_labels(args.labels)
    rows: list[dict[str, Any]]
    if args.predictions is not None:
        try:
            with Path(args.predictions).open(newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise DmsError(f"cannot read predictions {args.predictions}: {exc}") from None
        if rows and args.column not in rows[0]:
            raise DmsError(f"{args.predictions}: no {args.column} column")
    else:
        # lazy: loads OpenCV (start-up time)
        from dms.pipeline import iter_records

        if not Path(args.source).exists():
            raise DmsError(f"no such source: {args.source}")
        cfg = load_config(args.config)
        if key_col == "image":  # independent images: no tracking from one image into the next
            cfg = dataclasses.replace(cfg, pipeline=dataclasses.replace(cfg.pipeline, face_mode="per_frame"))
        rows = [dataclasses.asdict(r) for r in iter_records(args.source, cfg, device=args.device)]
    score = score_head_pose(labels, predictions_from_rows(rows, key_col, args.column), args.threshold_deg, args.column)
    if args.json:
        print(json.dumps(score_json(score), indent=2))
    else:
        print(score_text(score))
    return 0
