"""``hmvfas dms``: run the driver-monitoring pipeline over a video, an image folder, a camera or a folder of
videos, writing frames.csv, events.json and summary.json (see :mod:`dms.outputs`)."""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from control.infra.provenance import Invocation

DESCRIPTION = """\
Driver monitoring over SOURCE: a video file (anything OpenCV's FFmpeg reads), a folder of images, a camera
index (a bare integer: 0, 1, ...), or a folder of videos (batch, searched recursively: one result folder per
video under OUT with the same relative path, --jobs N worker processes or --cluster SPEC on Dask, --resume to
skip finished ones; each local worker tracks [pipeline] batch_videos videos side by side, their networks
batched across the videos, with the results of one after another).
Writes OUT/frames.csv (one row per processed frame), OUT/events.json (blinks, long closures, yawns,
look-aways) and OUT/summary.json (counts, rates, PERCLOS, dropped frames, fps, latency percentiles).
--live replays a file at its timestamps in wall-clock time and drops frames the pipeline cannot keep up
with (latest-frame semantics); on a terminal it shows a one-line status (frame, fps, R, driver state).
Ctrl-C or SIGTERM stops after the frame in progress; the outputs then hold every finished frame and
summary.json says "complete": false. Exit status: 0 done, 1 failed (a video of a batch failed, or a write
to OUT failed: disk full, permission), 2 bad input (one line), 130 (SIGINT) / 143 (SIGTERM) interrupted."""


DEVICE_METAVAR = "auto|cpu|cuda|cuda:N"  # every --device (dms, vision, run, eval) reads and shows the same


def device_arg(text: str) -> str:
    """``--device`` value: auto, cpu, cuda or cuda:N (checked against the machine when the networks load)."""
    value = text.strip().lower()
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", value):
        raise argparse.ArgumentTypeError(f"expected auto, cpu, cuda or cuda:N, got {text!r}")
    return value


def register(sub: Any) -> None:
    p = sub.add_parser(
        "dms",
        help="run driver monitoring over a video, image folder, camera or folder of videos",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_source_arguments(p, batch=True)
    p.add_argument("--out", type=Path, metavar="OUT", help="output folder (default: out/dms/<source name>)")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one setting (repeatable), e.g. --set pipeline.device=cpu",
    )
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes for a folder of videos")
    p.add_argument(
        "--cluster",
        metavar="SPEC",
        help="run a folder of videos on Dask: local:N, tcp://HOST:PORT or a scheduler .json file "
        "(needs hmvfas[cluster])",
    )
    p.add_argument(
        "--dashboard",
        action="store_true",
        help="with --cluster local:N: serve Dask's dashboard on 127.0.0.1:8787 (needs bokeh; off by default)",
    )
    p.add_argument(
        "--resume", action="store_true", help="folder of videos: skip videos whose summary.json says complete"
    )
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N processed frames")
    p.add_argument(
        "--format",
        dest="frames_format",
        choices=("csv", "parquet"),
        default="csv",
        help="per-frame table as frames.csv (default) or frames.parquet (typed, full-precision columns, zstd)",
    )
    p.add_argument(
        "--landmarks",
        action="store_true",
        help="also write landmarks.parquet: face box, every landmark (px) and the iris centres per frame",
    )
    p.add_argument("--print-config", action="store_true", help="print the effective configuration (TOML) and exit")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=handle)


@contextmanager
def _stop_on_signals(stop: Any) -> Iterator[None]:
    """First SIGINT/SIGTERM: finish the current frame, then stop. A second one interrupts at once."""

    def handler(signum: int, _frame: Any) -> None:
        if stop:
            raise KeyboardInterrupt
        stop.reason = signal.Signals(signum).name

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def add_device_argument(p: Any) -> None:
    """``--device auto|cpu|cuda|cuda:N``, the same wherever the networks run (dms, vision, run, eval)."""
    p.add_argument(
        "--device",
        type=device_arg,
        default=None,
        metavar=DEVICE_METAVAR,
        help="torch device (default: [pipeline] device, auto = the first GPU when torch sees one, else the CPU)",
    )


