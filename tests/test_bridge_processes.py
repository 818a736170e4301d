"""Two real OS processes over Zenoh on loopback (random ports): ordering and loss at 30 Hz, fail-safe when the
vision process dies or hangs and recovery when it comes back (controller never restarted), and bad payloads
rejected and counted by the controller. Every child is killed in teardown; every wait has a timeout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from bridge import keys
from bridge.auth import load_credentials
from bridge.schema import MAX_PAYLOAD_BYTES, decode_control_state, encode_driver_state
from bridge.zsession import ZenohSettings, free_tcp_port, open_session, wait_for_tcp
from dms.types import DriverState

ROOT = Path(__file__).resolve().parents[1]
STALE_S = 0.5
pytestmark = pytest.mark.timeout(120)


class Procs:
    """Children of one test; all killed (and reaped) at teardown."""

    def __init__(self) -> None:
        self.items: list[subprocess.Popen[bytes]] = []

    def start(self, *argv: str) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(
            [sys.executable, *argv], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        self.items.append(p)
        return p

    def kill_all(self) -> None:
        for p in self.items:
            if p.poll() is None:
                p.kill()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:  # pragma: no cover - a zombie that would not die
                pass
            if p.stdout is not None:
                p.stdout.close()


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    try:
        yield ps
    finally:
        ps.kill_all()


def start_controller(procs: Procs, port: int, out: Path, duration_s: float, *extra: str) -> subprocess.Popen[bytes]:
    p = procs.start(
        "-m",
        "bridge.cli",
        "control",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--duration",
        str(duration_s),
        "--wait-for-vision",
        "30",
        "--stale-limit",
        str(STALE_S),
        "--out",
        str(out),
        *extra,
    )
    assert wait_for_tcp("127.0.0.1", port, 30.0), "controller did not start listening"
    return p


def start_publisher(procs: Procs, port: int, *extra: str) -> subprocess.Popen[bytes]:
    return procs.start("-m", "tests.synthetic_vision", "--connect", f"tcp/127.0.0.1:{port}", *extra)


def finish(p: subprocess.Popen[bytes], timeout_s: float) -> str:
    out, _ = p.communicate(timeout=timeout_s)
    text = out.decode(errors="replace")
    assert p.returncode == 0, text[-3000:]
    return text


@dataclass
class ModeWatch:
    """Follows the controller's control_state publications from the test process (a third Zenoh peer)."""

    port: int
    auth_path: Path | None = None  # credentials file (bridge.auth) when the watched system authenticates
    modes: list[tuple[float, str]] = field(default_factory=list)  # (time.time() at receipt, mode) on changes
    count: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        auth = None if self.auth_path is None else load_credentials(self.auth_path)
        self.session = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{self.port}",), auth=auth))
        self.sub = self.session.declare_subscriber(keys.control_state("ego"), self._on)

    def _on(self, sample: Any) -> None:
        msg = decode_control_state(bytes(sample.payload.to_bytes()), "ego")
        with self._lock:
            self.count += 1
            if not self.modes or self.modes[-1][1] != msg.mode:
                self.modes.append((time.time(), msg.mode))

    def mode(self) -> str | None:
        with self._lock:
            return self.modes[-1][1] if self.modes else None

    def wait_mode(self, mode: str, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.mode() == mode:
                return time.time()
            time.sleep(0.01)
        raise AssertionError(
            f"controller did not reach mode {mode!r} within {timeout_s} s (modes {self.modes})"
        )

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def transitions(summary: dict[str, Any]) -> list[tuple[str, str, float]]:
    return [(t["from_mode"], t["to_mode"], t["wall_time_s"]) for t in summary["transitions"]]


def test_in_order_without_loss_at_30hz(procs: Procs, tmp_path: Path) -> None:
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, duration_s=5.0)
    # schema 1 (an old vision process): still accepted, counted as such, and R alone decides (no condition)
    pub = start_publisher(procs, port, "--rate", "30", "--count", "90", "--reaction-time", "1.2", "--schema", "1")
    assert "sent=90" in finish(pub, 30)
    finish(ctrl, 40)
    s = json.loads((tmp_path / "summary.json").read_text())
    rx = s["receive"]
    assert rx["accepted_by_schema"] == {"1": 90, "2": 0}
    assert s["warning_level_steps"] == {}
    assert (rx["accepted"], rx["received_in_order"], rx["lost"], rx["out_of_order"], rx["duplicates"]) == (
        90,
        90,
        0,
        0,
        0,
    )
    assert rx["last_seq"] == 89 and rx["rejected"] == 0
    assert s["collision"] is False and s["steps"] == 500
    # the controller used the published R while it was fresh
    trace = (tmp_path / "control_trace.csv").read_text().splitlines()
    header = trace[0].split(",")
    used = {row.split(",")[header.index("reaction_time_s")] for row in trace[1:50]}
    assert used == {"1.2"}


