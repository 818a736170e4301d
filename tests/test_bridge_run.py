"""`hmvfas run` on the bundled clip: both processes come up peer to peer on loopback and the controller
reaches normal mode on real estimates; Ctrl-C (SIGINT to the parent) stops both children cleanly, leaving
complete-but-interrupted outputs and no process behind."""

from __future__ import annotations

import json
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
def test_run_reaches_normal_and_ctrl_c_stops_both(tmp_path: Path) -> None:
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
        assert len(_children_of(proc.pid)) == 2
        time.sleep(1.0)
        t_int = time.monotonic()
        proc.send_signal(signal.SIGINT)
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
    assert proc.returncode == 130, text[-3000:]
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
    assert "hmvfas run: stopping both processes" in text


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
