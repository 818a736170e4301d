"""The real system: `hmvfas run` on the bundled sample video with --rerun, stopped with Ctrl-C (SIGINT)
mid-run, leaves ONE recording holding both processes, with every frame and step the run wrote to its own
outputs (vision/frames.csv, control/control_trace.csv, control/summary.json) and the same values."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.recording import layout
from dms.outputs import read_frames_csv
from tests.recording_support import (
    SAMPLE_VIDEO,
    open_dataset,
    printed_entities,
    rrd_cli,
    scalar,
    table,
    texts_of,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hmvfas_run")
    cmd = [sys.executable, "-m", "bridge.cli", "run", str(SAMPLE_VIDEO), "--live", "--loop",
           "--duration", "60", "--out", str(out), "--rerun", str(out / "run.rrd")]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, RERUN_ANALYTICS="0"))
    frames_csv = out / "vision" / "frames.csv"
    deadline = time.monotonic() + 180
    try:  # wait until the vision process has checkpointed 3 s of frames, then press Ctrl-C
        while time.monotonic() < deadline and proc.poll() is None:
            if frames_csv.exists() and len(frames_csv.read_text().splitlines()) > 75:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        proc.send_signal(signal.SIGINT)
        stdout, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode in (0, 130), err[-3000:]
    assert f"Rerun recording {out / 'run.rrd'}" in stdout
    return out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_hmvfas_run_recording_matches_its_outputs(run_dir: Path) -> None:
    rrd = run_dir / "run.rrd"
    verify = rrd_cli("verify", str(rrd))
    assert verify.returncode == 0, verify.stderr
    assert not list(run_dir.glob("*.part.rrd"))
    ents = printed_entities(rrd)
    for path in (layout.IMAGE, layout.FACE_BOX, layout.FACE_EYES, layout.FACE_MOUTH, layout.EFV,
                 layout.MFV, layout.H_F, layout.REACTION_TIME, layout.ETA, layout.GAP, layout.DESIRED_GAP,
                 layout.A_APPLIED, layout.CONTROL_EVENTS, layout.VISION_EVENTS,
                 f"{layout.VISION_LATENCY}/face"):
        assert "/" + path in ents, path

    records = read_frames_csv(run_dir / "vision" / "frames.csv")
    with (run_dir / "control" / "control_trace.csv").open(newline="") as fh:
        steps = list(csv.DictReader(fh))
    summary = json.loads((run_dir / "control" / "summary.json").read_text())
    assert records and steps
    assert summary["interrupted"] and len(steps) < 6000  # stopped by Ctrl-C, not at the scenario's end

    with open_dataset(rrd) as ds:
        assert len(ds.segment_ids()) == 1  # both processes in one recording
        drv = table(ds, ["/driver/**"], "frame").set_index("frame")
        box = table(ds, [f"/{layout.FACE_BOX}"], "frame")
        img = table(ds, [f"/{layout.IMAGE}"], "frame")
        ctl = table(ds, ["/control/**"], "sim_time")
        ev = table(ds, [f"/{layout.CONTROL_EVENTS}"], "wall_time")
        wall = table(ds, [f"/{layout.FACE_PRESENT}", f"/{layout.ETA}"], "wall_time")

    # vision: one row per processed frame, values as in frames.csv
    assert sorted(drv.index) == [r.frame_index for r in records]
    assert len(img) == len(records)
    assert len(box) == sum(r.face_present for r in records)
    for r in records[:: max(1, len(records) // 10)]:
        for field, path in (("efv", layout.EFV), ("mfv", layout.MFV),
                            ("reaction_time_s", layout.REACTION_TIME)):
            got, want = scalar(drv.loc[r.frame_index, f"/{path}:Scalars:scalars"]), getattr(r, field)
            if want is None:
                assert math.isnan(got)
            else:
                assert got == pytest.approx(want, rel=1e-5, abs=1e-9), (r.frame_index, field)

    # controller: one row per step on sim_time, gap and eta as in control_trace.csv
    assert len(ctl) == len(steps)
    ctl = ctl.reset_index(drop=True)
    for k in range(0, len(steps), max(1, len(steps) // 10)):
        assert scalar(ctl.loc[k, f"/{layout.GAP}:Scalars:scalars"]) == pytest.approx(float(steps[k]["gap_m"]),
                                                                                    rel=1e-5)
        assert scalar(ctl.loc[k, f"/{layout.ETA}:Scalars:scalars"]) == pytest.approx(float(steps[k]["eta"]),
                                                                                    rel=1e-5, abs=1e-9)
    # every fail-safe mode transition is in the event log, once
    texts = texts_of(ev[f"/{layout.CONTROL_EVENTS}:TextLog:text"])
    assert len(texts) == len(summary["transitions"])
    for tr, text in zip(summary["transitions"], texts, strict=True):
        assert f"{tr['from_mode']} -> {tr['to_mode']}" in text

    # the shared wall-clock axis carries both processes
    assert wall[f"/{layout.FACE_PRESENT}:Scalars:scalars"].notna().sum() == len(records)
    assert wall[f"/{layout.ETA}:Scalars:scalars"].notna().sum() == len(steps)