def test_vision_killed_hung_and_restarted(procs: Procs, tmp_path: Path) -> None:
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, duration_s=14.0)
    watch = ModeWatch(port)
    try:
        a = start_publisher(procs, port, "--rate", "30")
        watch.wait_mode("normal", 30)
        time.sleep(1.0)
        t_kill = time.time()
        a.send_signal(signal.SIGKILL)  # the vision process dies
        watch.wait_mode("failsafe", 5)
        time.sleep(1.0)
        b = start_publisher(procs, port, "--rate", "30")  # a new vision process; the controller keeps running
        t_back = watch.wait_mode("normal", 15)
        time.sleep(1.0)
        t_stop = time.time()
        b.send_signal(
            signal.SIGSTOP
        )  # the vision process hangs: its link lease (1 s) outlasts the stale limit
        watch.wait_mode("failsafe", 5)
        time.sleep(0.3)
        b.send_signal(signal.SIGCONT)
        t_cont = watch.wait_mode("normal", 10)
        finish(ctrl, 60)
    finally:
        watch.close()
    s = json.loads((tmp_path / "summary.json").read_text())
    tr = transitions(s)
    assert [(f, t) for f, t, _ in tr] == [
        ("start", "normal"),
        ("normal", "failsafe"),
        ("failsafe", "normal"),
        ("normal", "failsafe"),
        ("failsafe", "normal"),
    ]
    kill_latency = tr[1][2] - t_kill
    hang_latency = tr[3][2] - t_stop
    assert 0.0 <= kill_latency <= STALE_S, kill_latency  # the liveliness token vanishes at once
    # a hang is seen by staleness: the stale limit after the last message (<= 33 ms before the stop), plus
    # scheduling delay of the (normally scheduled) controller step on a loaded test machine
    assert STALE_S - 0.05 <= hang_latency <= STALE_S + 0.2, hang_latency
    assert s["transitions"][1]["reason"] == "vision process not alive"
    assert s["transitions"][3]["reason"].startswith("estimate stale")
    assert tr[2][2] <= t_back and tr[4][2] <= t_cont
    assert s["collision"] is False and s["metrics"]["collision"] is False and s["steps"] == 1400
    assert s["receive"]["publisher_restarts"] == 1 and s["receive"]["out_of_order"] == 0
    # in fail-safe the controller had full authority
    trace = (tmp_path / "control_trace.csv").read_text().splitlines()
    h = trace[0].split(",")
    for row in trace[1:]:
        cells = row.split(",")
        if cells[h.index("mode")] == "failsafe":
            assert float(cells[h.index("eta")]) == 1.0 and cells[h.index("reaction_time_s")] == ""
    print(f"fail-safe after kill {kill_latency * 1e3:.1f} ms, after hang {hang_latency * 1e3:.1f} ms")


