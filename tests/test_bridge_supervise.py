"""Supervision rules of ``hmvfas run`` (bridge.supervise, hand-computed), the status line, and children that are
signalled during interpreter start-up (no traceback, 130 / 143)."""

from __future__ import annotations

import io
import logging
import signal
import subprocess
import time
from pathlib import Path

import pytest

from bridge.launcher import hmvfas_argv, start_child
from bridge.supervise import RestartPolicy, classify_exit, describe_status, exit_overdue, is_hung, restart_delay
from control.infra.statusline import RateMeter, StatusLine

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"


def test_backoff_doubles_within_a_minute_and_is_capped() -> None:
    p = RestartPolicy(backoff_s=1.0, backoff_max_s=30.0, max_per_minute=5)
    assert restart_delay([], 100.0, p) == 0.0  # the first restart: at once (a standby takes over)
    assert restart_delay([100.0], 101.0, p) == 1.0
    assert restart_delay([100.0, 101.0], 103.0, p) == 2.0
    assert restart_delay([100.0, 101.0, 103.0, 107.0], 115.0, p) == 8.0
    assert restart_delay([100.0, 101.0, 103.0, 107.0, 115.0], 131.0, p) is None  # the 6th within 60 s
    # restarts older than 60 s no longer count: the first is immediate again
    assert restart_delay([100.0], 160.0, p) == 0.0
    assert restart_delay([100.0, 101.0, 103.0, 107.0, 115.0], 175.5, p) == 0.0
    assert restart_delay([100.0, 101.0, 103.0, 107.0, 115.0], 168.0, p) == 1.0  # only 115 is within 60 s
    assert restart_delay([0.0, 1.0, 2.0, 3.0], 4.0, RestartPolicy(backoff_s=1.0, backoff_max_s=3.0)) == 3.0  # not 8
    assert restart_delay([], 0.0, RestartPolicy(max_per_minute=0)) is None  # restarts off


def test_exit_classification() -> None:
    assert classify_exit(0, published=True, first_instance=True) == "finished"
    assert classify_exit(2, published=False, first_instance=True) == "bad_input"  # a broken clip: give up
    assert classify_exit(2, published=True, first_instance=True) == "failed"  # e.g. a camera lost mid-run
    assert classify_exit(2, published=False, first_instance=False) == "failed"
    assert classify_exit(-signal.SIGKILL, published=True, first_instance=True) == "failed"
    assert classify_exit(1, published=False, first_instance=True) == "failed"
    assert describe_status(-9) == "killed by SIGKILL" and describe_status(3) == "exited with status 3"


def test_hang_is_silence_past_the_limit() -> None:
    p = RestartPolicy(hang_limit_s=2.0, startup_timeout_s=30.0)
    assert not is_hung(now_s=29.0, started_s=0.0, last_beat_s=None, policy=p)  # still loading its models
    assert is_hung(now_s=30.5, started_s=0.0, last_beat_s=None, policy=p)
    assert not is_hung(now_s=11.9, started_s=0.0, last_beat_s=10.0, policy=p)
    assert is_hung(now_s=12.1, started_s=0.0, last_beat_s=10.0, policy=p)
    # a process that said its source ended is done, not hung, however long it takes to exit ...
    assert not is_hung(now_s=100.0, started_s=0.0, last_beat_s=10.0, policy=p, done_s=10.5)
    # ... up to done_exit_limit_s (then it is killed, not restarted)
    assert not exit_overdue(20.5, 10.5, p) and exit_overdue(20.6, 10.5, p) and not exit_overdue(1e9, None, p)


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_status_line_redraws_in_place_and_gets_out_of_the_way_of_log_lines() -> None:
    now = [0.0]
    tty = _Tty()
    line = StatusLine("x: ", stream=tty, min_interval_s=0.5, clock=lambda: now[0])
    assert line.enabled and line.due()
    line.show("a")
    assert not line.due()  # 0 s since the last draw
    now[0] = 0.6
    assert line.due()
    line.show("b")
    handler = logging.StreamHandler(tty)
    logger = logging.getLogger("test-status-line")
    logger.propagate = False
    logger.addHandler(handler)
    try:
        line.attach_logging(logger)
        logger.warning("hello")
        line.close()
    finally:
        logger.removeHandler(handler)
    assert tty.getvalue() == "\rx: a\x1b[K\rx: b\x1b[K\r\x1b[Khello\n"  # erased before the record, not after
    piped = io.StringIO()  # not a terminal: nothing at all
    quiet = StatusLine("x: ", stream=piped)
    quiet.show("a")
    quiet.close()
    assert not quiet.enabled and piped.getvalue() == ""


def test_rate_meter_counts_over_its_window() -> None:
    now = [0.0]
    m = RateMeter(window_s=2.0, clock=lambda: now[0])
    assert m.rate() is None
    for k in range(31):  # 30 intervals of 0.1 s, the last 2 s of them kept
        now[0] = k * 0.1
        m.tick()
    assert m.rate() == pytest.approx(10.0)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_child_signalled_during_start_up_prints_no_traceback(sig: signal.Signals, tmp_path: Path) -> None:
    """As hmvfas run starts its children (signals blocked until the CLI has its handlers): a stop signal at
    any moment of start-up ends the child with 130 (SIGINT) / 143 (SIGTERM) and at most one line."""
    argv = [*hmvfas_argv(), "vision", str(CLIP), "--connect", "tcp/127.0.0.1:1"]
    for delay_s in (0.0, 0.05, 0.15, 0.4, 1.0):
        child = start_child("vision", argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        time.sleep(delay_s)
        child.proc.send_signal(sig)
        out, _ = child.proc.communicate(timeout=60)
        text = out.decode(errors="replace")
        assert "Traceback" not in text, (delay_s, text)
        assert child.proc.returncode == (130 if sig == signal.SIGINT else 143), (delay_s, text)
