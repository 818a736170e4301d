"""Bridge benchmark: publish -> receive latency between two processes, and controller deadline misses.

1. Latency: a synthetic vision process publishes driver-state messages at 100 Hz for ``--latency-seconds``;
   this process receives them over Zenoh on loopback (the controller's receiver: validation included) and
   reports one-way latency ``time.time()`` at receipt minus the publish time in the message (one host, one
   clock). Goal: p99 < 2 ms.
2. Deadlines: ``hmvfas control`` runs the eq62 scenario at its 10 ms step (100 Hz) in real time for
   ``--duration`` s (default 60) while a synthetic vision process publishes at 30 Hz; reported from its
   summary.json. A miss is a step that finishes after the next step should have started. Goal: < 0.1 %.

Both are measured with normal scheduling and again with SCHED_FIFO priority ``--rt-priority`` (default 10,
what ``hmvfas run`` asks for; 0 skips it; refused without CAP_SYS_NICE). The load average is printed: on a
shared machine the normal-scheduling numbers depend mostly on it.

Run: ``python -m bench bridge`` (defaults) or ``python -m bench.bench_bridge --duration 20``.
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
from pathlib import Path

import numpy as np

from bridge.zsession import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]


def _publisher(port: int, rate: float, count: int) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tests.synthetic_vision",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--rate",
            str(rate),
            "--count",
            str(count),
            "--settle",
            "0.5",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _kill(p: subprocess.Popen[bytes]) -> None:
    if p.poll() is None:
        p.kill()
    p.wait(timeout=10)


def bench_latency(seconds: float, rate: float = 100.0) -> dict[str, float]:
    from bridge.receiver import DriverStateReceiver
    from bridge.zsession import ZenohSettings, open_session

    port = free_tcp_port()
    session = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    rx = DriverStateReceiver("ego", keep_latencies=True)
    rx.attach(session)
    count = int(seconds * rate)
    pub = _publisher(port, rate, count)
    try:
        pub.wait(timeout=seconds + 30)
        time.sleep(0.2)
    finally:
        _kill(pub)
        rx.detach()
        session.close()
    lat_ms = np.array(rx.latencies_s()) * 1e3
    st = rx.stats()
    warm = lat_ms[min(20, lat_ms.size) :]  # the first messages include connection warm-up
    return {
        "sent": float(count),
        "received": float(st["received_in_order"]),
        "lost": float(st["lost"]),
        "p50_ms": float(np.percentile(warm, 50)),
        "p99_ms": float(np.percentile(warm, 99)),
        "max_ms": float(warm.max()),
    }


def bench_latency_rt(seconds: float, priority: int) -> dict[str, float] | None:
    """bench_latency in a fresh child process under SCHED_FIFO (its publisher inherits it); None if refused.

    A fresh process is needed: Zenoh's runtime threads are created once per process and keep the scheduling
    they were born with.
    """
    code = (
        "import json, os, sys\n"
        f"os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({int(priority)}))\n"
        "from bench.bench_bridge import bench_latency\n"
        f"print(json.dumps(bench_latency({float(seconds)})))\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=seconds + 60
    )
    if p.returncode != 0:
        return None
    result: dict[str, float] = json.loads(p.stdout.strip().splitlines()[-1])
    return result


def _latency_line(label: str, lat: dict[str, float]) -> str:
    return (
        f"latency ({label}; {lat['received']:.0f}/{lat['sent']:.0f} received, lost {lat['lost']:.0f}): "
        f"p50 {lat['p50_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms  "
        f"(goal p99 < 2 ms: {'met' if lat['p99_ms'] < 2.0 else 'NOT met'}; "
        f"p99/goal = {lat['p99_ms'] / 2.0:.2f})"
    )


def bench_deadlines(duration_s: float, rt_priority: int = 0) -> dict[str, float]:
    port = free_tcp_port()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "control"
        log_path = Path(tmp) / "control.log"
        log_fh = log_path.open("wb")
        ctrl = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bridge.cli",
                "control",
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--scenario",
                "eq62",
                "--duration",
                str(duration_s),
                "--wait-for-vision",
                "20",
                "--out",
                str(out),
                "--rt-priority",
                str(rt_priority),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=log_fh,
        )
        time.sleep(0.5)
        pub = _publisher(port, 30.0, 0)
        try:
            ctrl.wait(timeout=duration_s + 60)
        finally:
            _kill(pub)
            _kill(ctrl)
            log_fh.close()
        summary = json.loads((out / "summary.json").read_text())
        realtime = "runs with SCHED_FIFO" in log_path.read_text(errors="replace")
    return {
        "steps": float(summary["steps"]),
        "misses": float(summary["deadline_misses"]),
        "miss_pct": 100.0 * float(summary["deadline_miss_ratio"]),
        "lateness_p99_ms": 1e3 * float(summary["start_lateness_p99_s"] or 0.0),
        "lateness_max_ms": 1e3 * float(summary["start_lateness_max_s"] or 0.0),
        "failsafe_steps": float(summary["failsafe_steps"]),
        "realtime": float(realtime),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_bridge", description=__doc__.split("\n")[0])
    p.add_argument("--latency-seconds", type=float, default=10.0, help="latency test length, s (default 10)")
    p.add_argument("--duration", type=float, default=60.0, help="deadline test length, s (default 60)")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        help="also measure with SCHED_FIFO priority N, as hmvfas run does (default 10; 0 = skip)",
    )
    args = p.parse_args([] if argv is None else argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    print(
        _latency_line("2 processes, loopback, 100 Hz, normal scheduling", bench_latency(args.latency_seconds))
    )
    if args.rt_priority:
        rt = bench_latency_rt(args.latency_seconds, args.rt_priority)
        if rt is None:
            print(f"latency with SCHED_FIFO {args.rt_priority}: refused (needs CAP_SYS_NICE)")
        else:
            print(_latency_line(f"both processes SCHED_FIFO {args.rt_priority}", rt))
    for prio in [0] + ([args.rt_priority] if args.rt_priority else []):
        dl = bench_deadlines(args.duration, prio)
        sched = "normal scheduling" if not dl["realtime"] else f"SCHED_FIFO {prio}"
        if prio and not dl["realtime"]:
            sched += " (SCHED_FIFO refused)"
        print(
            f"controller deadlines (100 Hz, {args.duration:.0f} s, {sched}): {dl['misses']:.0f} misses / "
            f"{dl['steps']:.0f} steps = {dl['miss_pct']:.3f} %, "
            f"start lateness p99 {dl['lateness_p99_ms']:.3f} ms, "
            f"max {dl['lateness_max_ms']:.2f} ms, fail-safe steps {dl['failsafe_steps']:.0f}  "
            f"(goal < 0.1 %: {'met' if dl['miss_pct'] < 0.1 else 'NOT met'})"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