def _state(seq: int, r: float | None) -> DriverState:
    return DriverState(
        sequence=seq,
        source_timestamp_s=seq / 30,
        wall_time_s=time.time(),
        face_present=True,
        reaction_time_s=r,
        confidence=1.0,
        unknown_reason=None if r is not None else "x",
    )


def test_bad_payloads_rejected_and_counted(procs: Procs, tmp_path: Path) -> None:
    from bridge.vision_node import VisionPublisher

    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, duration_s=4.0)
    good = encode_driver_state(_state(0, 1.2), "ego", time.time())
    obj = json.loads(good)
    bad = {
        "not_json": b'{"schema": 1, "kind": ',
        "oversized": b" " * (MAX_PAYLOAD_BYTES + 100) + good,
        "wrong_version": json.dumps({**obj, "schema": 3}).encode(),  # 1 and 2 are both accepted
        "non_finite": good.replace(b'"reaction_time_s":1.2', b'"reaction_time_s":NaN'),
        "out_of_range": json.dumps({**obj, "reaction_time_s": 50.0}).encode(),
        "vehicle_mismatch": json.dumps({**obj, "vehicle": "intruder"}).encode(),
    }
    assert b"NaN" in bad["non_finite"]
    session = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        # the faults go out on the state key through a plain publisher of this test beside the real one
        raw = session.declare_publisher(keys.driver_state("ego"))
        with VisionPublisher(session, "ego") as pub:
            assert pub.wait_for_subscriber(20)
            time.sleep(0.3)
            t_end = time.monotonic() + 8.0
            k = 0
            kinds = list(bad) * 2  # each kind twice, one every 5 good messages, all within the first 2 s
            while ctrl.poll() is None and time.monotonic() < t_end:
                pub.publish(_state(k, 1.2))
                if k % 5 == 2 and k // 5 < len(kinds):
                    raw.put(bad[kinds[k // 5]])
                k += 1
                time.sleep(1 / 30)
        finish(ctrl, 30)
    finally:
        session.close()
    s = json.loads((tmp_path / "summary.json").read_text())
    rx = s["receive"]
    assert k >= 5 * len(kinds)  # the controller ran (4 s) longer than the bad payloads took (2 s)
    assert rx["rejected"] == len(kinds)
    assert rx["rejected_by_reason"] == {reason: 2 for reason in bad}
    assert rx["lost"] == 0 and rx["accepted"] >= 60
    # none of them reached the controller: it never left normal mode (a NaN R would have meant fail-safe)
    assert [(t["from_mode"], t["to_mode"]) for t in s["transitions"]] == [("start", "normal")]
    assert s["failsafe_steps"] == 0


def test_router_relays_between_clients(procs: Procs, tmp_path: Path) -> None:
    port = free_tcp_port()
    router = procs.start("-m", "bridge.cli", "router", "--listen", f"tcp/127.0.0.1:{port}")
    assert wait_for_tcp("127.0.0.1", port, 20)
    out = tmp_path / "c"
    ctrl = procs.start(
        "-m",
        "bridge.cli",
        "control",
        "--mode",
        "client",
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--duration",
        "3",
        "--wait-for-vision",
        "20",
        "--out",
        str(out),
    )
    pub = start_publisher(procs, port, "--mode", "client", "--rate", "30", "--count", "60")
    finish(pub, 30)
    finish(ctrl, 30)
    s = json.loads((out / "summary.json").read_text())
    assert s["receive"]["accepted"] >= 50 and s["receive"]["lost"] == 0
    router.send_signal(signal.SIGINT)
    said, _ = router.communicate(timeout=10)
    assert router.returncode == 130 and "hmvfas router: stopped (SIGINT)" in said.decode(errors="replace")
    assert os.path.exists(out / "control_trace.csv")


def test_late_controller_gets_latest_state_from_queryable(procs: Procs) -> None:
    from bridge.receiver import DriverStateReceiver

    port = free_tcp_port()
    # the vision side listens this time; it publishes 5 states (nobody subscribed yet), then stays up
    pub = procs.start(
        "-m",
        "tests.synthetic_vision",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--rate",
        "30",
        "--count",
        "5",
        "--wait-subscriber",
        "0",
        "--settle",
        "0",
        "--linger",
        "20",
        "--reaction-time",
        "0.7",
    )
    assert wait_for_tcp("127.0.0.1", port, 20)
    time.sleep(1.0)  # the 5 puts are long gone
    session = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        rx = DriverStateReceiver("ego")
        rx.attach(session)
        deadline = time.monotonic() + 10
        while not rx.fetch_latest(session, timeout_s=0.5) and time.monotonic() < deadline:
            time.sleep(0.1)
        while not rx.snapshot().vision_alive and time.monotonic() < deadline:
            time.sleep(0.05)
        snap = rx.snapshot()
        assert snap.latest is not None and snap.latest.seq == 4 and snap.latest.reaction_time_s == 0.7
        assert snap.vision_alive  # the existing liveliness token is reported (history=True)
        rx.detach()
    finally:
        session.close()
        pub.kill()


def test_zenoh_config_file_is_passed_through(procs: Procs, tmp_path: Path) -> None:
    port = free_tcp_port()
    cfg = tmp_path / "controller.json5"
    cfg.write_text(
        f"{{ mode: 'peer', listen: {{ endpoints: ['tcp/127.0.0.1:{port}'] }},\n"
        "  scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }\n"
    )
    out = tmp_path / "c"
    ctrl = procs.start(
        "-m",
        "bridge.cli",
        "control",
        "--zenoh-config",
        str(cfg),
        "--duration",
        "2",
        "--wait-for-vision",
        "20",
        "--out",
        str(out),
    )
    assert wait_for_tcp("127.0.0.1", port, 30), "the controller did not listen where its config file says"
    pub = start_publisher(procs, port, "--rate", "30", "--count", "60")
    finish(pub, 30)
    finish(ctrl, 30)
    s = json.loads((out / "summary.json").read_text())
    assert s["receive"]["accepted"] == 60 and s["receive"]["lost"] == 0


def _trace_column(path: Path, name: str) -> list[str]:
    rows = path.read_text().splitlines()
    i = rows[0].split(",").index(name)
    return [r.split(",")[i] for r in rows[1:]]


def test_schema2_unresponsive_driver_reaches_the_controller_process(procs: Procs, tmp_path: Path) -> None:
    """hmvfas control and the synthetic vision process: schema 2 counted, its warning level in trace and summary."""
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, duration_s=4.0)
    pub = start_publisher(procs, port, "--rate", "30", "--count", "60", "--driver", "unresponsive")
    assert "sent=60" in finish(pub, 30)
    finish(ctrl, 40)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["receive"]["accepted_by_schema"] == {"1": 0, "2": 60} and s["receive"]["rejected"] == 0
    levels = _trace_column(tmp_path / "control_trace.csv", "warning_level")
    # critical while the 2 s of messages were current; empty (no condition) once the vision process was gone
    assert levels[0] == "critical" and levels[-1] == ""
    assert set(levels) == {"critical", ""}
    assert s["warning_level_steps"] == {"critical": levels.count("critical")}
    assert 150 <= levels.count("critical") <= 260  # about 2 s (+ the stale limit) of 10 ms steps


def test_schema2_unresponsive_driver_reaches_the_loop_step(procs: Procs) -> None:
    """The real vision stand-in publishes a schema-2 unresponsive driver over Zenoh; the controller's receiver,
    condition rule and StepDriver hand the loop's ``step`` exactly that DriverCondition, and None once the
    vision process is gone (never the last good condition)."""
    from bridge.controller_node import StepDriver, run_live
    from bridge.receiver import DriverStateReceiver
    from control.types import DriverCondition
    from control.watchdog import Watchdog
    from tests.test_bridge_condition import SpyLoop

    port = free_tcp_port()
    session = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        rx = DriverStateReceiver("ego")
        rx.attach(session)
        pub = start_publisher(procs, port, "--rate", "30", "--count", "45", "--driver", "unresponsive")
        deadline = time.monotonic() + 30
        while rx.snapshot().last_valid_recv_s is None and time.monotonic() < deadline:
            time.sleep(0.02)
        spy = SpyLoop()
        driver = StepDriver(spy, Watchdog(STALE_S), vehicle="ego")
        res = run_live(driver, rx, 300, 0.01, threading.Event())  # 3 s: the 1.5 s of messages, then silence
        finish(pub, 30)
        rx.detach()
    finally:
        session.close()
    asleep = DriverCondition(
        distracted=False,
        fatigue_level="sleep",
        unresponsive=True,
        unobserved=False,
        eyes_on_road=None,
        awareness=0.0,
        warning_level="critical",
        warning_reason="unresponsive",
    )
    given = [c for _, _, c in spy.calls]
    assert len(given) == res.steps == 300
    assert given[0] == asleep
    assert set(given) == {asleep, None}
    last = max(i for i, c in enumerate(given) if c is not None)
    assert all(c is None for c in given[last + 1 :]) and given[-1] is None  # dropped, never held
    assert res.receive["accepted_by_schema"]["2"] == 45


def _trace_rows(path: Path) -> list[dict[str, str]]:
    import csv

    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# hand computation for the MRM from 20 m/s (the eq62 lead's speed for its first 20 s): the stop target ramps
# from the applied command (~0) at mrm_jerk 1 m/s^3 to -mrm_decel 2 m/s^2 in 2 s (2 m/s lost), then 18 m/s at
# 2 m/s^2 take 9 s, the actuator lag tau = 0.3 s comes on top, the held stop starts at 0.1 m/s (0.05 s early):
# t ~ 2 + 9 + 0.3 - 0.05 = 11.25 s
HELD_STOP_T_S = (10.9, 11.6)


def test_unresponsive_driver_mrm_to_held_stop_through_the_processes(procs: Procs, tmp_path: Path) -> None:
    """hmvfas control (4x time scale) and the vision stand-in with an unresponsive driver for 1 s of messages:
    the controller enters the MRM at its first step with the reason, keeps it when the vision process is gone
    (the safer state), brakes within the stated limit to a held stop with the hazard set throughout; trace and
    summary record each mode change with its reason."""
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, 16.0, "--time-scale", "4")
    pub = start_publisher(procs, port, "--rate", "30", "--count", "30", "--driver", "unresponsive")
    assert "sent=30" in finish(pub, 30)
    finish(ctrl, 60)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["receive"]["accepted_by_schema"] == {"1": 0, "2": 30}
    tr = [(t["from_mode"], t["to_mode"], t["reason"]) for t in s["transitions"]]
    assert tr[0] == ("start", "mrm", "unresponsive driver")
    assert [(f, t) for f, t, _ in tr] == [("start", "mrm"), ("mrm", "held_stop")]
    assert tr[1][2].startswith("unresponsive driver; ")  # and why it stays: the estimate is gone
    t_held = s["transitions"][1]["sim_time_s"]
    assert HELD_STOP_T_S[0] <= t_held <= HELD_STOP_T_S[1], t_held
    assert s["steps"] == 1600 and s["collision"] is False and s["min_gap_m"] > 0.0
    assert s["mode_steps"] == {"mrm": round(t_held / 0.01), "held_stop": 1600 - round(t_held / 0.01)}
    assert s["hazard_steps"] == 1600 and s["failsafe_steps"] == 0
    rows = _trace_rows(tmp_path / "control_trace.csv")
    assert {r["hazard"] for r in rows} == {"True"} and {r["eta"] for r in rows} == {"1.0"}
    assert all(r["reason"].startswith("unresponsive driver") for r in rows)
    a_cmd = [float(r["a_applied_mps2"]) for r in rows]
    v = [float(r["speed_mps"]) for r in rows]
    assert min(a_cmd) >= -2.0 - 1e-9 and min(float(r["a_mps2"]) for r in rows) >= -2.0 - 1e-9
    assert min(a_cmd) <= -2.0 + 1e-9  # the stop target reached its limit
    assert all(v[k + 1] <= v[k] + 1e-9 for k in range(len(v) - 1)) and v[0] == 20.0 and v[-1] == 0.0
    held = [k for k, r in enumerate(rows) if r["mode"] == "held_stop"]
    assert held == list(range(held[0], 1600)) and v[held[0]] <= 0.1


def test_a_schema_1_source_never_starts_the_mrm(procs: Procs, tmp_path: Path) -> None:
    """The same unresponsive driver through an old (schema-1) vision process: no states reach the controller,
    R alone decides: normal, then fail-safe once the vision process is gone; never mrm, no hazard."""
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, 8.0, "--time-scale", "4")
    pub = start_publisher(procs, port, "--rate", "30", "--count", "30", "--driver", "unresponsive", "--schema", "1")
    assert "sent=30" in finish(pub, 30)
    finish(ctrl, 60)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["receive"]["accepted_by_schema"] == {"1": 30, "2": 0}
    assert set(s["mode_steps"]) == {"normal", "failsafe"} and s["hazard_steps"] == 0
    assert [(t["from_mode"], t["to_mode"]) for t in s["transitions"]] == [("start", "normal"), ("normal", "failsafe")]
    assert s["warning_level_steps"] == {}
    assert {r["hazard"] for r in _trace_rows(tmp_path / "control_trace.csv")} == {"False"}


