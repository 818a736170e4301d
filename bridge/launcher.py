"""``hmvfas run``: start the controller and the vision process, joined peer to peer on loopback, and supervise them.

The controller (the long-lived side) listens on ``tcp/127.0.0.1:<free port>``; the vision process connects to
it. Multicast and gossip scouting are off, so nothing else is discovered and no router is needed. Each child
runs in its own session (process group), so Ctrl-C in the terminal reaches only this parent. Children start
with SIGINT and SIGTERM blocked (they unblock them once their handlers are in place: a signal during
interpreter start-up is delivered then, never as a traceback), and exit by themselves when this parent dies
(``--exit-with-parent``).

Supervision (the rules are :mod:`bridge.supervise`): the vision child reports each published estimate on a
heartbeat pipe (and, with another byte, that it is done: its source ended); when it dies or hangs it is
restarted (each restart one line on stderr and a :class:`Restart` in the outcome) while the controller keeps
running in fail-safe; with the restarts exhausted the run stops (exit 1). With ``RunPlan.standby`` a second
vision process is started once the first one publishes: it loads its models, opens its session and waits on a
pipe; a restart hands over to it at once (it reads the driver snapshot the failed one kept, so it publishes R
from its first frame with a face), and a new standby is started once the new process publishes.
The run ends when the controller ends (its scenario's duration), on SIGINT or SIGTERM (forwarded to every
child as the same signal, then SIGTERM and SIGKILL after ``grace_s`` each), or when the controller dies (the
vision children are then stopped, exit 1).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

from bridge.errors import BridgeError
from bridge.supervise import (
    WINDOW_S,
    RestartPolicy,
    classify_exit,
    describe_status,
    exit_overdue,
    is_hung,
    restart_delay,
)
from bridge.zsession import free_tcp_port, wait_for_tcp

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
CONTROLLER_END_STATUSES = (0, 1, 130, 143)  # done, collision, interrupted by SIGINT / SIGTERM


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]

    def running(self) -> bool:
        return self.proc.poll() is None


def hmvfas_argv() -> list[str]:
    """How to start ``hmvfas`` as a child: this interpreter calling the CLI's ``main`` as the console script
    does (works without PATH). Not ``-m bridge.cli``: under runpy a stop signal that arrives while the child
    starts (they start with SIGINT/SIGTERM blocked, see :func:`start_child`) sometimes ended the child as killed
    by SIGINT (status -2) after it had reported "interrupted" (seen about 1 in 12 starts; never with this form
    in 96, tests/test_bridge_supervise.py)."""
    return [sys.executable, "-c", "import sys; from bridge.cli import main; sys.exit(main())"]


def start_child(
    name: str,
    argv: Sequence[str],
    env: dict[str, str] | None = None,
    pass_fds: Sequence[int] = (),
    stdout: int | None = None,
    stderr: int | None = None,
) -> Child:
    """Start a child in its own process group with SIGINT/SIGTERM blocked (inherited through exec; the
    child's ``bridge.cli.main`` unblocks them once its handlers exist). Output goes to this process's."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        proc = subprocess.Popen(
            list(argv), start_new_session=True, env=env, pass_fds=tuple(pass_fds), stdout=stdout, stderr=stderr
        )
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    return Child(name, proc)


def _signal(child: Child, sig: int) -> None:
    try:
        child.proc.send_signal(sig)
        if sig != signal.SIGKILL:
            child.proc.send_signal(signal.SIGCONT)  # a stopped (SIGSTOP) child must run to handle it
    except ProcessLookupError:
        pass


def stop_children(children: Sequence[Child], grace_s: float, first: int = signal.SIGINT) -> None:
    """``first`` (SIGINT or SIGTERM), then SIGTERM after ``grace_s``, then SIGKILL after as long again; waits
    for every child."""
    ladder = [first, *(s for s in (signal.SIGTERM, signal.SIGKILL) if s != first)]
    for sig in ladder:
        alive = [c for c in children if c.running()]
        if not alive:
            return
        for c in alive:
            _signal(c, sig)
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
    vision_argv: Callable[[int], list[str]]  # the vision command of instance 0 (first), 1 (first restart), ...
    port: int
    grace_s: float
    policy: RestartPolicy = RestartPolicy()
    connect_timeout_s: float = 15.0
    poll_s: float = 0.05
    standby: bool = False  # keep a standby vision process ready for the next restart


