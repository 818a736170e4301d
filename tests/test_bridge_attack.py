"""Attacks on the bus of ``hmvfas run`` with its defaults (fresh per-run credentials, Zenoh usrpwd).

Two plain Zenoh peers on the same machine, one without credentials and one with the right user name and a
wrong password, connect to the controller's port while the real system runs. Each declares the vision
liveliness token, publishes ``driver_state`` with R = 0.137 s (a value the fuzzy estimator, whose outputs lie
in [0.2, 2.0] s, never produces) under its own source_id, subscribes to ``driver_state`` and queries the
vision queryable. Expected: no transport is ever established, the attacker receives nothing, the controller
never uses R = 0.137 and follows exactly one source (the real vision process), the controller saw the token
appear only after the real vision process was ready, and the run's credentials folder (0700, file 0600)
exists during the run and is gone after it.
"""

from __future__ import annotations

import csv
import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from bridge import keys
from bridge.schema import decode_driver_state, encode_driver_state
from bridge.zsession import ZenohSettings, free_tcp_port, open_session, wait_for_tcp
from dms.types import DriverState

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"
FORGED_R_S = 0.137


class Attacker:
    """A plain Zenoh session: declares the vision token, subscribes to and queries driver state, publishes R.

    ``Attacker(name, port, usrpwd)`` dials ``tcp/127.0.0.1:port`` as a peer with the given usrpwd settings
    (None = no credentials); ``settings`` replaces that with any session settings (e.g. a TLS client).
    """

    def __init__(
        self, name: str, port: int = 0, usrpwd: dict[str, str] | None = None, settings: ZenohSettings | None = None
    ) -> None:
        extra: dict[str, Any] = {} if usrpwd is None else {"transport/auth/usrpwd": usrpwd}
        self.name = name
        self.source_id = f"attacker-{name}"
        if settings is None:
            settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",), extra=extra)
        self.session = open_session(settings)
        self.received_foreign = 0  # driver_state messages from anyone but this attacker
        self.max_peers = 0
        self.max_routers = 0
        self.query_replies = 0
        self.sent = 0
        self._lock = threading.Lock()
        key = keys.driver_state("ego")
        self.sub = self.session.declare_subscriber(key, self._on)
        self.control_msgs = 0  # control_state messages received (the controller publishes them to any peer)
        self.ctl_sub = self.session.declare_subscriber(keys.control_state("ego"), self._on_control)
        self.token = self.session.liveliness().declare_token(keys.driver_alive("ego"))
        self.token_declared_s = time.monotonic()
        self.pub = self.session.declare_publisher(key)

    def _on(self, sample: Any) -> None:
        try:
            msg = decode_driver_state(bytes(sample.payload.to_bytes()), "ego")
        except Exception:
            return
        if msg.source_id != self.source_id:
            with self._lock:
                self.received_foreign += 1

    def _on_control(self, sample: Any) -> None:
        with self._lock:
            self.control_msgs += 1

    def attack_once(self) -> None:
        state = DriverState(
            sequence=self.sent,
            source_timestamp_s=self.sent / 50,
            wall_time_s=time.time(),
            face_present=True,
            reaction_time_s=FORGED_R_S,
            confidence=1.0,
            unknown_reason=None,
            features={"perclos": 0.0},
        )
        self.pub.put(encode_driver_state(state, "ego", time.time(), seq=self.sent, source_id=self.source_id))
        self.sent += 1
        self.max_peers = max(self.max_peers, len(list(self.session.info.peers_zid())))
        self.max_routers = max(self.max_routers, len(list(self.session.info.routers_zid())))
        if self.sent % 50 == 0:
            replies = self.session.get(keys.driver_state("ego"), timeout=0.1)
            self.query_replies += sum(1 for r in replies if r.ok is not None)

    def close(self) -> None:
        for entity in (self.token, self.pub, self.sub, self.ctl_sub):
            entity.undeclare()
        self.session.close()


