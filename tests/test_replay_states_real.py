"""Recorded driver states on real video through the controller (issue 14): ``hmvfas dms`` on the shipped
``sample_videos/grid_joined_covered.mp4``, then its ``frames.csv`` replayed by ``simulate --reaction-trace`` (and
``control --reaction-trace``).

What the controller does in the covered stretch (1.6 s without a face, ``unobserved`` from 1 s into it): R is
unknown from the first covered frame (reason no_face), so the controller is in fail-safe with eta = 1 for the
whole stretch; the ``unobserved`` state asks for the authority floor eta_unobserved = 1, which fail-safe already
gives. Neither state is unresponsive, so no minimum-risk manoeuvre and no hazard. When the face is back R is known
again at once and the controller returns to normal with the R-based eta (no warning, no floor). On this clip the
states therefore change no step against a schema-1 replay of the same R (tested).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from control.config import load_config
from control.response import authority_floor
from control.scenarios import build_scenarios
from control.simulate import run
from control.types import MODES
from dms.config import load_config as load_dms_config
from dms.outputs import read_frames_csv
from dms.pipeline import DmsPipeline
from dms.session import SessionOptions, parse_source, run_session
from tests.data_paths import SAMPLES

DT = 0.01


@pytest.fixture(scope="module")
def frames_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("covered")
    cfg = load_dms_config(None)
    src = parse_source(str(SAMPLES / "grid_joined_covered.mp4"))
    run_session(src, cfg, SessionOptions(out_dir=out), pipeline=DmsPipeline(cfg, device="cpu"))
    return out / "frames.csv"


def _covered(frames: Path) -> tuple[float, float, float]:
    """(first no-face time, first unobserved time, face back) from dms's own rows (times from the first row)."""
    recs = read_frames_csv(frames)
    t0 = recs[0].timestamp_s
    gone = [r.timestamp_s - t0 for r in recs if not r.face_present]
    unobs = [r.timestamp_s - t0 for r in recs if r.unobserved]
    back = min(r.timestamp_s - t0 for r in recs if r.face_present and r.timestamp_s - t0 > gone[-1])
    assert gone and unobs and max(gone) - min(gone) < 2.0  # one stretch of ~1.6 s
    return min(gone), min(unobs), back


def test_covered_camera_replayed_through_the_controller(frames_csv: Path, tmp_path: Path) -> None:
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[sim]\nduration_s = 10.0\n")  # the clip is 10.6 s long
    cfg = load_config(cfg_path)
    gone_s, unobs_s, back_s = _covered(frames_csv)
    assert 5.5 <= gone_s <= 6.5 and 0.9 <= unobs_s - gone_s <= 1.1 and 1.4 <= back_s - gone_s <= 1.8
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames_csv)
    assert sc.conditions is not None
    sim = run(sc, "a-ftsmc", cfg)
    k_gone, k_unobs, k_back = (round(t / DT) for t in (gone_s, unobs_s, back_s))
    modes = [MODES[m] for m in sim.modes]
    # covered: R unknown -> fail-safe, eta = 1, for every step of the stretch
    assert set(modes[k_gone:k_back]) == {"failsafe"} and set(sim["eta"][k_gone:k_back]) == {1.0}
    # unobserved from 1 s in until the face is back: the condition says so, and its floor is full authority
    unobserved = [k for k in range(sim.n) if (c := sc.conditions[k]) is not None and c.unobserved]
    assert unobserved == list(range(k_unobs, k_back))
    assert {authority_floor(sc.conditions[k], cfg.response) for k in unobserved} == {(1.0, "unobserved")}
    # no MRM, no hazard anywhere; normal again at the first step with the face back
    assert "mrm" not in modes and "held_stop" not in modes and not sim.hazard.any()
    assert modes[k_back] == "normal" and modes[k_back - 1] == "failsafe"
    assert sim["eta"][k_back] < 1.0
    # the same R without the states (a schema-1 trace): the very same run, step by step
    with frames_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    old = tmp_path / "old.csv"
    with old.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["timestamp_s", "reaction_time_s"])
        w.writerows([r["timestamp_s"], r["reaction_time_s"]] for r in rows)
    (sc1,) = build_scenarios("eq62", cfg, reaction_trace=old)
    assert sc1.conditions is None
    sim1 = run(sc1, "a-ftsmc", cfg)
    for name in ("eta", "gap_m", "a_applied_mps2"):
        assert np.array_equal(sim[name], sim1[name]), name
    assert np.array_equal(sim.modes, sim1.modes)


def test_control_replay_of_the_covered_clip_matches_simulate(frames_csv: Path, tmp_path: Path) -> None:
    from bridge.controller_main import replay_control

    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[sim]\nduration_s = 10.0\n")
    cfg = load_config(cfg_path)
    (sc,) = build_scenarios("eq62", cfg, reaction_trace=frames_csv)
    sim = run(sc, "a-ftsmc", cfg)
    assert replay_control(frames_csv, out=tmp_path / "out", config=cfg_path) == 0
    with (tmp_path / "out" / "control_trace.csv").open(newline="") as fh:
        ctl = list(csv.DictReader(fh))
    assert [r["mode"] for r in ctl] == [MODES[m] for m in sim.modes[: len(ctl)]]
    assert [float(r["eta"]) for r in ctl] == sim["eta"][: len(ctl)].tolist()
    assert {r["warning_level"] for r in ctl} <= {"none", ""}
