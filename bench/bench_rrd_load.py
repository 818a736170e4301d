"""A recording's chunks, size and load time before and after compaction (``rerun rrd optimize``, what
:mod:`bridge.recording.sinks` does when it closes a file).

Without an argument it records 11 s of synthetic driver monitoring (25 frames/s, images included) and control
(100 steps/s) in real time, the way the live processes do (the SDK cuts a chunk per entity every 200 ms, so the
pacing matters), keeping the file as the SDK wrote it; ``python -m bench.bench_rrd_load REC.rrd`` measures a
given file instead (e.g. the uncompacted part of an ``hmvfas run``). It prints, for the file as written and
compacted: chunks (``rerun rrd stats``), bytes, and the seconds the web viewer in headless Chromium takes from
"Downloading .rrd file" to "Data source URL has finished" (its own console lines: the file downloaded, decoded
and taken into its store), interleaved, ``--repeat`` times each.
Without /usr/bin/chromium the viewer column is left out.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from bridge.recording import ControlRecorder, RecordingConfig, VisionRecorder
from bridge.recording.screenshot import CHROMIUM, CHROMIUM_ARGS, FILE_READ_MESSAGE, serve_file_in_viewer
from bridge.recording.sinks import optimize_rrd, rerun_binary


def record_synthetic(path: Path, seconds: float = 11.0) -> Path:
    """``seconds`` of vision (25 fps) and control (100 Hz) logged in real time into ``path``, uncompacted."""
    from tests.recording_support import sample_frames, synthetic_control, synthetic_face, synthetic_record

    frames = sample_frames(75)
    h, w = frames[0].shape[:2]
    cfg = RecordingConfig(rrd_path=path, queue_policy="block", compact=False).with_recording_id()
    vision, control = VisionRecorder(cfg), ControlRecorder(replace(cfg, send_blueprint=False))
    t0, start = 1.75e9, time.perf_counter()
    for k in range(int(seconds * 100)):
        delay = start + k / 100.0 - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        if k % 4 == 0:
            i = k // 4
            vision.log(synthetic_record(i, t0), frames[i % len(frames)], synthetic_face(i % len(frames), w, h))
        control.log_step(synthetic_control(k, t0))
    vision.close()
    control.close()
    return path


def num_chunks(path: Path) -> int:
    out = subprocess.run([rerun_binary(), "rrd", "stats", str(path)], capture_output=True, text=True,
                         env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"}, timeout=300)
    m = re.search(r"num_chunks = ([^\n]+)", out.stdout)  # digits grouped with a (narrow) space: "2 310"
    if m is None:
        raise RuntimeError(f"rerun rrd stats {path}: {out.stderr.strip()[-300:]}")
    return int(re.sub(r"\D", "", m.group(1)))


def viewer_load_s(path: Path, timeout_s: float = 600.0) -> float:
    """Seconds from the web viewer's "Downloading .rrd file" to its "Data source URL has finished" line."""
    from playwright.sync_api import sync_playwright

    marks: dict[str, float] = {}

    def on_console(text: str) -> None:
        if "Downloading .rrd file" in text:
            marks.setdefault("start", time.perf_counter())
        elif FILE_READ_MESSAGE.search(text):
            marks.setdefault("end", time.perf_counter())

    with serve_file_in_viewer(path) as url, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": 800, "height": 500})
            page.on("console", lambda msg: on_console(msg.text))
            page.goto(url, wait_until="load", timeout=120_000)
            deadline = time.perf_counter() + timeout_s
            while "end" not in marks and time.perf_counter() < deadline:
                page.wait_for_timeout(200)
        finally:
            browser.close()
    if "end" not in marks or "start" not in marks:
        raise RuntimeError(f"the viewer did not report {path.name} read within {timeout_s:.0f} s")
    return marks["end"] - marks["start"]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bench_rrd_load", description=__doc__.split("\n\n")[0])
    ap.add_argument("rrd", nargs="?", type=Path, help="an uncompacted recording (default: record 11 s)")
    ap.add_argument("--repeat", type=int, default=1, metavar="N", help="viewer loads per file (default 1)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        raw = args.rrd or record_synthetic(Path(tmp) / "synthetic11.rrd")
        t = time.perf_counter()
        compacted = optimize_rrd([raw], Path(tmp) / "compacted.rrd")
        optimize_s = time.perf_counter() - t
        files = {"as written": raw, "compacted": compacted}
        loads: dict[str, list[float]] = {k: [] for k in files}
        if Path(CHROMIUM).exists():
            for _ in range(args.repeat):  # interleaved: machine load drifts alike for both
                for name, path in files.items():
                    loads[name].append(viewer_load_s(path))
        print(f"{raw}: compacted in {optimize_s:.2f} s (rerun rrd optimize)")
        print(f"{'file':<11} {'chunks':>7} {'bytes':>10} {'viewer load s (median of ' + str(args.repeat) + ')':>30}")
        for name, path in files.items():
            load = f"{statistics.median(loads[name]):.2f} {loads[name]}" if loads[name] else "(no chromium)"
            print(f"{name:<11} {num_chunks(path):7d} {path.stat().st_size:10d} {load:>30}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
