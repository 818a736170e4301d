"""`hmvfas run` on the bundled clip: both processes come up peer to peer on loopback and the controller
reaches normal mode on real estimates; Ctrl-C (SIGINT to the parent) stops both children cleanly, leaving
complete-but-interrupted outputs and no process behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.zsession import free_tcp_port, wait_for_tcp
from tests.test_bridge_processes import ModeWatch

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"


def _children_of(pid: int) -> list[int]:
    """Live processes started with ``--exit-with-parent pid`` (the run's children), from /proc."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if state != "Z" and b"--exit-with-parent" in argv and str(pid).encode() in argv:
            found.append(int(d.name))
    return found


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_reaches_normal_and_ctrl_c_stops_both(sig: signal.Signals, tmp_path: Path) -> None:
    """Ctrl-C (SIGINT) or SIGTERM to the parent: both children get the same signal and say so in their summaries."""
    port = free_tcp_port()
    creds = tmp_path / "creds"  # the run authenticates; the test's watcher needs the same credentials
    subprocess.run([sys.executable, "-m", "bridge.cli", "auth", "init", "--out", str(creds)], cwd=ROOT, check=True)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.cli",
            "run",
            str(CLIP),
            "--live",
            "--loop",
            "--duration",
            "100",
            "--port",
            str(port),
            "--out",
            str(tmp_path),
            "--auth",
            str(creds),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    watch: ModeWatch | None = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "controller never listened"
        watch = ModeWatch(port, creds)
        watch.wait_mode("normal", 120)  # model load + calibration of the driver monitor
        assert len(_children_of(proc.pid)) in (2, 3)  # controller, vision and (once it publishes) a standby
        time.sleep(1.0)
        t_int = time.monotonic()
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
        stop_s = time.monotonic() - t_int
    finally:
        if watch is not None:
            watch.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for pid in _children_of(proc.pid):  # never leave a child behind, even on failure
            subprocess.run(["kill", "-9", str(pid)], check=False)
    text = out.decode(errors="replace")
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), text[-3000:]
    assert stop_s < 10.0, stop_s
    assert _children_of(proc.pid) == []
    assert not wait_for_tcp("127.0.0.1", port, 0.3)  # the controller's listener is gone
    s = json.loads((tmp_path / "control" / "summary.json").read_text())
    assert s["interrupted"] is True and 0 < s["steps"] < 10000 and s["collision"] is False
    assert s["receive"]["accepted"] > 0 and s["receive"]["lost"] == 0
    frames = (tmp_path / "vision" / "frames.csv").read_text().splitlines()
    assert len(frames) > 10
    vs = json.loads((tmp_path / "vision" / "summary.json").read_text())
    assert vs["complete"] is False
    assert s["stopped_by"] == vs["stopped_by"] == sig.name  # both summaries say how they were stopped
    assert json.loads((tmp_path / "summary.json").read_text())["stopped_by"] == sig.name
    assert f"hmvfas run: stopping both processes ({sig.name})" in text
    assert "Traceback" not in text


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "no/such/clip.mp4"],
        ["vision", "no/such/clip.mp4"],
        ["control", "--connect", "not-an-endpoint", "--wait-for-vision", "0", "--duration", "0.1"],
        ["control", "--bridge-config", "no/such.toml"],
        ["control", "--vehicle", "a/b", "--duration", "0.1"],
        ["control", "--scenario", "nope", "--duration", "0.1"],
    ],
)
def test_bad_input_is_one_line_error(argv: list[str], tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "bridge.cli", *argv, *(["--out", str(tmp_path / "o")])],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith(f"hmvfas {argv[0]}: error:"), p.stderr[-2000:]
    assert "Traceback" not in p.stderr