@dataclass(frozen=True)
class Restart:
    """One restart of the vision process."""

    number: int  # 1, 2, ...
    at_wall_s: float  # time.time() when the failure was seen
    reason: str  # "killed by SIGKILL", "hung (no estimate for 2.0 s)", ...
    delay_s: float
    standby: bool = False  # a standby process took over (else a process was started)


@dataclass(frozen=True)
class RunOutcome:
    """How a supervised run ended."""

    exit_status: int
    stopped_by: str  # SIGINT | SIGTERM | controller_finished | controller_failed | vision_restarts_exhausted
    controller_status: int | None
    reason: str | None = None  # one line when the run failed
    restarts: tuple[Restart, ...] = ()
    vision_instances: int = 0  # vision processes that ran (a standby that was never needed does not count)


def plan_endpoint(port: int | None) -> tuple[int, str]:
    p = port or free_tcp_port()
    return p, f"tcp/127.0.0.1:{p}"


class _StopSignals:
    """SIGINT/SIGTERM to this parent recorded as a flag (checked by the supervision loop, never raised)."""

    def __init__(self) -> None:
        self.name: str | None = None

    def _on(self, signum: int, frame: object) -> None:
        if self.name is None:
            self.name = signal.Signals(signum).name

    @contextmanager
    def installed(self) -> Iterator[_StopSignals]:
        old = {s: signal.signal(s, self._on) for s in STOP_SIGNALS}
        try:
            yield self
        finally:
            for s, h in old.items():
                signal.signal(s, h)


BEAT_BYTE = b"."  # one estimate published (bridge.vision_main)
DONE_BYTE = b"E"  # no more estimates on purpose: the source ended, or the process stops


@dataclass
class _Vision:
    """One vision child and its heartbeat pipe (one byte per published estimate; DONE_BYTE when done); a
    standby also has the write end of its go pipe."""

    child: Child
    instance: int
    fd: int
    started_s: float
    last_beat_s: float | None = None
    done_s: float | None = None
    go_fd: int | None = None  # a standby's: one byte = take over; closed = not needed

    def drain(self, now_s: float) -> None:
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return
            except OSError:
                return
            if not data:  # the child closed it (exited)
                return
            if BEAT_BYTE in data:
                self.last_beat_s = now_s
            if DONE_BYTE in data and self.done_s is None:
                self.done_s = now_s

    def go(self, now_s: float) -> bool:
        """Wake a standby: it becomes the running vision process from ``now_s``; False when it is gone."""
        if self.go_fd is None or not self.child.running():
            return False
        try:
            os.write(self.go_fd, b"g")
        except OSError:
            return False
        os.close(self.go_fd)
        self.go_fd = None
        self.started_s = now_s
        return True

    def close(self) -> None:
        for fd in (self.fd, self.go_fd):
            if fd is None:
                continue
            try:
                os.close(fd)
            except OSError:
                pass
        self.go_fd = None


MAX_STANDBY_FAILURES = 3  # standbys that ended by themselves before giving up on them
STANDBY_QUIT_S = 0.5  # a standby that is not needed gets this long to exit by itself, s