def add_source_arguments(p: argparse.ArgumentParser, batch: bool = False) -> None:
    """SOURCE and the options that go with it, the same for ``dms``, ``vision`` and ``run`` (SOURCE is checked
    by :func:`dms.session.parse_source`, which also takes the deprecated ``--camera N``); ``batch``: the command
    also takes a folder of videos (``dms`` only, and only its help says so)."""
    p.add_argument(
        "source",
        nargs="?",
        metavar="SOURCE",
        help="video file, image folder, "
        + ("folder of videos (a batch), " if batch else "")
        + "or camera index (a bare integer: 0, 1, ...)",
    )
    p.add_argument("--live", action="store_true", help="replay a file at its real frame times, dropping late frames")
    p.add_argument("--loop", action="store_true", help="restart the file at its end (with --live: an endless feed)")
    p.add_argument(
        "--config", type=Path, default=None, metavar="PATH.toml", help="TOML over the defaults (--print-config)"
    )
    add_device_argument(p)
    # deprecated spellings, hidden: `--camera N` (now SOURCE N) and `--dms-config` (now --config)
    p.add_argument("--camera", type=int, default=None, metavar="N", help=argparse.SUPPRESS)
    p.add_argument("--dms-config", dest="config", type=Path, help=argparse.SUPPRESS)


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    lat = summary.get("latency_ms") or {}
    counts = summary.get("event_counts") or {}
    state = "complete" if summary.get("complete") else f"INCOMPLETE ({summary.get('stopped_by')})"
    print(f"{summary.get('source')}: {summary.get('frames_processed')} frames, {state}; outputs in {out}")
    if summary.get("no_face_anywhere"):
        print("  no face found in any frame")
    face = summary.get("face_present_fraction")
    print(f"  face present {100 * face:.1f} % of frames" if face is not None else "  no frames processed")
    print("  events: " + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"))
    perclos = summary.get("mean_perclos")
    r = summary.get("mean_reaction_time_s")
    print(f"  mean PERCLOS {perclos:.3f}" if perclos is not None else "  PERCLOS unknown (not calibrated)")
    print(f"  mean R {r:.3f} s" if r is not None else "  R unknown on every frame")
    fps = summary.get("processing_fps")
    if fps:
        print(
            f"  {fps:.1f} frames/s, dropped {summary.get('dropped_frames', 0)}, latency p50 "
            f"{lat.get('p50') or 0:.1f} ms p99 {lat.get('p99') or 0:.1f} ms"
        )
    for w in summary.get("source_warnings") or []:
        print(f"  warning: {w}")


def handle(args: argparse.Namespace) -> int:
    # lazy: the command's code loads when it runs (CLI start-up)
    from control.infra.outputs import output_dir_problem
    from dms.config import load_config
    from dms.errors import DmsError

    if args.print_config:
        # lazy: the command's code loads when it runs (CLI start-up)
        from dms.config import config_to_toml

        print(config_to_toml(load_config(args.config, args.sets)), end="")
        return 0
    # lazy: loads OpenCV (start-up time)
    from dms.session import SessionOptions, StopFlag, parse_source, run_session

    if args.jobs < 1:
        raise DmsError(f"--jobs must be >= 1, got {args.jobs}")
    if args.max_frames is not None and args.max_frames < 1:
        raise DmsError(f"--max-frames must be >= 1, got {args.max_frames}")
    source = parse_source(args.source, args.camera)
    cfg = load_config(args.config, args.sets)
    invocation = Invocation("dms", None if args.config is None else str(args.config), tuple(args.sets))
    out = args.out if args.out is not None else Path("out") / "dms" / source.stem
    problem = output_dir_problem(out)
    if problem is not None:  # refused before any frame is read
        raise DmsError(problem)
    if source.path is not None:
        # lazy: loads OpenCV (start-up time)
        from dms.batch.run import find_videos
        from dms.sources import list_images, list_videos

        if source.path.is_dir():
            images, videos = list_images(source.path), list_videos(source.path)
            if images and videos:
                raise DmsError(
                    f"{source.path} holds both images ({len(images)}) and videos ({len(videos)}): give an image "
                    "folder (one stream) or a folder of videos (a batch), not both"
                )
            if not images and find_videos(source.path, exclude=out):
                return _handle_batch(args, cfg, source.path, out, invocation)
    if args.jobs > 1 or args.cluster is not None or args.resume or args.dashboard:
        raise DmsError("--jobs, --cluster, --dashboard and --resume need a folder of videos as SOURCE")

    stop = StopFlag()
    hooks = []
    if args.live:  # a one-line status (fps, R, state) on a terminal; the progress bar is for files
        # lazy: the command's code loads when it runs (CLI start-up)
        from control.infra.statusline import StatusLine
        from dms.live_status import LiveStatus

        line = StatusLine("hmvfas dms: ")
        line.attach_logging()
        hooks.append(LiveStatus(line))
    with _stop_on_signals(stop):
        options = SessionOptions(
            out_dir=out,
            live=args.live,
            loop=args.loop,
            device=args.device,
            max_frames=args.max_frames,
            frames_format=args.frames_format,
            landmarks=args.landmarks,
            invocation=invocation,
        )
        result = run_session(source, cfg, options, stop=stop, hooks=hooks)
    summary = result.summary
    assert summary is not None
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary, out)
    if stop:
        print(f"hmvfas dms: interrupted by {stop.reason}; partial results in {out}", file=sys.stderr)
        return 143 if stop.reason == "SIGTERM" else 130
    if summary.get("source_truncated"):
        raise DmsError(
            f"{source.name} is truncated: {summary['frames_processed']} decodable frames processed "
            f"(results in {out}), the rest is missing"
        )
    return 0


