"""The real clips through the project's face stage: blink F1 against the ZJU labels, no yawns on GRID, and a
lower reaction time on an alert clip than on a clip with long closures.

The face stage runs once per clip (module-scoped cache); everything else reuses its results.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from dms import eval_blinks, eval_cli
from dms.errors import DmsError
from dms.estimator import FuzzyReactionEstimator
from dms.eval_blinks import ClipScore, rebuilt_frames, score_clip
from dms.features import compute_frame_features
from dms.temporal import DriverEvent, DriverMonitor
from models.types import FrameResult

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
VIDEOS = DATA / "videos"
ZJU = ("000003M_FNN.avi", "000003M_UNN.avi", "000009M_FTN.avi")
GRID = ("bbaf2n.mpg", "id2_vcd_swwp2s.mpg")

Results = dict[str, list[tuple[int, float, FrameResult]]]

# The face stage refines the eye contours with MediaPipe's iris model (FaceStageConfig.refine_eyes, default on).
# Without it, FaceMesh v1's eye points move by only 0-8 % of the open-eye EAR in the labelled blinks and no
# detector reaches the goals below (see /work/agent-notes/features-to-face-stage.md).


@pytest.fixture(scope="module")
def results() -> Results:
    """(video index, timestamp s, FrameResult) for every rebuilt frame of each clip, face stage run once."""
    from dms.face import FaceStage, FaceStageConfig

    out: Results = {}
    for name in ZJU + GRID:
        path = VIDEOS / name
        fps = eval_blinks._video_fps(path)
        stage = FaceStage(FaceStageConfig(), device="cpu")
        rows: list[tuple[int, float, FrameResult]] = []
        res: FrameResult | None = None
        for index, image, fresh in rebuilt_frames(path):
            if fresh or res is None:
                res = stage.process(image)
            rows.append((index, index / fps, res))
        out[name] = rows
    return out


def _replay(rows: list[tuple[int, float, FrameResult]]) -> eval_blinks.FrameProcessor:
    by_index = {i: r for i, _, r in rows}

    def process(index: int, image: np.ndarray) -> FrameResult:
        return by_index[index]

    return process


@pytest.fixture(scope="module")
def scores(results: Results) -> list[ClipScore]:
    return [score_clip(VIDEOS / name, _replay(results[name])) for name in ZJU]


def _run(rows: list[tuple[int, float, FrameResult]]) -> tuple[list[float | None], list[DriverEvent]]:
    mon = DriverMonitor()
    est = FuzzyReactionEstimator.from_toml()
    rs: list[float | None] = []
    events: list[DriverEvent] = []
    for index, t, res in rows:
        f = compute_frame_features(res)
        s = mon.update(t, f, index)
        events.extend(s.new_events)
        rs.append(est.estimate(s, f).reaction_time_s)
    events.extend(mon.finish(rows[-1][1]))
    return rs, events


def test_face_found_in_every_clip(results: Results) -> None:
    for name, rows in results.items():
        present = sum(r.face_present for _, _, r in rows)
        assert present >= 0.95 * len(rows), name


def test_blink_f1_goal(scores: list[ClipScore]) -> None:
    """Goal of issue 4: overall event F1 >= 0.95 (the EAR < 0.85 x median peer scores 0.86)."""
    overall = eval_blinks.overall(scores)
    detail = {s.name: (s.detected, s.labelled) for s in scores}
    assert overall["f1"] >= 0.95, detail


def test_grid_clips_give_no_yawn(results: Results) -> None:
    for name in GRID:
        _, events = _run(results[name])
        assert [e for e in events if e.kind == "yawn"] == [], name


def test_reaction_time_alert_lower_than_long_closures(results: Results) -> None:
    """000003M_FNN (alert, three normal blinks) against 000009M_FTN (two ~0.7 s closures)."""
    r_alert, ev_alert = _run(results["000003M_FNN.avi"])
    r_drowsy, ev_drowsy = _run(results["000009M_FTN.avi"])
    assert not [e for e in ev_alert if e.kind == "long_closure"]
    assert len([e for e in ev_drowsy if e.kind == "long_closure"]) >= 1
    alert = np.array([r for r in r_alert if r is not None])
    drowsy = np.array([r for r in r_drowsy if r is not None])
    assert len(alert) > 30 and len(drowsy) > 30
    assert float(np.median(alert)) < 0.4  # about 0.2 s for an alert driver
    assert float(np.median(drowsy)) >= 1.0
    assert float(np.median(drowsy)) > float(np.median(alert)) + 0.5


def test_cli_json_on_one_clip(
    results: Results, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # the CLI's own face stage would repeat the fixture's work: replay the cached results instead
    monkeypatch.setattr(
        eval_blinks, "face_stage_processor", lambda device, config=None: _replay(results["000003M_FNN.avi"])
    )
    parser = argparse.ArgumentParser(prog="hmvfas")
    eval_cli.register(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(["eval", "blinks", str(VIDEOS / "000003M_FNN.avi"), "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    (clip,) = doc["clips"]
    assert clip["name"] == "000003M_FNN.avi" and clip["true_blinks"] == 3
    assert set(doc["overall"]) == {"precision", "recall", "f1"}
    bad = parser.parse_args(["eval", "blinks", str(DATA / "images")])
    with pytest.raises(DmsError, match="no videos with a .tag"):
        bad.func(bad)