@dataclass
class _Supervisor:
    plan: RunPlan
    signals: _StopSignals
    say: Callable[[str], None]
    children: list[Child] = field(default_factory=list)
    restarts: list[Restart] = field(default_factory=list)
    restart_times_s: list[float] = field(default_factory=list)
    instances: int = 0
    standby: _Vision | None = None
    standby_failures: int = 0

    def outcome(self, status: int, stopped_by: str, ctrl: int | None, reason: str | None = None) -> RunOutcome:
        return RunOutcome(status, stopped_by, ctrl, reason, tuple(self.restarts), self.instances)

    def start_vision(self, instance: int, standby: bool = False) -> _Vision:
        r, w = os.pipe()
        os.set_blocking(r, False)
        go_r, go_w = os.pipe() if standby else (None, None)
        try:
            argv = [*self.plan.vision_argv(instance), "--heartbeat-fd", str(w)]
            if go_r is not None:
                argv += ["--standby-fd", str(go_r)]
            child = start_child("vision", argv, pass_fds=(w,) if go_r is None else (w, go_r))
        except BaseException:
            os.close(r)
            if go_w is not None:
                os.close(go_w)
            raise
        finally:
            os.close(w)
            if go_r is not None:
                os.close(go_r)
        self.children.append(child)
        if not standby:
            self.instances += 1
        return _Vision(child, instance, r, time.monotonic(), go_fd=go_w)

    def take_over(self, now: float) -> _Vision:
        """The next running vision process: the standby when it is ready (started with this instance's
        number), else a new process."""
        sb, self.standby = self.standby, None
        if sb is not None and sb.instance == self.instances and sb.go(now):
            self.instances += 1
            self.say(f"hmvfas run: the standby vision process (pid {sb.child.proc.pid}) takes over")
            return sb
        if sb is not None:
            self.drop(sb)
        vision = self.start_vision(self.instances)
        self.say(f"hmvfas run: vision process started (pid {vision.child.proc.pid})")
        return vision

    def drop(self, vision: _Vision) -> None:
        """Stop (if needed) and forget a standby that is not needed: its go pipe closed (one that waits exits
        0), SIGKILL if it is still loading after ``STANDBY_QUIT_S`` (it has published and written nothing)."""
        vision.close()
        try:
            vision.child.proc.wait(timeout=STANDBY_QUIT_S)
        except subprocess.TimeoutExpired:
            vision.child.proc.kill()
            vision.child.proc.wait(timeout=self.plan.grace_s)
        if vision.child in self.children:
            self.children.remove(vision.child)

    def stop_all(self, first: int = signal.SIGINT) -> None:
        """Every child: the standby quietly (:meth:`drop`), the others with ``first`` then the ladder."""
        if self.standby is not None:
            self.drop(self.standby)
            self.standby = None
        stop_children(self.children, self.plan.grace_s, first=first)

    def keep_standby(self, vision: _Vision | None, restart_pending: bool) -> None:
        """Start a standby once the running process publishes; forget one that ended by itself."""
        sb = self.standby
        if sb is not None and (vision.done_s is not None if vision is not None else not restart_pending):
            self.standby = None  # the source ended: no restart will need it
            self.drop(sb)
            return
        if sb is not None and not sb.child.running():
            self.standby = None
            self.drop(sb)
            self.standby_failures += 1
            self.say(f"hmvfas run: the standby vision process {_was(describe_status(sb.child.proc.returncode))}")
            sb = None
        if (
            sb is None
            and self.plan.standby
            and not restart_pending
            and vision is not None
            and vision.last_beat_s is not None
            and vision.done_s is None
            and self.standby_failures < MAX_STANDBY_FAILURES
        ):
            self.standby = self.start_vision(self.instances, standby=True)

    def on_signal(self, name: str, ctrl: Child) -> RunOutcome:
        self.say(f"hmvfas run: stopping both processes ({name})")
        self.stop_all(first=signal.Signals[name])
        return self.outcome(143 if name == "SIGTERM" else 130, name, ctrl.proc.returncode)

    def run(self) -> RunOutcome:
        plan = self.plan
        ctrl = start_child("controller", plan.controller_argv)
        self.children.append(ctrl)
        vision: _Vision | None = None
        try:
            deadline = time.monotonic() + plan.connect_timeout_s
            while not wait_for_tcp("127.0.0.1", plan.port, 0.2):
                if self.signals.name:
                    return self.on_signal(self.signals.name, ctrl)
                if not ctrl.running():
                    raise BridgeError(f"the controller {_was(describe_status(ctrl.proc.returncode))} before listening")
                if time.monotonic() > deadline:
                    raise BridgeError(
                        f"the controller did not listen on 127.0.0.1:{plan.port} within {plan.connect_timeout_s:.0f} s"
                    )
            vision = self.start_vision(0)
            restart_at: float | None = None
            while True:
                if self.signals.name:
                    return self.on_signal(self.signals.name, ctrl)
                if not ctrl.running():
                    return self.controller_ended(ctrl)
                now = time.monotonic()
                if vision is not None:
                    vision.drain(now)
                    reason = self.vision_failure(vision, now)
                    if reason is not None or not vision.child.running():
                        vision.close()
                        self.children.remove(vision.child)  # ended and reaped: nothing left to stop
                        vision = None
                        if reason is not None:
                            delay = self.schedule_restart(reason)
                            if delay is None:
                                return self.exhausted(reason, ctrl)
                            restart_at = now + delay
                if restart_at is not None and now >= restart_at:
                    restart_at = None
                    vision = self.take_over(now)
                self.keep_standby(vision, restart_at is not None)
                time.sleep(plan.poll_s)
        finally:
            if vision is not None:
                vision.close()
            self.stop_all()

    def vision_failure(self, vision: _Vision, now: float) -> str | None:
        """Why ``vision`` must be restarted (it died or hung), None while it is well or finished by itself."""
        policy = self.plan.policy
        if vision.child.running():
            if exit_overdue(now, vision.done_s, policy):
                vision.child.proc.kill()
                vision.child.proc.wait(timeout=self.plan.grace_s)
                self.say(
                    f"hmvfas run: the vision process did not exit within {policy.done_exit_limit_s:g} s of its "
                    "source's end: killed (not restarted)"
                )
                return None
            if not is_hung(now, vision.started_s, vision.last_beat_s, policy, vision.done_s):
                return None
            vision.child.proc.kill()  # also works on a stopped (SIGSTOP) process
            vision.child.proc.wait(timeout=self.plan.grace_s)
            if vision.last_beat_s is None:
                return f"hung (no estimate within {self.plan.policy.startup_timeout_s:g} s of its start; killed)"
            return f"hung (no estimate for more than {self.plan.policy.hang_limit_s:g} s; killed)"
        status = int(vision.child.proc.returncode)
        kind = classify_exit(status, published=vision.last_beat_s is not None, first_instance=vision.instance == 0)
        if kind == "finished":
            self.say(
                "hmvfas run: the vision process ended (its source is finished); the controller continues in "
                "fail-safe until the scenario ends or Ctrl-C"
            )
            return None
        if kind == "bad_input":
            self.stop_all()
            raise BridgeError(f"the vision process failed (status {status}); both processes stopped")
        return describe_status(status)

    def schedule_restart(self, reason: str) -> float | None:
        now = time.monotonic()
        delay = restart_delay(self.restart_times_s, now, self.plan.policy)
        if delay is None:
            return None
        self.restart_times_s[:] = [t for t in self.restart_times_s if now - t < WINDOW_S]  # only these count
        self.restart_times_s.append(now)
        n = len(self.restarts) + 1
        sb = self.standby
        standby = sb is not None and sb.child.running()
        self.restarts.append(Restart(n, time.time(), reason, delay, standby))
        when = "now" if delay == 0 else f"in {delay:g} s"
        self.say(
            f"hmvfas run: the vision process {_was(reason)}: restart {n} {when} "
            "(the controller is in fail-safe until the new one publishes)"
        )
        return delay

    def exhausted(self, reason: str, ctrl: Child) -> RunOutcome:
        cap = self.plan.policy.max_per_minute
        why = (
            f"the vision process {_was(reason)} after {cap} restarts within 60 s (vision_restarts_per_minute = {cap}): "
            "restarts exhausted, both processes stopped"
            if cap
            else f"the vision process {_was(reason)} and restarts are off (vision_restarts_per_minute = 0): both "
            "processes stopped"
        )
        self.stop_all()
        return self.outcome(1, "vision_restarts_exhausted", ctrl.proc.returncode, why)

    def controller_ended(self, ctrl: Child) -> RunOutcome:
        status = int(ctrl.proc.returncode)
        self.stop_all()
        if status in CONTROLLER_END_STATUSES:
            return self.outcome(status, "controller_finished", status)
        why = f"the controller process {_was(describe_status(status))}; the vision process was stopped"
        return self.outcome(status if status > 0 else 1, "controller_failed", status, why)


def _was(reason: str) -> str:
    """``killed by SIGKILL`` -> ``was killed by SIGKILL`` (for a sentence about the process)."""
    return f"was {reason}" if reason.startswith("killed") else reason


def run_children(plan: RunPlan, say: Callable[[str], None] | None = None) -> RunOutcome:
    """Start the controller, wait for its port, start vision and supervise both until the run ends."""

    def _say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    with _StopSignals().installed() as signals:
        return _Supervisor(plan, signals, say or _say).run()


def parent_watch_argv() -> list[str]:
    return ["--exit-with-parent", str(os.getpid())]
