"""Issue 22: the live loop recovers by itself. Real processes on loopback, each bounded in time:

* a credentialed forger (the run's own credentials) publishing a ratchet under the followed source_id for 6 s:
  fail-safe with the reason "source conflict" while it sends, its R (0.137 s, a value the estimator never
  gives) used in no step after the detection, normal again <= 2 s after it stops and >= 90 % of the next 10 s;
* `hmvfas run CLIP --live` without --loop: the vision process finishes its clip, exits 0, is not restarted,
  and the run exits 0;
* SIGKILL of the vision child: normal again <= 3 s after the kill (a standby process takes over and restores
  the driver's calibration); SIGSTOP for 3 s: normal again <= 4 s after the SIGCONT;
* a standalone `hmvfas control` with no vision: says on stderr that it waits, and `started_without_vision`.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from bridge import keys
from bridge.auth import load_credentials
from bridge.schema import encode_driver_state
from bridge.zsession import ZenohSettings, free_tcp_port, open_session, wait_for_tcp
from dms.types import DriverState
from tests.test_bridge_processes import ModeWatch

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"
SHORT_CLIP = ROOT / "sample_videos" / "bbaf2n.mpg"
FORGED_R_S = 0.137


class Run:
    """``hmvfas run`` with the given credentials file, its merged output read line by line on a thread."""

    def __init__(self, tmp_path: Path, clip: Path, *extra: str, loop: bool = True) -> None:
        self.port = free_tcp_port()
        self.creds = tmp_path / "creds"
        init = [sys.executable, "-m", "bridge.cli", "auth", "init", "--out", str(self.creds)]
        subprocess.run(init, cwd=ROOT, check=True)
        argv = [sys.executable, "-m", "bridge.cli", "run", str(clip), "--live", *(["--loop"] if loop else [])]
        argv += ["--port", str(self.port), "--out", str(tmp_path / "o"), "--auth", str(self.creds)]
        argv += ["--rt-priority", "0", *extra]
        self.out = tmp_path / "o"
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.lines.append((time.time(), raw.decode(errors="replace").rstrip("\n")))

    def wait_line(self, pattern: str, timeout_s: float, after: int = 0) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for _, line in self.lines[after:]:
                m = re.search(pattern, line)
                if m:
                    return m
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s:\n{self.text()[-3000:]}")

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def finish(self, timeout_s: float = 60) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=10)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


def _vision_pids(parent: int) -> dict[int, bool]:
    """The run's live vision children: pid -> started as a standby."""
    found: dict[int, bool] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if state != "Z" and b"vision" in argv and b"--exit-with-parent" in argv and str(parent).encode() in argv:
            found[int(d.name)] = b"--standby-fd" in argv
    return found


class Forger:
    """A peer with the run's credentials: publishes under the real vision's source_id, seq ratcheted ahead."""

    def __init__(self, port: int, creds: Path, source_id: str) -> None:
        self.session = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",), auth=load_credentials(creds)))
        self.pub = self.session.declare_publisher(keys.driver_state("ego"))
        self.source_id = source_id
        self.seq = 0
        self.sent = 0

    def send(self, real_seq_estimate: int) -> None:
        self.seq = max(self.seq, real_seq_estimate) + 100
        now = time.time()
        state = DriverState(
            sequence=self.seq,
            source_timestamp_s=self.sent / 50,
            wall_time_s=now,
            face_present=True,
            reaction_time_s=FORGED_R_S,
            confidence=1.0,
            unknown_reason=None,
            features={"perclos": 0.0},
        )
        self.pub.put(encode_driver_state(state, "ego", now, seq=self.seq, source_id=self.source_id))
        self.sent += 1

    def close(self) -> None:
        self.pub.undeclare()
        self.session.close()


def _normal_fraction(modes: list[tuple[float, str]], t0: float, t1: float) -> float:
    """Fraction of [t0, t1] in mode normal, from the (time, mode) changes."""
    total = 0.0
    for (ta, m), (tb, _) in zip(modes, [*modes[1:], (t1, "")], strict=True):
        a, b = max(ta, t0), min(tb, t1)
        if m == "normal" and b > a:
            total += b - a
    return total / (t1 - t0)


def _first_normal_after(modes: list[tuple[float, str]], t: float) -> float:
    return next(tm for tm, m in modes if tm >= t and m == "normal")


