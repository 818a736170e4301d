"""Every long-running command ends with 130 on SIGINT (Ctrl-C) and 143 on SIGTERM, with no traceback; ``vision``,
``dms --live`` and ``control`` show their one-line status on a terminal (a pty here) and stay quiet on a pipe;
``vision`` warns when no controller matches its publisher and does not claim success when none ever did.
(``hmvfas run``: tests/test_bridge_run.py.)"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bridge.zsession import free_tcp_port, wait_for_tcp

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"
HMVFAS = [sys.executable, "-m", "bridge.cli"]
pytestmark = pytest.mark.timeout(120)


class OnTerminal:
    """A command whose stderr is a pseudo-terminal (stdout a pipe); collects what it writes to both."""

    def __init__(self, *argv: str) -> None:
        master, slave = pty.openpty()
        self.proc = subprocess.Popen(
            [*HMVFAS, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL
        )
        os.close(slave)
        self._master = master
        self._chunks: list[bytes] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self._master, 4096)
            except OSError:  # EIO: the child closed the terminal
                return
            if not data:
                return
            with self._lock:
                self._chunks.append(data)

    def text(self) -> str:
        with self._lock:
            return b"".join(self._chunks).decode(errors="replace")

    def wait_for(self, needle: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.text():
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{needle!r} never appeared: {self.text()[-2000:]!r}")

    def stop(self, sig: signal.Signals, timeout_s: float = 60) -> tuple[int, str, str]:
        self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=timeout_s)
        self._reader.join(timeout=5)
        os.close(self._master)
        return self.proc.returncode, out.decode(errors="replace"), self.text()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


SIGNALS = [signal.SIGINT, signal.SIGTERM]


def _expected(sig: signal.Signals) -> int:
    return 130 if sig == signal.SIGINT else 143


@pytest.mark.parametrize("sig", SIGNALS)
def test_vision_status_line_signal_and_no_controller_warning(sig: signal.Signals) -> None:
    port = free_tcp_port()  # nothing listens there
    t = OnTerminal("vision", str(CLIP), "--live", "--loop", "--connect", f"tcp/127.0.0.1:{port}")
    try:
        t.wait_for("| controller NO | peers 0", 60)  # the status line: frame, fps, R, state, match, peers
        t.wait_for("no controller subscribes to hmvfas/ego/driver/state", 10)
        rc, _, err = t.stop(sig)
    finally:
        t.kill()
    assert rc == _expected(sig), err[-2000:]
    assert "Traceback" not in err
    assert f"dials tcp/127.0.0.1:{port}" in err  # the real endpoints
    assert "fps | R " in err and "\x1b[K" in err


@pytest.mark.parametrize("sig", SIGNALS)
def test_dms_live_status_line_and_signal(sig: signal.Signals, tmp_path: Path) -> None:
    t = OnTerminal("dms", str(CLIP), "--live", "--loop", "--out", str(tmp_path))
    try:
        t.wait_for("hmvfas dms: frame ", 60)
        rc, _, err = t.stop(sig)
    finally:
        t.kill()
    assert rc == _expected(sig), err[-2000:]
    assert "Traceback" not in err and " fps | R " in err
    assert json.loads((tmp_path / "summary.json").read_text())["stopped_by"] == sig.name


@pytest.mark.parametrize("sig", SIGNALS)
def test_control_status_line_signal_and_stopped_by(sig: signal.Signals, tmp_path: Path) -> None:
    port = free_tcp_port()
    t = OnTerminal(
        "control", "--listen", f"tcp/127.0.0.1:{port}", "--wait-for-vision", "0", "--duration", "60",
        "--out", str(tmp_path),
    )  # fmt: skip
    try:
        t.wait_for("hmvfas control: t ", 60)  # e.g. "t 1.5/60 s | failsafe (...) | R - | ... | vision GONE"
        rc, out, err = t.stop(sig)
    finally:
        t.kill()
    assert rc == _expected(sig), err[-2000:]
    assert "Traceback" not in err
    assert "| vision GONE | peers 0 | misses " in err
    assert f"session listens on tcp/127.0.0.1:{port}" in err  # not "(config)"
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["interrupted"] is True and s["stopped_by"] == sig.name


@pytest.mark.parametrize("sig", SIGNALS)
def test_router_signal(sig: signal.Signals) -> None:
    port = free_tcp_port()
    p = subprocess.Popen(
        [*HMVFAS, "router", "--listen", f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        assert wait_for_tcp("127.0.0.1", port, 30)
        p.send_signal(sig)
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    text = out.decode(errors="replace")
    assert p.returncode == _expected(sig), text
    assert f"hmvfas router: stopped ({sig.name})" in text and "Traceback" not in text


def test_router_refuses_an_open_network_endpoint_and_takes_credentials(tmp_path: Path) -> None:
    p = subprocess.run(
        [*HMVFAS, "router", "--listen", "tcp/0.0.0.0:1"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2
    assert (
        p.stderr.strip()
        .splitlines()[-1]
        .startswith("hmvfas router: error: refusing an unauthenticated Zenoh session on tcp/0.0.0.0:1")
    )
    creds = tmp_path / "creds"
    subprocess.run([*HMVFAS, "auth", "init", "--out", str(creds)], cwd=ROOT, check=True, capture_output=True)
    port = free_tcp_port()
    router = subprocess.Popen(
        [*HMVFAS, "router", "--listen", f"tcp/127.0.0.1:{port}", "--auth", str(creds)], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    out = tmp_path / "c"
    try:
        assert wait_for_tcp("127.0.0.1", port, 30)
        common = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--auth", str(creds)]
        ctrl = subprocess.Popen(
            [*HMVFAS, "control", *common, "--duration", "3", "--wait-for-vision", "20", "--out", str(out)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        pub = subprocess.run(
            [sys.executable, "-m", "tests.synthetic_vision", *common, "--rate", "30", "--count", "60"],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert pub.returncode == 0 and "matched=True" in pub.stdout, pub.stderr[-2000:]
        assert ctrl.wait(timeout=60) == 0
    finally:
        router.kill()
        router.wait(timeout=10)
    s = json.loads((out / "summary.json").read_text())
    assert s["receive"]["accepted"] >= 50  # relayed by the authenticated router


def test_vision_with_nothing_listening_does_not_claim_success() -> None:
    p = subprocess.run(
        [*HMVFAS, "vision", str(CLIP), "--connect", "tcp/127.0.0.1:1", "--max-frames", "30"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert p.returncode == 1, p.stderr[-2000:]
    assert "none of the 30 estimates had a subscriber" in p.stderr.strip().splitlines()[-1]
    assert "\x1b[K" not in p.stderr and "\r" not in p.stderr  # not a terminal: no status line


def test_vision_warns_when_its_controller_disappears(tmp_path: Path) -> None:
    port = free_tcp_port()
    ctrl = subprocess.Popen(
        [*HMVFAS, "control", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "2", "--wait-for-vision", "30",
         "--out", str(tmp_path)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    lines: list[str] = []
    vision: subprocess.Popen[str] | None = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 30)
        vision = subprocess.Popen(
            [*HMVFAS, "vision", str(CLIP), "--live", "--loop", "--connect", f"tcp/127.0.0.1:{port}"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        gone = threading.Event()

        def read() -> None:
            assert vision is not None and vision.stderr is not None
            for line in vision.stderr:
                lines.append(line)
                if "no controller subscribes to hmvfas/ego/driver/state any more" in line:
                    gone.set()

        threading.Thread(target=read, daemon=True).start()
        assert ctrl.wait(timeout=60) == 0  # the controller ran its 2 s and left
        assert gone.wait(20), "".join(lines)[-2000:]
        vision.send_signal(signal.SIGTERM)
        assert vision.wait(timeout=30) == 143
    finally:
        for p in (ctrl, vision):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    text = "".join(lines)
    assert "a controller subscribes to hmvfas/ego/driver/state" in text
    assert text.index("a controller subscribes") < text.index("any more")


@pytest.mark.parametrize("sig", SIGNALS)
def test_dms_batch_signal(sig: signal.Signals, tmp_path: Path) -> None:
    """A folder of videos: the stop signal ends the batch (videos in progress finish, the table is written)."""
    videos = tmp_path / "videos"
    videos.mkdir()
    for k in range(3):
        (videos / f"v{k}.mp4").symlink_to(CLIP)
    out = tmp_path / "out"
    p = subprocess.Popen(
        [*HMVFAS, "dms", str(videos), "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 90
        while not any(out.glob("v*/.frames.csv.work")) and time.monotonic() < deadline:  # the first video runs
            time.sleep(0.05)
        p.send_signal(sig)
        _, err = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    text = err.decode(errors="replace")
    assert p.returncode == _expected(sig), text[-2000:]
    assert "Traceback" not in text
    assert (out / "batch_summary.csv").is_file()