def test_run_stops_both_when_vision_fails(tmp_path: Path) -> None:
    clip = tmp_path / "broken.mp4"
    clip.write_bytes(b"not a video at all")
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "run", str(clip), "--out", str(tmp_path / "o")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    assert p.stderr.strip().splitlines()[-1] == (
        "hmvfas run: error: the vision process failed (status 2); both processes stopped"
    )
    assert time.monotonic() - t0 < 60  # not the 180 s start-up wait
    s = json.loads((tmp_path / "o" / "control" / "summary.json").read_text())
    assert s["interrupted"] is True and s["steps"] == 0


def _run(tmp_path: Path, port: int, creds: Path, *extra: str) -> subprocess.Popen[bytes]:
    subprocess.run([sys.executable, "-m", "bridge.cli", "auth", "init", "--out", str(creds)], cwd=ROOT, check=True)
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.cli",
            "run",
            str(CLIP),
            "--live",
            "--loop",
            "--port",
            str(port),
            "--out",
            str(tmp_path / "o"),
            "--auth",
            str(creds),
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def _child(parent: int, role: bytes, *, not_in: tuple[int, ...] = (), timeout_s: float = 30.0) -> int:
    """The pid of the run's child started as ``hmvfas ROLE`` (waits for one whose pid is not in ``not_in``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in _children_of(parent):
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if role in argv and pid not in not_in:
                return pid
        time.sleep(0.05)
    raise AssertionError(f"no {role!r} child of {parent} besides {not_in}")


def _cleanup(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)
    for pid in _children_of(proc.pid):
        subprocess.run(["kill", "-9", str(pid)], check=False)


@pytest.mark.timeout(240)
def test_run_restarts_a_killed_and_a_hung_vision_process(tmp_path: Path) -> None:
    """SIGKILL, then SIGSTOP of the vision child: each time the controller goes to fail-safe and stays there
    until the restarted vision process (a new source) publishes, then returns to normal; each restart is one
    line and counted in OUT/summary.json."""
    port = free_tcp_port()
    bcfg = tmp_path / "bridge.toml"  # short limits keep the test short; the defaults are 2 s and 1 s
    # (the cold restarts of a run without a standby; tests/test_bridge_recovery.py has the standby's)
    bcfg.write_text("[run]\nvision_hang_limit_s = 1.5\nvision_restart_backoff_s = 0.5\nvision_standby = false\n")
    proc = _run(tmp_path, port, tmp_path / "creds", "--duration", "200", "--bridge-config", str(bcfg))
    watch: ModeWatch | None = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "controller never listened"
        watch = ModeWatch(port, tmp_path / "creds")
        watch.wait_mode("normal", 120)
        first = _child(proc.pid, b"vision")
        t_kill = time.time()
        os.kill(first, signal.SIGKILL)
        watch.wait_mode("failsafe", 5)
        second = _child(proc.pid, b"vision", not_in=(first,))
        watch.wait_mode("normal", 90)  # the restarted vision process, calibrated
        time.sleep(0.5)
        t_stop = time.time()
        os.kill(second, signal.SIGSTOP)  # hangs: no estimate, and its token goes with the lease
        _child(proc.pid, b"vision", not_in=(first, second))
        watch.wait_mode("normal", 90)
        modes = list(watch.modes)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if watch is not None:
            watch.close()
        _cleanup(proc)
    text = out.decode(errors="replace")
    assert proc.returncode == 130, text[-3000:]
    run = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert [r["reason"] for r in run["restarts"]] == [
        "killed by SIGKILL",
        "hung (no estimate for more than 1.5 s; killed)",
    ]
    assert run["vision_restarts"] == 2 and run["vision_processes"] == 3 and run["stopped_by"] == "SIGINT"
    assert [r["delay_s"] for r in run["restarts"]] == [0.0, 0.5]  # the first at once, then the backoff
    assert [r["standby"] for r in run["restarts"]] == [False, False]
    assert "hmvfas run: the vision process was killed by SIGKILL: restart 1 now" in text
    assert "hmvfas run: the vision process hung (no estimate for more than 1.5 s; killed): restart 2 in 0.5 s" in text
    # after each failure: fail-safe first, and no normal step before the new process was started
    for t_fail, restart in ((t_kill, run["restarts"][0]), (t_stop, run["restarts"][1])):
        after = [(t, m) for t, m in modes if t >= t_fail]
        assert after[0][1] == "failsafe", modes
        back = next(t for t, m in after if m == "normal")
        assert back >= restart["at_wall_s"] + restart["delay_s"], (modes, restart)
    s = json.loads((tmp_path / "o" / "control" / "summary.json").read_text())
    rx = s["receive"]
    assert rx["publisher_restarts"] == 2 and rx["sources_seen"] == 3 and rx["lost"] == 0
    assert "vision process not alive" in [t["reason"] for t in s["transitions"]]
    for folder in ("vision", "vision-restart-1", "vision-restart-2"):
        assert (tmp_path / "o" / folder / "frames.csv").is_file(), folder
    assert "Traceback" not in text


@pytest.mark.timeout(180)
def test_run_controller_killed_stops_vision_and_claims_no_outputs(tmp_path: Path) -> None:
    port = free_tcp_port()
    proc = _run(tmp_path, port, tmp_path / "creds", "--duration", "200")
    watch: ModeWatch | None = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "controller never listened"
        watch = ModeWatch(port, tmp_path / "creds")
        watch.wait_mode("normal", 120)
        os.kill(_child(proc.pid, b"control"), signal.SIGKILL)
        out, _ = proc.communicate(timeout=60)
    finally:
        if watch is not None:
            watch.close()
        _cleanup(proc)
    text = out.decode(errors="replace")
    assert proc.returncode == 1, text[-3000:]
    assert text.strip().splitlines()[-1] == (
        "hmvfas run: error: the controller process was killed by SIGKILL; the vision process was stopped"
    )
    assert "controller results in" not in text
    assert not (tmp_path / "o" / "control" / "summary.json").exists()
    assert _children_of(proc.pid) == []
    run = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert run["stopped_by"] == "controller_failed" and run["controller_results"] is None
    assert run["controller_status"] == -signal.SIGKILL


@pytest.mark.timeout(180)
def test_run_ends_when_vision_restarts_are_exhausted(tmp_path: Path) -> None:
    """With one restart allowed per minute, the second SIGKILL of the vision process ends the run: one line,
    exit status 1, both processes stopped."""
    port = free_tcp_port()
    bcfg = tmp_path / "bridge.toml"
    bcfg.write_text("[run]\nvision_restarts_per_minute = 1\nvision_restart_backoff_s = 0.2\nvision_standby = false\n")
    proc = _run(tmp_path, port, tmp_path / "creds", "--duration", "200", "--bridge-config", str(bcfg))
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "controller never listened"
        first = _child(proc.pid, b"vision", timeout_s=60)
        time.sleep(1.0)
        os.kill(first, signal.SIGKILL)
        second = _child(proc.pid, b"vision", not_in=(first,))
        time.sleep(1.0)
        os.kill(second, signal.SIGKILL)
        out, _ = proc.communicate(timeout=60)
    finally:
        _cleanup(proc)
    text = out.decode(errors="replace")
    assert proc.returncode == 1, text[-3000:]
    assert text.strip().splitlines()[-1] == (
        "hmvfas run: error: the vision process was killed by SIGKILL after 1 restarts within 60 s "
        "(vision_restarts_per_minute = 1): restarts exhausted, both processes stopped"
    )
    assert _children_of(proc.pid) == []
    run = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert run["stopped_by"] == "vision_restarts_exhausted" and run["vision_restarts"] == 1
    assert run["exit_status"] == 1 and run["vision_processes"] == 2
    s = json.loads((tmp_path / "o" / "control" / "summary.json").read_text())
    assert s["stopped_by"] == "SIGINT"  # the controller was stopped by the supervisor and wrote its results