def _handle_batch(args: argparse.Namespace, cfg: Any, folder: Path, out: Path, invocation: Invocation) -> int:
    # lazy: loads OpenCV (start-up time)
    from dms.batch.run import BatchInterrupted, format_table, run_batch

    # lazy: the command's code loads when it runs (CLI start-up)
    from dms.errors import DmsError

    if args.live or args.loop:
        raise DmsError("--live/--loop do not apply to a folder of videos")
    if args.dashboard:
        # lazy: the command's code loads when it runs (CLI start-up)
        from dms.batch.cluster import require_bokeh

        if not (args.cluster or "").startswith("local:"):
            raise DmsError("--dashboard applies to --cluster local:N (a running scheduler serves its own)")
        require_bokeh()  # before any output is written

    def report(row: dict[str, Any]) -> None:
        if not args.json:
            print(f"  {row['video']}: {row_outcome(row)}", file=sys.stderr, flush=True)

    terminated: list[bool] = []

    def on_term(_signum: int, _frame: Any) -> None:
        terminated.append(True)
        raise KeyboardInterrupt  # SIGTERM: stop like Ctrl-C (running videos finish, the table is written)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        result = run_batch(
            folder,
            out,
            cfg,
            jobs=args.jobs,
            device=args.device,
            on_result=report,
            cluster=args.cluster,
            resume=args.resume,
            frames_format=args.frames_format,
            landmarks=args.landmarks,
            dashboard=args.dashboard,
            invocation=invocation,
        )
    except BatchInterrupted as stopped:
        how = "terminated (SIGTERM)" if terminated else "interrupted"
        print(f"hmvfas dms: {how}; {interrupted_note(stopped.result, out)}", file=sys.stderr)
        return 143 if terminated else 130
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result["rows"]))
        where = "--cluster " + args.cluster if args.cluster else "--jobs " + str(args.jobs)
        print(
            f"{result['ok']}/{result['videos']} videos ok, {throughput_note(result)}, {where}; table in "
            f"{out / 'batch_summary.csv'}"
        )
    return 0 if result["failed"] == 0 else 1


def row_outcome(row: dict[str, Any]) -> str:
    """``ok``, ``failed (reason)``, ``ok after retry (1 worker death while it ran)``, ..."""
    # lazy: loads OpenCV (start-up time)
    from dms.batch.run import RETRY_NOTE

    reason = str(row["reason"])
    if reason.startswith(RETRY_NOTE):
        return f"{row['status']} {reason}"
    return f"{row['status']} ({reason})" if reason else str(row["status"])


def throughput_note(result: dict[str, Any]) -> str:
    """``N frames in T s (F frames/s)`` of this run; videos skipped by --resume are named, not counted."""
    tp = result["throughput_fps"] or 0.0
    note = f"{result['frames_this_run']} frames in {result['wall_s']:.1f} s ({tp:.1f} frames/s"
    if result["resumed"]:
        note += f"; {result['resumed']} video(s) already complete, not counted"
    return note + ")"


def interrupted_note(result: dict[str, Any], out: Path) -> str:
    """What an interrupted batch did and how to go on, in one line."""
    done = result["ok"] + result["failed"]
    earlier = f", {result['resumed']} of them from an earlier run" if result["resumed"] else ""
    return (
        f"{done} of {result['videos']} videos finished ({result['ok']} ok, {result['failed']} failed{earlier}), "
        f"{result['not_run']} not run; {out / 'batch_summary.csv'} lists them; run the same command with --resume "
        "to continue"
    )
