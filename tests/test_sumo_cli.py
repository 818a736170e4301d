"""The SUMO plant through the command lines: ``simulate --plant sumo`` (with peers, a traffic world, a user's
``--sumo-config``), and ``control --plant sumo`` replaying an estimate (the live loop's step on SUMO)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from control.sumo.api import missing

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(missing() is not None, reason=f"{missing()}")


def _hmvfas(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bridge.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )


def test_simulate_table_has_sumo_peers_beside_the_controllers(tmp_path: Path) -> None:
    done = _hmvfas(
        "simulate", "--plant", "sumo", "--reaction-time", "1.2", "--controller", "a-ftsmc,sumo-idm,sumo-krauss",
        "--set", "sim.duration_s=40", "--json", "--out", str(tmp_path),
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(done.stdout)
    assert [r["controller"] for r in rows] == ["a-ftsmc", "sumo-idm", "sumo-krauss"]
    assert all(not r["collision"] for r in rows)
    assert (tmp_path / "eq62_R1.2.png").stat().st_size > 10_000
    # the peer's trace CSV: SUMO drove it (no driver, no authority)
    with (tmp_path / "eq62_R1.2_sumo-idm.csv").open() as f:
        first = next(csv.DictReader(f))
    assert first["eta"].lower() in ("nan", "")


def test_own_sumo_config_is_the_same_world(tmp_path: Path) -> None:
    """A user's .sumocfg (here: the onramp world written to a folder) with --ego ego runs the same as
    --scenario onramp: the same seed and files give the same metrics."""
    from control.config import load_config
    from control.sumo.net import write_world
    from control.sumo.traffic import onramp_world

    sumocfg = write_world(onramp_world(load_config()), tmp_path / "user")
    common = ("--reaction-time", "1.2", "--controller", "a-ftsmc", "--set", "sim.duration_s=90", "--json")
    own = _hmvfas("simulate", "--plant", "sumo", "--sumo-config", str(sumocfg), "--ego", "ego", *common)
    ours = _hmvfas("simulate", "--plant", "sumo", "--scenario", "onramp", *common)
    assert own.returncode == 0 and ours.returncode == 0, own.stderr[-1500:] + ours.stderr[-1500:]
    a, b = json.loads(own.stdout)[0], json.loads(ours.stdout)[0]
    assert a["scenario"] == "onramp"
    assert a["min_gap_m"] == b["min_gap_m"] and a["max_abs_e1_m"] == b["max_abs_e1_m"]
    assert 3.0 < a["min_gap_m"] < 40.5  # the cut-in reached the ego


def test_own_sumo_config_errors_are_one_line(tmp_path: Path) -> None:
    from control.config import load_config
    from control.sumo.net import write_world
    from control.sumo.traffic import queue_world

    sumocfg = write_world(queue_world(load_config()), tmp_path / "user")
    done = _hmvfas("simulate", "--plant", "sumo", "--sumo-config", str(sumocfg), "--ego", "nobody")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "'nobody' is not in the simulation" in lines[0]
    broken = tmp_path / "broken.sumocfg"  # names a network that is not there: SUMO's own error, in one line
    broken.write_text('<configuration><input><net-file value="gone.net.xml"/></input></configuration>\n')
    done = _hmvfas("simulate", "--plant", "sumo", "--sumo-config", str(broken), "--ego", "ego")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith("hmvfas simulate: error: SUMO did not start:") and "gone.net.xml" in lines[0]
    assert _hmvfas("simulate", "--sumo-config", str(sumocfg), "--ego", "ego").returncode == 2  # needs --plant sumo
    assert _hmvfas("simulate", "--plant", "sumo", "--sumo-config", str(sumocfg)).returncode == 2  # needs --ego


def test_control_replay_on_sumo_matches_builtin(tmp_path: Path) -> None:
    """``hmvfas control --plant sumo --reaction-trace``: the controller process's step on SUMO; with SUMO's
    Euler update the same run as on the built-in plant (min gap and max |e1| to 1e-6 m)."""
    trace = tmp_path / "r.csv"
    trace.write_text("t_s,reaction_time_s\n" + "".join(f"{0.1 * i:.1f},1.2\n" for i in range(301)))
    summaries = []
    for plant in ("builtin", "sumo"):
        out = tmp_path / plant
        done = _hmvfas(
            "control", "--plant", plant, "--reaction-trace", str(trace), "--duration", "30", "--out", str(out)
        )
        assert done.returncode == 0, done.stderr[-2000:]
        summaries.append(json.loads((out / "summary.json").read_text()))
    a, b = (s["metrics"] for s in summaries)
    assert summaries[1]["steps"] == 3000
    assert (summaries[0]["plant"], summaries[1]["plant"]) == ("builtin", "sumo")
    assert summaries[1]["sumo_collisions"] == [] and summaries[1]["traffic"] is False
    assert abs(a["min_gap_m"] - b["min_gap_m"]) < 1e-6
    assert abs(a["max_abs_e1_m"] - b["max_abs_e1_m"]) < 1e-6
