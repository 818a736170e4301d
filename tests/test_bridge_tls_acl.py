"""Several machines (here: loopback): a router with mutual TLS and Zenoh access control by certificate common
name, the controller and a vision publisher as TLS clients, configured only through ``--zenoh-config`` files.

The certificates are made in the test with the ``openssl`` CLI (the ``cryptography`` package is not in the
venv): a CA; ``router``, ``vision``, ``controller`` and ``intruder`` certificates signed by it; and a ``vision``
certificate from an untrusted CA. The ACL (default deny) lets only CN ``vision`` put driver state and declare
the vision token, and only CN ``controller`` subscribe to or query it. Expected: the real estimates reach the
controller; an intruder with a valid certificate (CN ``intruder``) and a stolen controller certificate can
neither publish an accepted message nor (intruder) receive driver state; the untrusted certificate cannot even
connect. The configuration files written here are the README's worked example.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from bridge.errors import BridgeError
from bridge.zsession import ZenohSettings, free_tcp_port, wait_for_tcp
from tests.test_bridge_attack import Attacker

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [
    pytest.mark.timeout(180),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI to make certificates"),
]
DRIVER = "hmvfas/ego/driver/**"


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_pki(d: Path) -> None:
    """ca.crt/key, untrusted-ca.crt/key; NAME.crt/key for router, vision, controller, intruder; rogue = CN vision
    signed by the untrusted CA. Every certificate names localhost and 127.0.0.1."""
    for ca, cn in (("ca", "hmvfas-test-ca"), ("untrusted-ca", "untrusted-ca")):
        _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{ca}.key", "-out", f"{ca}.crt",
                 "-days", "2", "-subj", f"/CN={cn}", cwd=d)  # fmt: skip
    (d / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name, cn, ca in (
        ("router", "router", "ca"),
        ("vision", "vision", "ca"),
        ("controller", "controller", "ca"),
        ("intruder", "intruder", "ca"),
        ("rogue", "vision", "untrusted-ca"),
    ):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={cn}", cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.crt", "-CAkey", f"{ca}.key",
                 "-CAcreateserial", "-out", f"{name}.crt", "-days", "2", "-extfile", "san.ext", cwd=d)  # fmt: skip
    for key in d.glob("*.key"):
        key.chmod(0o600)


def router_config(d: Path, port: int) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": [f"tls/localhost:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(d / "ca.crt"),
                    "listen_private_key": str(d / "router.key"),
                    "listen_certificate": str(d / "router.crt"),
                    "enable_mtls": True,
                },
                "tx": {"lease": 1000, "keep_alive": 4},
            }
        },
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": [
                {
                    "id": "vision-in",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "key_exprs": [DRIVER],
                    "messages": ["put", "liveliness_token", "declare_queryable", "reply"],
                },  # fmt: skip
                {
                    "id": "vision-out",
                    "permission": "allow",
                    "flows": ["egress"],
                    "key_exprs": [DRIVER],
                    "messages": ["declare_subscriber", "query"],
                },  # fmt: skip
                {
                    "id": "controller-in",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "key_exprs": [DRIVER],
                    "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
                },  # fmt: skip
                {
                    "id": "controller-out",
                    "permission": "allow",
                    "flows": ["egress"],
                    "key_exprs": [DRIVER],
                    "messages": ["put", "reply", "liveliness_token"],
                },  # fmt: skip
            ],
            "subjects": [
                {"id": "vision", "cert_common_names": ["vision"]},
                {"id": "controller", "cert_common_names": ["controller"]},
            ],
            "policies": [
                {"rules": ["vision-in", "vision-out"], "subjects": ["vision"]},
                {"rules": ["controller-in", "controller-out"], "subjects": ["controller"]},
            ],
        },
    }


def client_config(d: Path, port: int, name: str, ca: str = "ca") -> dict[str, Any]:
    return {
        "mode": "client",
        "connect": {"endpoints": [f"tls/localhost:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(d / f"{ca}.crt"),
                    "connect_private_key": str(d / f"{name}.key"),
                    "connect_certificate": str(d / f"{name}.crt"),
                    "enable_mtls": True,
                },
                "tx": {"lease": 1000, "keep_alive": 4},
            }
        },
    }


def _write(path: Path, cfg: dict[str, Any]) -> Path:
    path.write_text(json.dumps(cfg, indent=2) + "\n")
    return path


@pytest.mark.parametrize("acl", [True, False], ids=["acl", "control-without-acl"])
def test_mutual_tls_and_acl_by_common_name(tmp_path: Path, acl: bool) -> None:
    """With ``acl=False`` (a control experiment: the same run, access control disabled) the intruder's messages
    do reach the controller and it receives driver state, so the assertions of the ACL run can fail."""
    pki = tmp_path / "pki"
    pki.mkdir()
    make_pki(pki)
    port = free_tcp_port()
    rcfg = router_config(pki, port)
    rcfg["access_control"]["enabled"] = acl
    router_cfg = _write(tmp_path / "router.json5", rcfg)
    ctrl_cfg = _write(tmp_path / "controller.json5", client_config(pki, port, "controller"))
    vision_cfg = _write(tmp_path / "vision.json5", client_config(pki, port, "vision"))
    py = [sys.executable, "-m"]
    pipes: dict[str, Any] = {"cwd": ROOT, "stdout": subprocess.PIPE, "stderr": subprocess.STDOUT}
    procs: list[subprocess.Popen[bytes]] = []
    attackers: list[Attacker] = []
    try:
        procs.append(
            subprocess.Popen(
                [*py, "bridge.cli", "router", "--listen", f"tls/localhost:{port}", "--zenoh-config", str(router_cfg)],
                **pipes,
            )
        )
        assert wait_for_tcp("127.0.0.1", port, 30), "the router never listened"
        out = tmp_path / "c"
        ctrl = subprocess.Popen(
            [*py, "bridge.cli", "control", "--mode", "client", "--zenoh-config", str(ctrl_cfg), "--duration", "4"]
            + ["--wait-for-vision", "30", "--rt-priority", "0", "--out", str(out)],
            **pipes,
        )
        procs.append(ctrl)
        with pytest.raises(BridgeError, match="Unable to connect"):  # untrusted CA: refused by the router
            Attacker("rogue", settings=ZenohSettings(mode="client", config_path=_write(
                tmp_path / "rogue.json5", client_config(pki, port, "rogue", ca="ca"))))  # fmt: skip
        for name in ("intruder", "controller"):  # a valid certificate of the wrong identity; a stolen controller's
            cfg = _write(tmp_path / f"attacker-{name}.json5", client_config(pki, port, name))
            attackers.append(Attacker(name, settings=ZenohSettings(mode="client", config_path=cfg)))
        vision = subprocess.Popen(
            [*py, "tests.synthetic_vision", "--mode", "client", "--zenoh-config", str(vision_cfg)]
            + ["--rate", "30", "--count", "60", "--reaction-time", "1.2"],
            **pipes,
        )
        procs.append(vision)
        while ctrl.poll() is None:
            for a in attackers:
                a.attack_once()
            time.sleep(0.02)
        vision_out, _ = vision.communicate(timeout=30)
        ctrl_out, _ = ctrl.communicate(timeout=30)
    finally:
        for a in attackers:
            a.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    assert ctrl.returncode == 0, ctrl_out.decode(errors="replace")[-3000:]
    assert b"unauthenticated" not in ctrl_out  # mutual TLS counts as authenticated: no open-session warning
    assert b"sent=60" in vision_out and b"matched=True" in vision_out, vision_out.decode(errors="replace")
    s = json.loads((out / "summary.json").read_text())
    rx = s["receive"]
    # the real estimates pass TLS and the ACL (without the ACL the intruder may also have been seen as a source);
    # 60 are sent in 2 s of the controller's 4: on a loaded machine the controller's start may miss some of them
    assert rx["accepted"] >= 10 and (rx["sources_seen"] == 1 or not acl), rx
    intruder = attackers[0]
    if not acl:
        assert rx["second_source"] > 0 and intruder.received_foreign > 0, (rx, intruder.received_foreign)
        return
    assert rx["second_source"] == 0 and rx["rejected"] == 0, rx  # no attacker message reached the controller
    with (out / "control_trace.csv").open(newline="") as fh:
        used = {float(r["reaction_time_s"]) for r in csv.DictReader(fh) if r["reaction_time_s"]}
    assert used == {1.2}, used
    for a in attackers:  # both were connected to the router over TLS the whole time: the ACL stopped them
        assert a.sent > 50 and a.max_routers == 1, (a.name, a.sent, a.max_routers)
    assert intruder.received_foreign == 0 and intruder.query_replies == 0
