"""Credentials files and the open-session rule (bridge.auth), through the API and the CLI: one line and exit 2
for every bad file or endpoint; the per-run credentials of ``hmvfas run`` removed after a child's failure and
after SIGTERM. Nothing here dials a non-loopback address (the refusals happen before any session is opened)."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bridge.auth import is_loopback_endpoint, load_credentials, run_credentials, write_credentials
from bridge.errors import BridgeError
from bridge.zsession import free_tcp_port, wait_for_tcp

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"
HMVFAS = [sys.executable, "-m", "bridge.cli"]
GOOD_PASSWORD = "A" * 16
SHORT = {"control": ["--duration", "0.1"], "vision": ["--max-frames", "1"], "run": ["--duration", "0.1"]}


def _cli(*argv: str, env: dict[str, str] | None = None, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*HMVFAS, *argv], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def _one_line_error(p: subprocess.CompletedProcess[str], command: str) -> str:
    assert p.returncode == 2, p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith(f"hmvfas {command}: error: "), p.stderr[-2000:]
    return last


def test_auth_init_writes_a_private_file_that_loads(tmp_path: Path) -> None:
    path = tmp_path / "bus.auth"
    p = _cli("auth", "init", "--out", str(path), "--user", "car-7")
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    user, _, password = path.read_text().strip().partition(":")
    assert user == "car-7" and len(password) >= 40  # 32 random bytes, URL-safe base64
    creds = load_credentials(path)
    assert (creds.user, creds.password, creds.dictionary_path) == ("car-7", password, path.resolve())
    assert password not in repr(creds)
    assert _cli("auth", "init", "--out", str(path)).returncode == 2  # never overwritten silently
    assert path.read_text().startswith("car-7:")
    assert _cli("auth", "init", "--out", str(path), "--force").returncode == 0
    assert path.read_text().startswith("hmvfas:") and stat.S_IMODE(path.stat().st_mode) == 0o600
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    assert _cli("auth", "init", "--out", str(blocked / "x")).returncode == 2  # a file where a folder should be


def test_auth_init_creates_missing_folders_private(tmp_path: Path) -> None:
    """The README's quick path on a fresh account: ~/.config/hmvfas does not exist yet."""
    home = tmp_path / "home"
    home.mkdir(mode=0o755)
    env = {**os.environ, "HOME": str(home)}
    out = home / ".config" / "hmvfas" / "bus.auth"
    p = subprocess.run(
        [*HMVFAS, "auth", "init", "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60,
        env={**env, "PYTHONPATH": str(ROOT)},
    )
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and load_credentials(out).user == "hmvfas"
    for folder in (home / ".config", home / ".config" / "hmvfas"):  # both created, both private
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    assert stat.S_IMODE(home.stat().st_mode) == 0o755  # an existing folder is left alone


@pytest.mark.parametrize(
    ("content", "mode", "message"),
    [
        (f"hmvfas:{GOOD_PASSWORD}\n", 0o644, "has mode 0644"),
        (f"hmvfas:{GOOD_PASSWORD}\n", 0o640, "has mode 0640"),
        ("", 0o600, "is empty"),
        ("hmvfas-no-colon\n", 0o600, "line 1: expected USER:PASSWORD"),
        ("hmvfas:short\n", 0o600, "line 1: expected USER:PASSWORD"),
        (f"bad user:{GOOD_PASSWORD}\n", 0o600, "line 1: expected USER:PASSWORD"),
        (f"ok:{GOOD_PASSWORD}\nx:{GOOD_PASSWORD} y\n", 0o600, "line 2: expected USER:PASSWORD"),
    ],
)
def test_bad_credentials_files_are_refused(tmp_path: Path, content: str, mode: int, message: str) -> None:
    path = tmp_path / "c.auth"
    path.write_text(content)
    path.chmod(mode)
    with pytest.raises(BridgeError, match=message):
        load_credentials(path)


def test_binary_missing_and_folder_credentials_are_refused(tmp_path: Path) -> None:
    binary = tmp_path / "b.auth"
    binary.write_bytes(b"\xff\xfe:\x00\x01")
    binary.chmod(0o600)
    with pytest.raises(BridgeError, match="not ASCII"):
        load_credentials(binary)
    with pytest.raises(BridgeError, match="not found"):
        load_credentials(tmp_path / "missing")
    with pytest.raises(BridgeError, match="not a regular file"):
        load_credentials(tmp_path)


def test_write_credentials_never_follows_a_symlink(tmp_path: Path) -> None:
    target = tmp_path / "elsewhere"
    target.write_text("keep\n")
    (tmp_path / "link").symlink_to(target)
    with pytest.raises(BridgeError):
        write_credentials(tmp_path / "link", "hmvfas", GOOD_PASSWORD, overwrite=True)
    assert target.read_text() == "keep\n"


def test_run_credentials_are_private_and_removed(tmp_path: Path) -> None:
    os.environ["XDG_RUNTIME_DIR"] = str(tmp_path)
    try:
        with run_credentials() as creds:
            folder = creds.dictionary_path.parent
            assert folder.parent == tmp_path
            assert stat.S_IMODE(folder.stat().st_mode) == 0o700
            assert stat.S_IMODE(creds.dictionary_path.stat().st_mode) == 0o600
            assert load_credentials(creds.dictionary_path) == creds
        assert not folder.exists()
        with pytest.raises(RuntimeError), run_credentials() as creds:
            folder = creds.dictionary_path.parent
            raise RuntimeError("a crash inside the run")
        assert not folder.exists()
    finally:
        del os.environ["XDG_RUNTIME_DIR"]


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:1", True),
        ("tcp/[::1]:7447", True),
        ("tls/localhost:7447", True),
        ("unixsock-stream//tmp/z.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:0", False),
        ("tcp/192.168.1.10:7447", False),
        ("tls/car.example:7447", False),
        ("udp/10.0.0.1:7447#iface=eth0", False),
    ],
)
def test_loopback_endpoints(endpoint: str, loopback: bool) -> None:
    assert is_loopback_endpoint(endpoint) is loopback


