"""Memory benchmark: RSS growth of the live controller over a long run (issue 12 item 4; goal < 5 MB in 10 min).

``hmvfas control`` runs the eq62 scenario at its 10 ms step (100 Hz) for ``--minutes`` of control time while a
synthetic vision process publishes at 30 Hz of control time over Zenoh on loopback (the real processes, as
``hmvfas run`` starts them). The controller's resident set size (``VmRSS`` in /proc) is sampled every few
seconds; growth is reported from the end of the warm-up (the first ``--warmup`` s of control time: imports,
Zenoh's buffers, the first allocations) to the end, and as MB per hour. Deadline misses and step-start
lateness come from the controller's summary.json.

``--time-scale S`` runs S times faster than real time (the controller's own ``--time-scale``, and vision
publishes at 30 S Hz, so each control second still sees 30 estimates): memory per step is the same, so the
growth is faithful; deadline misses are then measured at a period of 10 / S ms, not 100 Hz, and are
reported as such. ``--baseline-root DIR`` runs a second controller from another source tree (e.g. ``git
archive`` of the commit before this change) side by side on the same machine and reports the ratio.

Run: ``python -m bench.bench_memory`` (10 min, real time) or ``python -m bench.bench_memory --minutes 2
--time-scale 5``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_MB = 5.0


def rss_mb(pid: int) -> float | None:
    """Resident set size of ``pid`` in MB (None once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Run:
    """One controller + synthetic vision pair started from source tree ``root``."""

    label: str
    root: Path
    out: Path
    ctrl: subprocess.Popen[bytes] | None = None
    pub: subprocess.Popen[bytes] | None = None
    samples: list[tuple[float, float]] = field(default_factory=list)  # (control time s, RSS MB)

    def start(self, minutes: float, time_scale: float, rt_priority: int) -> None:
        port = _free_port()
        env = {**os.environ, "PYTHONPATH": str(self.root)}
        self.ctrl = subprocess.Popen(
            [
                sys.executable, "-m", "bridge.cli", "-q", "control", "--listen", f"tcp/127.0.0.1:{port}",
                "--scenario", "eq62", "--duration", str(minutes * 60.0), "--wait-for-vision", "30",
                "--time-scale", str(time_scale), "--out", str(self.out), "--rt-priority", str(rt_priority),
            ],
            cwd=self.root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
        time.sleep(1.0)
        self.pub = subprocess.Popen(
            [
                sys.executable, "-m", "tests.synthetic_vision", "--connect", f"tcp/127.0.0.1:{port}",
                "--rate", str(30.0 * time_scale), "--count", "0", "--settle", "0.2",
            ],
            cwd=self.root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip

    def stop(self) -> dict[str, object]:
        for p in (self.pub, self.ctrl):
            if p is not None and p.poll() is None:
                p.terminate()
            if p is not None:
                p.wait(timeout=60)
        err = b"" if self.ctrl is None or self.ctrl.stderr is None else self.ctrl.stderr.read()
        path = self.out / "summary.json"
        if not path.exists():
            raise SystemExit(f"{self.label}: no summary.json; controller stderr:\n{err.decode(errors='replace')}")
        summary: dict[str, object] = json.loads(path.read_text())
        return summary


def _growth(samples: list[tuple[float, float]], warmup_s: float) -> tuple[float, float, float]:
    """(RSS at the end of the warm-up, RSS at the end, growth) in MB; the end is the median of the last 3."""
    after = [m for t, m in samples if t >= warmup_s]
    if len(after) < 2:
        raise SystemExit("too few RSS samples after the warm-up: run longer")
    start = after[0]
    end = sorted(after[-3:])[len(after[-3:]) // 2]
    return start, end, end - start


def _per_minute(samples: list[tuple[float, float]]) -> list[float]:
    """The first RSS sample at or after each whole minute of control time (and the last one)."""
    out: list[float] = []
    minute = 0
    for t, m in samples:
        if t >= 60.0 * minute:
            out.append(m)
            minute += 1
    if samples and (not out or out[-1] != samples[-1][1]):
        out.append(samples[-1][1])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_memory", description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="control time to run, min (default 10)")
    p.add_argument("--time-scale", type=float, default=1.0, help="run this many times faster than real time")
    p.add_argument("--warmup", type=float, default=60.0, help="control time before growth counts, s (default 60)")
    p.add_argument("--every", type=float, default=5.0, help="RSS sample interval, control time s (default 5)")
    p.add_argument("--baseline-root", type=Path, default=None, help="also run this source tree side by side")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        help="the controller's SCHED_FIFO priority, as hmvfas run asks for (default 10; 0 = normal scheduling)",
    )
    args = p.parse_args([] if argv is None else argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [Run("this tree", ROOT, Path(tmp) / "this")]
        if args.baseline_root is not None:
            runs.append(Run(f"baseline {args.baseline_root}", args.baseline_root.resolve(), Path(tmp) / "base"))
        for r in runs:
            r.start(args.minutes, args.time_scale, args.rt_priority)
        t0 = time.monotonic()
        total_wall = args.minutes * 60.0 / args.time_scale
        while any(r.ctrl is not None and r.ctrl.poll() is None for r in runs):
            t_ctl = (time.monotonic() - t0) * args.time_scale
            for r in runs:
                m = rss_mb(r.ctrl.pid) if r.ctrl is not None else None
                if m is not None:
                    r.samples.append((t_ctl, m))
            if time.monotonic() - t0 > total_wall + 120:
                break
            time.sleep(args.every / args.time_scale)
        results = []
        for r in runs:
            s = r.stop()
            start, end, grown = _growth(r.samples, args.warmup)
            hours = max(r.samples[-1][0] - args.warmup, 1.0) / 3600.0
            results.append(grown)
            steps = int(s["steps"])  # type: ignore[call-overload]
            misses = int(s["deadline_misses"])  # type: ignore[call-overload]
            period_ms = 10.0 / args.time_scale
            print(
                f"{r.label}: {steps} steps of {period_ms:g} ms wall ({args.minutes:g} min of control time"
                f"{'' if args.time_scale == 1 else f', time scale {args.time_scale:g}'}); RSS {r.samples[0][1]:.1f} MB "
                f"at start, {start:.1f} MB after the {args.warmup:.0f} s warm-up, {end:.1f} MB at the end: "
                f"growth {grown:+.2f} MB ({grown / hours:+.1f} MB/h; goal < {GOAL_MB:g} MB: "
                f"{'met' if grown < GOAL_MB else 'NOT met'}); deadline misses {misses} / {steps} = "
                f"{100.0 * misses / max(steps, 1):.3f} % at a {period_ms:g} ms period"
                f"{f' (SCHED_FIFO {args.rt_priority} asked)' if args.rt_priority else ''}, start lateness p99 "
                f"{1e3 * float(s['start_lateness_p99_s'] or 0.0):.3f} ms"  # type: ignore[arg-type]
            )
            per_min = _per_minute(r.samples)
            print(f"  RSS per minute of control time, MB: {' '.join(f'{m:.1f}' for m in per_min)}")
        if len(results) == 2 and results[1] > 0:
            print(f"growth ratio this tree / baseline: {results[0] / results[1]:.3f}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