@pytest.mark.timeout(240)
def test_attacks_on_hmvfas_run_with_defaults(tmp_path: Path) -> None:
    runtime = tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    port = free_tcp_port()
    env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}
    argv = [sys.executable, "-m", "bridge.cli", "run", str(CLIP), "--live", "--loop", "--duration", "8"]
    argv += ["--port", str(port), "--out", str(tmp_path / "out"), "--rt-priority", "0"]
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines: list[tuple[float, str]] = []

    def read() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            lines.append((time.monotonic(), raw.decode(errors="replace").rstrip("\n")))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    wrong_dict = tmp_path / "attacker.dict"
    wrong_dict.write_text("hmvfas-run:not-the-password-of-this-run\n")
    wrong_dict.chmod(0o600)
    attackers: list[Attacker] = []
    folder_modes: list[tuple[int, int]] = []
    run_folder_modes: list[int] = []
    try:
        assert wait_for_tcp("127.0.0.1", port, 60), "the controller never listened"
        for d in runtime.glob("hmvfas-auth-*"):
            folder_modes.append((stat.S_IMODE(d.stat().st_mode), stat.S_IMODE((d / "credentials").stat().st_mode)))
        # the run's private folder (the driver snapshot a restarted vision process reads) is private too
        run_folder_modes.extend(stat.S_IMODE(d.stat().st_mode) for d in runtime.glob("hmvfas-run-*"))
        attackers = [
            Attacker("anonymous", port, None),
            Attacker(
                "wrong-password",
                port,
                {"user": "hmvfas-run", "password": "not-the-password-of-this-run", "dictionary_file": str(wrong_dict)},
            ),
        ]
        while proc.poll() is None:
            for a in attackers:
                a.attack_once()
            time.sleep(0.02)
        proc.wait(timeout=60)
    finally:
        for a in attackers:
            a.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=10)
    text = "\n".join(line for _, line in lines)
    assert proc.returncode == 0, text[-3000:]
    # the credentials lived in a private folder during the run and are gone after it
    assert folder_modes == [(0o700, 0o600)] and run_folder_modes == [0o700], (folder_modes, run_folder_modes)
    assert list(runtime.iterdir()) == []
    for a in attackers:
        assert a.sent > 100, (a.name, a.sent)
        assert a.max_peers == 0, f"{a.name} established a Zenoh transport"
        assert a.received_foreign == 0, f"{a.name} received driver state"
        assert a.query_replies == 0, f"{a.name} got an answer from the vision queryable"
        assert a.control_msgs == 0, f"{a.name} received controller state"
    # the controller followed the real vision process only, and never used the attackers' R
    s = json.loads((tmp_path / "out" / "control" / "summary.json").read_text())
    assert s["receive"]["accepted"] > 0 and s["receive"]["rejected"] == 0
    assert s["receive"]["sources_seen"] == 1 and s["receive"]["second_source"] == 0
    with (tmp_path / "out" / "control" / "control_trace.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    used = {float(r["reaction_time_s"]) for r in rows if r["reaction_time_s"]}
    assert used and FORGED_R_S not in used and min(used) >= 0.2, sorted(used)[:5]
    # the attackers' tokens were declared before the vision process was ready and did not count
    ready = next(i for i, (_, line) in enumerate(lines) if "hmvfas vision: pipeline ready" in line)
    token_put = next(i for i, (_, line) in enumerate(lines) if "vision token PUT" in line)
    assert max(a.token_declared_s for a in attackers) < lines[ready][0] and ready < token_put


@pytest.mark.timeout(120)
def test_the_same_attacker_gets_through_an_unauthenticated_session(tmp_path: Path) -> None:
    """Control experiment: without credentials on the bus, the attacker above connects, receives the controller's
    state and reaches the controller (which counts its messages as a second source), so the test above can fail.
    (Peer to peer without gossip it does not receive the vision's driver_state here: the controller does not
    relay it; in ``hmvfas run`` with defaults it cannot connect at all.)"""
    port = free_tcp_port()
    common = ["--listen", f"tcp/127.0.0.1:{port}", "--duration", "3", "--wait-for-vision", "30"]
    ctrl = subprocess.Popen(
        [sys.executable, "-m", "bridge.cli", "control", *common, "--out", str(tmp_path / "c"), "--rt-priority", "0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    vision: subprocess.Popen[bytes] | None = None
    attacker: Attacker | None = None
    try:
        assert wait_for_tcp("127.0.0.1", port, 30)
        vision = subprocess.Popen(
            [sys.executable, "-m", "tests.synthetic_vision", "--connect", f"tcp/127.0.0.1:{port}", "--count", "0"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        attacker = Attacker("anonymous", port, None)
        while ctrl.poll() is None:
            attacker.attack_once()
            time.sleep(0.02)
        out, _ = ctrl.communicate(timeout=30)
    finally:
        if attacker is not None:
            attacker.close()
        for p in (ctrl, vision):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert ctrl.returncode == 0, out.decode(errors="replace")[-2000:]
    assert b"unauthenticated Zenoh session on loopback, open" in out
    assert attacker.max_peers == 1 and attacker.control_msgs > 0
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert s["receive"]["sources_seen"] == 1 and s["receive"]["second_source"] > 0  # seen, counted, not followed


@pytest.mark.timeout(120)
@pytest.mark.parametrize("with_auth", [True, False], ids=["credentials", "control-without-credentials"])
def test_a_port_squatter_gets_nothing_from_an_authenticated_vision(tmp_path: Path, with_auth: bool) -> None:
    """An attacker listens on the port the vision process dials (e.g. bound before the controller): with
    credentials the vision process makes no link to it (usrpwd is checked in both directions) and publishes
    into the void; without credentials (control experiment) the squatter receives the estimates."""
    port = free_tcp_port()
    squatter = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    got: list[int] = []
    sub = squatter.declare_subscriber(keys.driver_state("ego"), lambda sample: got.append(1))
    auth: list[str] = []
    if with_auth:
        creds = tmp_path / "bus.auth"
        subprocess.run([sys.executable, "-m", "bridge.cli", "auth", "init", "--out", str(creds)], cwd=ROOT, check=True)
        auth = ["--auth", str(creds)]
    try:
        p = subprocess.run(
            [sys.executable, "-m", "tests.synthetic_vision", "--connect", f"tcp/127.0.0.1:{port}", *auth]
            + ["--count", "30", "--rate", "30", "--wait-subscriber", "3"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        sub.undeclare()
        squatter.close()
    assert p.returncode == 0 and "sent=30" in p.stdout, p.stdout + p.stderr[-2000:]
    if with_auth:
        assert "matched=False" in p.stdout and got == []
    else:
        assert "matched=True" in p.stdout and len(got) > 0
