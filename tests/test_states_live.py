"""The whole chain live (issue 14): ``hmvfas run`` on the shipped covered-camera sample, the real driver monitor
publishing ``driver_state`` schema 2 to the real controller. The 1.6 s covered stretch (no face) is fail-safe
in the controller for as long as the vision process reports no face, then normal again; it is no unresponsive
driver (that needs 6 s), so no minimum-risk manoeuvre and no hazard; the alert speaker gets no warning."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dms.outputs import read_frames_csv
from tests.data_paths import SAMPLES

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_covered_camera_through_hmvfas_run(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "bridge.cli", "run", str(SAMPLES / "grid_joined_covered.mp4"), "--live"]
    done = subprocess.run(
        [*cmd, "--duration", "12", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=200
    )
    assert done.returncode == 0, done.stderr[-3000:]
    recs = read_frames_csv(tmp_path / "vision" / "frames.csv")
    first_r = min(r.timestamp_s for r in recs if r.reaction_time_s is not None)
    gone = [r.timestamp_s for r in recs if not r.face_present]
    back = min(r.timestamp_s for r in recs if r.face_present and r.timestamp_s > max(gone))
    assert 1.4 <= back - min(gone) <= 1.8  # the covered stretch, from the vision process's own rows
    s = json.loads((tmp_path / "control" / "summary.json").read_text())
    assert s["receive"]["accepted_by_schema"]["1"] == 0 and s["receive"]["accepted_by_schema"]["2"] >= 200
    tr = [(t["from_mode"], t["to_mode"], t["reason"]) for t in s["transitions"]]
    assert tr[:3] == [
        ("start", "normal", None),
        ("normal", "failsafe", "reaction time unknown"),
        ("failsafe", "normal", "estimate valid again"),
    ]
    assert [(f, t) for f, t, _ in tr[3:]] == [("normal", "failsafe")]  # the clip (and the vision process) ended
    # the controller started on the first valid R; its fail-safe began when the face went and lasted as long
    t_fail, t_back = s["transitions"][1]["sim_time_s"], s["transitions"][2]["sim_time_s"]
    assert abs(t_fail - (min(gone) - first_r)) <= 0.2, (t_fail, min(gone) - first_r)
    assert abs((t_back - t_fail) - (back - min(gone))) <= 0.2, (t_back - t_fail, back - min(gone))
    assert "mrm" not in s["mode_steps"] and "held_stop" not in s["mode_steps"] and s["hazard_steps"] == 0
    assert set(s["warning_level_steps"]) == {"none"}
