"""How ``hmvfas run`` supervises its vision child: pure decisions (no clock, no processes), used by the launcher.

* **Done**: the child reports on its heartbeat pipe that it stopped publishing on purpose (its source ended, or
  it stops): from then on it is never hung; it gets ``done_exit_limit_s`` to exit (a process that does not is
  killed, and not restarted). Its exit status then decides as below.
* **Dead**: the child exited. Status 0 means its source ended (no ``--loop``): it is not restarted and the
  controller finishes its scenario in fail-safe. Status 2 (bad input) from the *first* vision process before
  its first estimate fails the run at once (a missing or unreadable source will not get better). Any other
  end (a signal such as SIGKILL, a crash, status 2 after it had published or from a restarted process) is a
  failure: the child is restarted.
* **Hung**: alive, not done, but no estimate for longer than ``hang_limit_s`` after its first one, or none at
  all within ``startup_timeout_s`` of its start (model loading). The child reports each published estimate as
  one byte on the heartbeat pipe, so a stopped (SIGSTOP), deadlocked or stalled process is seen without Zenoh;
  Zenoh's lease removes its liveliness token at the controller meanwhile. A hung child is killed (SIGKILL) and
  restarted.
* **Backoff**: the first restart within 60 s is immediate (a standby process, models loaded, takes over:
  :mod:`bridge.launcher`); restart n (counting the restarts of the last 60 s, 0 first) waits
  ``min(backoff_s * 2**(n - 1), backoff_max_s)`` for n >= 1: 0, 1, 2, 4, 8 s ... with the defaults. When
  ``max_per_minute`` restarts already happened within the last 60 s the restarts are exhausted: the run stops
  with a one-line reason and exit status 1. The controller stays in fail-safe (eta = 1) while no vision process
  publishes.
"""

from __future__ import annotations

import signal
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

WINDOW_S = 60.0  # the restart cap counts restarts within this window, s
BAD_INPUT_STATUS = 2  # the project's exit status for bad input (a one-line error)


@dataclass(frozen=True)
class RestartPolicy:
    """The ``[run]`` settings that govern restarts (see :mod:`bridge.settings`)."""

    hang_limit_s: float = 2.0
    startup_timeout_s: float = 180.0
    backoff_s: float = 1.0
    backoff_max_s: float = 30.0
    max_per_minute: int = 5
    done_exit_limit_s: float = 10.0


ExitKind = Literal["finished", "bad_input", "failed"]


def classify_exit(status: int, *, published: bool, first_instance: bool) -> ExitKind:
    """What the vision child's exit ``status`` (``Popen.returncode``: negative = killed by that signal) means."""
    if status == 0:
        return "finished"
    if status == BAD_INPUT_STATUS and not published and first_instance:
        return "bad_input"
    return "failed"


def describe_status(status: int) -> str:
    """``killed by SIGKILL`` for a negative return code, else ``exited with status N``."""
    if status < 0:
        try:
            return f"killed by {signal.Signals(-status).name}"
        except ValueError:
            return f"killed by signal {-status}"
    return f"exited with status {status}"


def is_hung(
    now_s: float, started_s: float, last_beat_s: float | None, policy: RestartPolicy, done_s: float | None = None
) -> bool:
    """True when a live child that is not done has been silent too long: no estimate within
    ``startup_timeout_s`` of its start, or none for more than ``hang_limit_s`` since its last one."""
    if done_s is not None:
        return False
    if last_beat_s is None:
        return now_s - started_s > policy.startup_timeout_s
    return now_s - last_beat_s > policy.hang_limit_s


def exit_overdue(now_s: float, done_s: float | None, policy: RestartPolicy) -> bool:
    """True when a child that said it is done has not exited within ``done_exit_limit_s``."""
    return done_s is not None and now_s - done_s > policy.done_exit_limit_s


def recent_restarts(restart_times_s: Sequence[float], now_s: float) -> int:
    """How many restarts happened within the last :data:`WINDOW_S` seconds."""
    return sum(1 for t in restart_times_s if now_s - t < WINDOW_S)


def restart_delay(restart_times_s: Sequence[float], now_s: float, policy: RestartPolicy) -> float | None:
    """The wait before the next restart, s; None when the cap of restarts per minute is reached."""
    n = recent_restarts(restart_times_s, now_s)
    if n >= policy.max_per_minute:
        return None
    if n == 0:
        return 0.0
    return float(min(policy.backoff_s * 2.0 ** (n - 1), policy.backoff_max_s))