@pytest.mark.timeout(300)
def test_a_credentialed_ratchet_forger_never_locks_the_controller_out(tmp_path: Path) -> None:
    # a clip the driver's face never leaves (grid_joined_covered.mp4 has covered stretches: fail-safe by design)
    run = Run(tmp_path, SHORT_CLIP, "--duration", "200")
    forger: Forger | None = None
    watch: ModeWatch | None = None
    try:
        assert wait_for_tcp("127.0.0.1", run.port, 60), "controller never listened"
        watch = ModeWatch(run.port, run.creds)
        source_id = run.wait_line(r"as source_id (\w+)", 120).group(1)
        t_first = watch.wait_mode("normal", 120)
        time.sleep(2.0)
        forger = Forger(run.port, run.creds, source_id)
        time.sleep(0.3)  # the forger's link is up
        # the real vision publishes well under 50 estimates a second: seq <= 50 x time since its start
        t_attack = time.time()
        while time.time() < t_attack + 6.0:
            forger.send(int(50 * (time.time() - t_first)) + 50)
            time.sleep(0.02)
        t_stop = time.time()
        forger.close()
        forger = None
        time.sleep(11.0)
        modes = list(watch.modes)
        run.proc.send_signal(signal.SIGINT)
        assert run.finish() == 130, run.text()[-3000:]
    finally:
        if forger is not None:
            forger.close()
        if watch is not None:
            watch.close()
        run.kill()
    back = _first_normal_after(modes, t_stop)
    assert back - t_stop <= 2.0, (back - t_stop, modes)
    s = json.loads((run.out / "control" / "summary.json").read_text())
    assert _normal_fraction(modes, t_stop, t_stop + 10.0) >= 0.9, (modes, s["transitions"])
    rx = s["receive"]
    assert rx["source_conflicts"] >= 1 and rx["source_conflict"] > 0 and rx["source_id"] == source_id, rx
    conflict = [t for t in s["transitions"] if (t["reason"] or "").startswith("source conflict")]
    assert conflict and t_attack <= conflict[0]["wall_time_s"] <= t_attack + 0.5, (t_attack, s["transitions"])
    with (run.out / "control" / "control_trace.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    detected = conflict[0]["wall_time_s"]
    forged_after = [r for r in rows if r["reaction_time_s"] and float(r["reaction_time_s"]) == FORGED_R_S]
    assert not [r for r in forged_after if float(r["wall_time_s"]) >= detected], forged_after[:3]
    assert "source conflict over" in run.text() and "Traceback" not in run.text()
    print(
        f"forger: detection {detected - t_attack:.3f} s after its first message, forged R used in "
        f"{len(forged_after)} steps, normal {back - t_stop:.2f} s after it stopped and "
        f"{100 * _normal_fraction(modes, t_stop, t_stop + 10.0):.1f} % of the next 10 s"
    )


@pytest.mark.timeout(240)
def test_end_of_file_is_not_a_hang(tmp_path: Path) -> None:
    """The clip ends (no --loop) long before the scenario: the vision process exits 0 and is not restarted."""
    run = Run(tmp_path, SHORT_CLIP, "--duration", "10", loop=False)
    try:
        rc = run.finish(200)
    finally:
        run.kill()
    text = run.text()
    assert rc == 0, text[-3000:]
    summary = json.loads((run.out / "summary.json").read_text())
    assert summary["vision_restarts"] == 0 and summary["restarts"] == [] and summary["exit_status"] == 0, summary
    assert summary["vision_processes"] == 1 and summary["stopped_by"] == "controller_finished"
    assert "hung" not in text and "the vision process ended (its source is finished)" in text
    vision = json.loads((run.out / "vision" / "summary.json").read_text())
    assert vision["complete"] is True, vision
    assert "interrupted" not in text.replace("(interrupted)", ""), text[-2000:]


@pytest.mark.timeout(300)
def test_kill_and_stop_of_the_vision_child_recover_within_seconds(tmp_path: Path) -> None:
    run = Run(tmp_path, CLIP, "--duration", "300")
    watch: ModeWatch | None = None
    timings: dict[str, float] = {}
    try:
        assert wait_for_tcp("127.0.0.1", run.port, 60), "controller never listened"
        watch = ModeWatch(run.port, run.creds)
        watch.wait_mode("normal", 120)
        for k, what in enumerate(("SIGKILL", "SIGSTOP")):
            deadline = time.monotonic() + 120
            while run.text().count("standby: ready to take over") <= k:  # models loaded, waiting
                assert time.monotonic() < deadline, run.text()[-3000:]
                time.sleep(0.1)
            watch.wait_mode("normal", 30)
            active = [pid for pid in _vision_pids(run.proc.pid) if pid == _active_pid(run)]
            assert len(active) == 1, (active, _vision_pids(run.proc.pid), run.text()[-2000:])
            n_lines = len(run.lines)
            t_fault = time.time()
            if what == "SIGKILL":
                os.kill(active[0], signal.SIGKILL)
                t_ref = t_fault  # recovery counted from the kill
            else:
                os.kill(active[0], signal.SIGSTOP)
                time.sleep(3.0)
                t_ref = time.time()  # ... from the SIGCONT
                try:
                    os.kill(active[0], signal.SIGCONT)
                except ProcessLookupError:  # killed as hung (after 2 s) and reaped by then
                    pass
            run.wait_line("takes over", 30, after=n_lines)
            t_failsafe = _wait_mode_after(watch, "failsafe", t_fault, 10)
            back = _wait_mode_after(watch, "normal", t_failsafe, 30)
            timings[what] = back - t_ref
            timings[what + " from the fault"] = back - t_fault
        run.proc.send_signal(signal.SIGINT)
        assert run.finish() == 130, run.text()[-3000:]
    finally:
        if watch is not None:
            watch.close()
        run.kill()
    print(f"recovery: {timings}")
    text = run.text()
    assert timings["SIGKILL"] <= 3.0 and timings["SIGSTOP"] <= 4.0, (timings, text[-3000:])
    summary = json.loads((run.out / "summary.json").read_text())
    assert [r["reason"] for r in summary["restarts"]] == [
        "killed by SIGKILL",
        "hung (no estimate for more than 2 s; killed)",
    ], (summary, text[-3000:])
    assert [r["delay_s"] for r in summary["restarts"]] == [0.0, 1.0], summary  # immediate, then the backoff
    assert all(r["standby"] for r in summary["restarts"]), (summary, text[-3000:])
    assert text.count("driver calibration restored") == 2 and "Traceback" not in text, text[-3000:]


def _active_pid(run: Run) -> int:
    """The running vision process: the last one announced as taking over, else the first one started."""
    for _, line in reversed(run.lines):
        m = re.search(r"standby vision process \(pid (\d+)\) takes over", line) or re.search(
            r"vision process started \(pid (\d+)\)", line
        )
        if m:
            return int(m.group(1))
    pids = [pid for pid, standby in _vision_pids(run.proc.pid).items() if not standby]
    assert len(pids) == 1, pids
    return pids[0]


def _wait_mode_after(watch: ModeWatch, mode: str, t: float, timeout_s: float) -> float:
    """When the controller next changed to ``mode`` at or after ``t`` (time.time())."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with watch._lock:
            changes = list(watch.modes)
        after = [tm for tm, m in changes if tm >= t and m == mode]
        if after:
            return after[0]
        time.sleep(0.02)
    raise AssertionError(f"no change to {mode} within {timeout_s} s: {watch.modes}")


@pytest.mark.timeout(120)
def test_standalone_control_says_it_waits_and_started_without_vision(tmp_path: Path) -> None:
    port = free_tcp_port()
    argv = [sys.executable, "-m", "bridge.cli", "control", "--listen", f"tcp/127.0.0.1:{port}"]
    argv += ["--duration", "0.5", "--wait-for-vision", "6", "--out", str(tmp_path / "c"), "--rt-priority", "0"]
    p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "waiting for vision (5 s of at most 6 s): nothing heard from it" in p.stderr, p.stderr
    assert "starting without vision" in p.stderr
    s: dict[str, Any] = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["started_without_vision"] is True and s["waited_for_vision_s"] >= 6.0
    assert s["mode_steps"] == {"failsafe": 50}


@pytest.mark.timeout(120)
def test_controller_rejects_impossible_timestamps_by_reason(tmp_path: Path) -> None:
    """Negative and far-future wall_time_s / source_timestamp_s from a peer on the bus: none is used, each is
    counted by its reason in the controller's receive statistics."""
    port = free_tcp_port()
    argv = [sys.executable, "-m", "bridge.cli", "control", "--listen", f"tcp/127.0.0.1:{port}", "--rt-priority", "0"]
    argv += ["--duration", "0.5", "--wait-for-vision", "4", "--out", str(tmp_path / "c")]
    ctrl = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peer = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 60)
        peer = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
        pub = peer.declare_publisher(keys.driver_state("ego"))
        time.sleep(0.5)
        bad = [("wall_time_s", -5.0), ("wall_time_s", 4e9), ("source_timestamp_s", -1e9), ("source_timestamp_s", 1e15)]
        for k in range(40):
            now = time.time()
            good = DriverState(
                sequence=k,
                source_timestamp_s=1.0,
                wall_time_s=now,
                face_present=True,
                reaction_time_s=1.2,
                confidence=1.0,
                unknown_reason=None,
            )
            obj = json.loads(encode_driver_state(good, "ego", now, seq=k, source_id="timestamps"))
            field, value = bad[k % 4]
            obj[field] = value
            pub.put(json.dumps(obj).encode())
            time.sleep(0.02)
        _, err = ctrl.communicate(timeout=60)
    finally:
        if peer is not None:
            peer.close()
        if ctrl.poll() is None:
            ctrl.kill()
            ctrl.wait(timeout=10)
    assert ctrl.returncode == 0, err.decode(errors="replace")[-2000:]
    rx = json.loads((tmp_path / "c" / "summary.json").read_text())["receive"]
    # -5 and the two source timestamps fail their ranges; 4e9 (year 2096) is outside the 10 s clock window
    assert rx["rejected_by_reason"] == {"out_of_range": 30, "clock_window": 10} and rx["accepted"] == 0, rx
