"""The SUMO traffic scenarios (control/suite/traffic.py, control/sumo/traffic.py): each passes its criteria,
the traffic is SUMO's (``"traffic": true``), and a run is the same run again (fixed seed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control.config import load_config
from control.sumo.api import missing

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(missing() is not None, reason=f"{missing()}")


@pytest.fixture(scope="module")
def summary(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, object]]:
    out = tmp_path_factory.mktemp("traffic")
    done = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "scenarios", "run", "--plant", "sumo", "ring_waves", "onramp_cut_in",
         "mrm_in_traffic", "--out", str(out), "--json"],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    data = json.loads(done.stdout)
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk.pop("provenance")["command"] == "scenarios run"  # the file also says what produced it
    assert on_disk == data
    assert all((out / f"{n}.png").stat().st_size > 10_000 for n in ("ring_waves", "onramp_cut_in", "mrm_in_traffic"))
    return {s["name"]: s for s in data["scenarios"]}


def test_every_traffic_scenario_passes_among_sumo_traffic(summary: dict[str, dict[str, object]]) -> None:
    for name, s in summary.items():
        assert s["passed"], (name, [c for c in s["checks"] if not c["passed"]])  # type: ignore[union-attr]
        assert s["traffic"] is True and s["plant"] == "sumo"
        assert s["collision"] is False and s["sumo_collisions"] == []


def test_ring_shows_stop_and_go(summary: dict[str, dict[str, object]]) -> None:
    """Sugiyama's ring: the lead (SUMO traffic ahead of the ego) stops and goes: measured 0.00-3.87 m/s."""
    lo, hi = summary["ring_waves"]["lead_speed_range_mps"]  # type: ignore[misc]
    assert lo <= 1.0 and hi - lo >= 3.0


def test_onramp_cut_in_is_absorbed(summary: dict[str, dict[str, object]]) -> None:
    """The ramp car becomes the ego's leader near 50 s (timed to meet the ego beside its gap: the ego reaches
    the acceleration lane at (1471 - 200) / 25 = 50.8 s); the gap drops below the desired 40.5 m and stays
    above s0 = 3 m."""
    s = summary["onramp_cut_in"]
    changes = s["lead_changes"]
    assert changes and changes[0]["to"] == "ramp0"  # type: ignore[index]
    assert 45.0 <= float(s["cut_in_s"]) <= 60.0  # type: ignore[arg-type]
    assert 3.0 <= float(s["gap_after_cut_in_m"]) < 40.5  # type: ignore[arg-type]


def test_mrm_in_traffic_stops_without_rear_end(summary: dict[str, dict[str, object]]) -> None:
    s = summary["mrm_in_traffic"]
    assert s["end_mode"] == "held_stop" and s["end_speed_mps"] == 0.0 and s["end_hazard"] is True
    assert float(s["mrm_max_decel_mps2"]) <= 2.0 + 1e-9  # type: ignore[arg-type]


def test_traffic_is_deterministic() -> None:
    """The same seed, the same traffic: two 20 s ring runs give the same lead speeds to the bit."""
    from control.lead import constant_lead
    from control.loop import SharedControlLoop
    from control.sumo.traffic import open_world

    cfg = load_config(None, ["sim.duration_s=20"])
    runs = []
    for _ in range(2):
        plant = open_world("ring", cfg)
        try:
            loop = SharedControlLoop(constant_lead(0.0, cfg.sim.dt_s, 20.0), "a-ftsmc", cfg, plant=plant)
            runs.append(np.array([loop.step(0.8).lead_speed_mps for _ in range(2000)]))
        finally:
            plant.close()
    assert runs[0].max() > 0.5  # the traffic moved
    assert np.array_equal(runs[0], runs[1])