@pytest.mark.parametrize(
    "argv",
    [
        ["control", "--listen", "tcp/0.0.0.0:7447"],
        ["control", "--connect", "tcp/192.0.2.1:7447"],
        ["vision", str(CLIP), "--connect", "tcp/192.0.2.1:7447"],
    ],
)
def test_unauthenticated_non_loopback_is_refused(argv: list[str], tmp_path: Path) -> None:
    last = _one_line_error(_cli(*argv, *SHORT[argv[0]], "--out", str(tmp_path / "o")), argv[0])
    assert "refusing an unauthenticated Zenoh session" in last and "--insecure" in last


@pytest.mark.parametrize("command", ["control", "vision", "run"])
def test_bad_credentials_are_one_line_errors(command: str, tmp_path: Path) -> None:
    loose = tmp_path / "loose.auth"
    loose.write_text(f"hmvfas:{GOOD_PASSWORD}\n")
    loose.chmod(0o644)
    source = [] if command == "control" else [str(CLIP)]
    for path, message in ((loose, "has mode 0644"), (tmp_path / "missing.auth", "not found")):
        p = _cli(command, *source, "--auth", str(path), *SHORT[command], "--out", str(tmp_path / "o"))
        assert message in _one_line_error(p, command)


def test_open_loopback_session_says_so_in_one_line(tmp_path: Path) -> None:
    port = free_tcp_port()
    p = _cli("control", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "0.05", "--wait-for-vision", "0",
             "--rt-priority", "0", "--out", str(tmp_path / "o"))  # fmt: skip
    assert p.returncode == 0, p.stderr
    warnings = [line for line in p.stderr.splitlines() if "unauthenticated" in line]
    assert warnings == [
        "hmvfas control: warning: unauthenticated Zenoh session on loopback, open: any process that reaches it can "
        "publish and read driver state (use --auth PATH)"
    ]
    creds = tmp_path / "c.auth"
    assert _cli("auth", "init", "--out", str(creds)).returncode == 0
    p = _cli("control", "--listen", f"tcp/127.0.0.1:{port}", "--auth", str(creds), "--duration", "0.05",
             "--wait-for-vision", "0", "--rt-priority", "0", "--out", str(tmp_path / "o2"))  # fmt: skip
    assert p.returncode == 0 and "unauthenticated" not in p.stderr, p.stderr


def _runtime_env(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    runtime = tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    return runtime, {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}


def test_run_removes_its_credentials_after_a_child_failed(tmp_path: Path) -> None:
    clip = tmp_path / "broken.mp4"
    clip.write_bytes(b"not a video at all")
    runtime, env = _runtime_env(tmp_path)
    p = _cli("run", str(clip), "--out", str(tmp_path / "o"), env=env, timeout=120)
    assert "the vision process failed" in _one_line_error(p, "run")
    assert list(runtime.iterdir()) == []


@pytest.mark.timeout(120)
def test_run_removes_its_credentials_on_sigterm(tmp_path: Path) -> None:
    runtime, env = _runtime_env(tmp_path)
    port = free_tcp_port()
    proc = subprocess.Popen(
        [*HMVFAS, "run", str(CLIP), "--live", "--loop", "--port", str(port), "--out", str(tmp_path / "o")],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            lines.append(raw.decode(errors="replace"))
            if "hmvfas vision: pipeline ready" in lines[-1]:
                ready.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "the controller never listened"
        # the credentials folder and the run's private folder (the driver snapshot), both removed at the end
        assert sorted(d.name.split("-")[1] for d in runtime.iterdir()) == ["auth", "run"]
        # both children past start-up (a signal inside a child's interpreter start-up is not what this tests)
        assert ready.wait(90), "".join(lines)[-2000:]
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        reader.join(timeout=10)
        out = "".join(lines).encode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = out.decode(errors="replace")
    assert proc.returncode == 143, text[-2000:]
    assert "hmvfas run: terminated (SIGTERM): both processes stopped" in text
    assert "Traceback" not in text
    assert list(runtime.iterdir()) == []
    assert not wait_for_tcp("127.0.0.1", port, 0.3)  # the controller is gone too