def test_a_driver_who_recovers_is_released_after_release_s(procs: Procs, tmp_path: Path) -> None:
    """Unresponsive for 30 messages (1 s wall = 4 s of simulation at 4x), then attentive: the MRM ends exactly
    release_s = 3 s (300 steps) of simulation after the first responsive step, with its reason; then normal
    with the R-based eta and no hazard, until the vision process ends (fail-safe)."""
    from control.allocation import authority
    from control.config import load_config

    cfg = load_config(None)
    assert cfg.response.release_s == 3.0
    port = free_tcp_port()
    ctrl = start_controller(procs, port, tmp_path, 20.0, "--time-scale", "4")
    pub = start_publisher(
        procs, port, "--rate", "30", "--count", "120", "--driver", "unresponsive", "--recover-after", "30"
    )
    assert "sent=120" in finish(pub, 30)
    finish(ctrl, 60)
    s = json.loads((tmp_path / "summary.json").read_text())
    rows = _trace_rows(tmp_path / "control_trace.csv")
    first_ok = next(k for k, r in enumerate(rows) if r["warning_level"] == "none")
    assert all(r["warning_level"] == "critical" for r in rows[:first_ok])
    tr = [(t["from_mode"], t["to_mode"], t["step"], t["reason"]) for t in s["transitions"]]
    assert tr[:2] == [
        ("start", "mrm", 0, "unresponsive driver"),
        ("mrm", "normal", first_ok + 300, "driver responsive for 3 s"),
    ]
    assert [(f, t) for f, t, _, _ in tr[2:]] == [("normal", "failsafe")]  # the vision process ended
    modes = [r["mode"] for r in rows]
    assert set(modes[: first_ok + 300]) == {"mrm"}
    assert all(
        r["reason"] == "unresponsive driver; responsive again, release after 3 s"
        for r in rows[first_ok : first_ok + 300]
    )
    back = [r for r in rows[first_ok + 300 :] if r["mode"] == "normal"]
    assert back and {r["hazard"] for r in back} == {"False"}
    assert {float(r["eta"]) for r in back} == {authority(1.2, cfg.allocation)}  # floor 0: an attentive driver
    assert s["hazard_steps"] == first_ok + 300 and s["collision"] is False
