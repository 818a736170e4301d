"""The top-down traffic view in Rerun (bridge/recording/traffic.py): outline geometry by hand, and a recorded
ring run that holds every vehicle of the ring at 10 Hz on the sim_time timeline."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.recording.traffic import EGO_RGB, LEAD_RGB, OTHER_RGB, outline, strips
from control.sumo.api import missing
from control.sumo.plant import VehicleView

ROOT = Path(__file__).resolve().parents[1]


def test_outline_of_a_car_heading_east() -> None:
    """SUMO angle 90 deg = east; front bumper at (110, 50), 5 m long, 2 m wide, seen from (100, 50): front
    corners at x = 10, rear at x = 5, y = +-1 (north up: the view's y is -north)."""
    pts = outline(VehicleView("a", 110.0, 50.0, 90.0, 5.0, 2.0, 0.0), 100.0, 50.0)
    assert len(pts) == 5 and pts[0] == pts[-1]
    assert np.allclose(sorted(pts[:4]), sorted([(10.0, 1.0), (10.0, -1.0), (5.0, -1.0), (5.0, 1.0)]), atol=1e-12)


def test_outline_of_a_car_heading_north() -> None:
    """Angle 0 = north: the rear is 5 m south of the front, i.e. 5 m further down the view (+y)."""
    pts = outline(VehicleView("a", 0.0, 0.0, 0.0, 5.0, 2.0, 0.0), 0.0, 0.0)
    ys = sorted({round(y, 9) for _, y in pts})
    assert ys == [0.0, 5.0]
    xs = sorted({round(x, 9) for x, _ in pts})
    assert xs == [-1.0, 1.0]


def test_colours_ego_lead_others() -> None:
    views = [VehicleView(i, 0.0, 0.0, 0.0, 5.0, 2.0, 0.0) for i in ("ego", "car1", "car2")]
    _, colors, labels = strips(views, "car2")
    assert colors == [EGO_RGB, OTHER_RGB, LEAD_RGB] and labels == ["ego", "car1", "car2"]


@pytest.mark.skipif(missing() is not None, reason=f"{missing()}")
def test_ring_run_records_the_traffic(tmp_path: Path) -> None:
    from tests.recording_support import open_dataset, table

    trace = tmp_path / "r.csv"
    trace.write_text("t_s,reaction_time_s\n0,1.2\n10,1.2\n")
    rrd = tmp_path / "ring.rrd"
    done = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "control", "--plant", "sumo", "--scenario", "ring", "--reaction-trace",
         str(trace), "--duration", "5", "--out", str(tmp_path / "out"), "--rerun", str(rrd)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    with open_dataset(rrd) as ds:
        df = table(ds, ["/control/traffic/**"], "sim_time")
    assert len(df) == 50  # 5 s at 10 Hz
    labels = df["/control/traffic:LineStrips2D:labels"]
    # the whole 230 m ring (73 m across) lies within 200 m: all 22 vehicles, the ego first
    assert all(len(row) == 22 and str(row[0]) == "ego" for row in labels)
    first = df["/control/traffic:LineStrips2D:strips"].iloc[0]
    ego = np.asarray(first[0].tolist() if hasattr(first[0], "tolist") else first[0], dtype=float).reshape(-1, 2)
    assert np.min(np.hypot(ego[:, 0], ego[:, 1])) < 1.01  # the ego's front corners are 1 m (half width) out
