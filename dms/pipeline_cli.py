"""``hmvfas dms``: run the driver-monitoring pipeline over a video, an image folder, a camera or a folder of
videos, writing frames.csv, events.json and summary.json (see :mod:`dms.outputs`)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

DESCRIPTION = """\
Driver monitoring over SOURCE: a video file (anything OpenCV's FFmpeg reads), a folder of images, a camera
(--camera N), or a folder of videos (batch: one result folder per video, --jobs N worker processes).
Writes OUT/frames.csv (one row per processed frame), OUT/events.json (blinks, long closures, yawns,
look-aways) and OUT/summary.json (counts, rates, PERCLOS, dropped frames, fps, latency percentiles).
--live replays a file at its timestamps in wall-clock time and drops frames the pipeline cannot keep up
with (latest-frame semantics). Ctrl-C or SIGTERM stops after the frame in progress; the outputs then hold
every finished frame and summary.json says "complete": false. Exit status: 0 done, 2 bad input,
130 (SIGINT) / 143 (SIGTERM) interrupted."""


def register(sub: Any) -> None:
    p = sub.add_parser(
        "dms",
        help="run driver monitoring over a video, image folder, camera or folder of videos",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "source", nargs="?", metavar="SOURCE", help="video file, image folder, or folder of videos"
    )
    p.add_argument(
        "--live", action="store_true", help="replay a file at its real frame times, dropping late frames"
    )
    p.add_argument(
        "--loop", action="store_true", help="restart the file at its end (with --live: an endless feed)"
    )
    p.add_argument("--camera", type=int, metavar="N", help="read camera device N instead of SOURCE")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default: out/dms/<source name>)")
    p.add_argument("--config", type=Path, metavar="PATH.toml", help="TOML overriding the defaults (--print-config)")
    p.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="TABLE.KEY=VALUE", help="override one setting"
    )
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="torch device (default: config, auto)")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes for a folder of videos")
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N processed frames")
    p.add_argument(
        "--print-config", action="store_true", help="print the effective configuration (TOML) and exit"
    )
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


def _default_out(args: argparse.Namespace) -> Path:
    if args.camera is not None:
        name = f"camera{args.camera}"
    else:
        p = Path(args.source)
        name = (p.stem if p.is_file() else p.name) or "source"
    return Path("out") / "dms" / name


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
    from dms.config import load_config
    from dms.errors import DmsError

    if args.print_config:
        from dms.config import config_to_toml

        print(config_to_toml(load_config(args.config, args.sets)), end="")
        return 0
    if args.source is None and args.camera is None:
        raise DmsError("give a SOURCE (video file, image folder or folder of videos) or --camera N")
    if args.source is not None and args.camera is not None:
        raise DmsError("give either SOURCE or --camera N, not both")
    if args.jobs < 1:
        raise DmsError(f"--jobs must be >= 1, got {args.jobs}")
    if args.max_frames is not None and args.max_frames < 1:
        raise DmsError(f"--max-frames must be >= 1, got {args.max_frames}")
    cfg = load_config(args.config, args.sets)
    out = args.out if args.out is not None else _default_out(args)
    if args.source is not None:
        src = Path(args.source)
        if not src.exists():
            raise DmsError(f"no such file or directory: {src}")
        from dms.sources import list_images, list_videos

        if src.is_dir() and not list_images(src) and list_videos(src):
            return _handle_batch(args, cfg, src, out)
        if args.jobs > 1:
            raise DmsError("--jobs needs a folder of videos as SOURCE")

    from dms.pipeline import StopFlag, run_to_folder

    stop = StopFlag()
    with _stop_on_signals(stop):
        summary = run_to_folder(
            args.source,
            out,
            cfg,
            live=args.live,
            loop=args.loop,
            camera=args.camera,
            device=args.device,
            stop=stop,
            max_frames=args.max_frames,
        )
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary, out)
    if stop:
        print(f"hmvfas dms: interrupted by {stop.reason}; partial results in {out}", file=sys.stderr)
        return 143 if stop.reason == "SIGTERM" else 130
    if summary.get("source_truncated"):
        raise DmsError(
            f"{args.source} is truncated: {summary['frames_processed']} decodable frames processed "
            f"(results in {out}), the rest is missing"
        )
    return 0


def _handle_batch(args: argparse.Namespace, cfg: Any, folder: Path, out: Path) -> int:
    from dms.batch import format_table, run_batch

    if args.live or args.loop or args.camera is not None:
        from dms.errors import DmsError

        raise DmsError("--live/--loop/--camera do not apply to a folder of videos")

    def report(row: dict[str, Any]) -> None:
        if not args.json:
            tail = f" ({row['reason']})" if row["reason"] else ""
            print(f"  {row['video']}: {row['status']}{tail}", file=sys.stderr, flush=True)

    def on_term(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt  # SIGTERM: stop like Ctrl-C (running videos finish, the table is written)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        result = run_batch(folder, out, cfg, jobs=args.jobs, device=args.device, on_result=report)
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result["rows"]))
        tp = result["throughput_fps"] or 0.0
        print(
            f"{result['ok']}/{result['videos']} videos ok, {result['frames_processed']} frames in "
            f"{result['wall_s']:.1f} s ({tp:.1f} frames/s, --jobs {args.jobs}); "
            f"table in {out / 'batch_summary.csv'}"
        )
    return 0 if result["failed"] == 0 else 1
