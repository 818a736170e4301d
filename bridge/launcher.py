"""``hmvfas run``: start the controller and the vision process, joined peer to peer on loopback.

The controller (the long-lived side) listens on ``tcp/127.0.0.1:<free port>``; the vision process connects to
it. Multicast and gossip scouting are off, so nothing else is discovered and no router is needed. Each child
runs in its own session (process group); Ctrl-C in the terminal reaches only this parent, which forwards
SIGINT to both, waits ``shutdown_grace_s``, then sends SIGTERM and finally SIGKILL. The children also exit
by themselves when this parent dies (``--exit-with-parent``). If the vision process fails (non-zero status),
both are stopped and the run fails; if its source simply ends (no ``--loop``), the controller finishes its
scenario in fail-safe.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from bridge.errors import BridgeError
from bridge.zsession import free_tcp_port, wait_for_tcp


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]

    def running(self) -> bool:
        return self.proc.poll() is None


def hmvfas_argv() -> list[str]:
    """How to start ``hmvfas`` as a child: this interpreter with the CLI module (works without PATH)."""
    return [sys.executable, "-m", "bridge.cli"]


def start_child(name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Child:
    proc = subprocess.Popen(list(argv), start_new_session=True, env=env)  # own process group: no stray Ctrl-C
    return Child(name, proc)


def stop_children(children: Sequence[Child], grace_s: float) -> None:
    """SIGINT, then SIGTERM after ``grace_s``, then SIGKILL after as long again; waits for every child."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [c for c in children if c.running()]
        if not alive:
            return
        for c in alive:
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        for c in alive:
            try:
                c.proc.wait(timeout=max(deadline - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                pass
    for c in children:
        if c.running():
            c.proc.wait(timeout=grace_s)


@dataclass(frozen=True)
class RunPlan:
    controller_argv: list[str]
    vision_argv: list[str]
    port: int
    grace_s: float
    connect_timeout_s: float = 15.0


def plan_endpoint(port: int | None) -> tuple[int, str]:
    p = port or free_tcp_port()
    return p, f"tcp/127.0.0.1:{p}"


def run_children(plan: RunPlan) -> int:
    """Start the controller, wait for its port, start vision; return the controller's exit status."""
    children: list[Child] = []
    ctrl = start_child("controller", plan.controller_argv)
    children.append(ctrl)
    try:
        deadline = time.monotonic() + plan.connect_timeout_s
        while not wait_for_tcp("127.0.0.1", plan.port, 0.2):
            if not ctrl.running():
                raise BridgeError(
                    f"the controller exited with status {ctrl.proc.returncode} before listening"
                )
            if time.monotonic() > deadline:
                raise BridgeError(
                    f"the controller did not listen on 127.0.0.1:{plan.port} within "
                    f"{plan.connect_timeout_s:.0f} s"
                )
        vision = start_child("vision", plan.vision_argv)
        children.append(vision)
        vision_reported = False
        while ctrl.running():
            if not vision.running() and not vision_reported:
                vrc = vision.proc.returncode
                if vrc != 0:
                    stop_children(children, plan.grace_s)
                    raise BridgeError(f"the vision process failed (status {vrc}); both processes stopped")
                print(
                    "hmvfas run: the vision process ended (its source is finished); the controller "
                    "continues in fail-safe until the scenario ends or Ctrl-C",
                    file=sys.stderr,
                    flush=True,
                )
                vision_reported = True
            time.sleep(0.1)
        rc = int(ctrl.proc.returncode)
        stop_children(children, plan.grace_s)
        return rc
    except KeyboardInterrupt:
        print("hmvfas run: stopping both processes", file=sys.stderr, flush=True)
        stop_children(children, plan.grace_s)
        return 130
    finally:
        stop_children(children, plan.grace_s)


def parent_watch_argv() -> list[str]:
    return ["--exit-with-parent", str(os.getpid())]
