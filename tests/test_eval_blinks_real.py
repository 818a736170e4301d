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

from dms.errors import DmsError
from dms.estimator import FuzzyReactionEstimator
from dms.eval import blinks as eval_blinks
from dms.eval import cli as eval_cli
from dms.eval import jobs as eval_jobs
from dms.eval.blinks import ClipScore, ClipTrace, LabelSpec, labels_from_tag, rebuilt_frames, score_trace, trace_clip
from dms.eval.match import match_events
from dms.features import compute_frame_features
from dms.labels import read_tag
from dms.state.temporal import DriverEvent, DriverMonitor
from models.types import FrameResult
from tests.data_paths import SHARED_DATA

DATA = SHARED_DATA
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
    if not VIDEOS.is_dir():
        pytest.skip(f"labelled clips not found: {VIDEOS}")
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
def traces(results: Results) -> dict[str, ClipTrace]:
    return {name: trace_clip(VIDEOS / name, _replay(results[name])) for name in ZJU}


@pytest.fixture(scope="module")
def scores(traces: dict[str, ClipTrace]) -> list[ClipScore]:
    return [score_trace(traces[name], LabelSpec(str((VIDEOS / name).with_suffix(".tag")))) for name in ZJU]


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
    """Goal of issue 4: overall event F1 >= 0.95 (the EAR < 0.85 x median peer scores 0.86); issue 16: the
    annotated-span protocol keeps today's 0.960 (12 labelled, 13 detected, 12 matched) on the shared clips."""
    overall = eval_blinks.overall(scores)
    detail = {s.name: (s.detected, s.labelled) for s in scores}
    assert overall["f1"] >= 0.95, detail
    assert [(s.true_events, s.scored_detections, s.matched) for s in scores] == [(3, 3, 3), (5, 5, 5), (4, 5, 4)]
    assert overall["f1"] == pytest.approx(2 * (12 / 13) / (12 / 13 + 1)), detail  # 0.960
    # the one extra detection is the closure starting two frames before the end of 000009M_FTN
    ftn = scores[2]
    (extra,) = ftn.match.unmatched_detected
    assert ftn.detected[extra].onset_frame >= ftn.video_frames - 3


def _write_tag(path: Path, source: Path, drop_first: int = 0, drop_every: int = 0) -> Path:
    """``source`` without its first ``drop_first`` rows and/or every ``drop_every``-th row (IDs kept)."""
    lines = source.read_text().splitlines()
    i, j = lines.index("#start"), lines.index("#end")
    rows = lines[i + 1 + drop_first : j]
    if drop_every:
        rows = [r for q, r in enumerate(rows) if q % drop_every != drop_every - 1]
    path.write_text("\n".join([*lines[: i + 1], *rows, *lines[j:]]) + "\n")
    return path


def test_trimmed_tag_blink_before_span_is_not_a_false_positive(traces: dict[str, ClipTrace], tmp_path: Path) -> None:
    """000003M_FNN's tag without its first 31 rows: annotation from ID 32, so the real blink at tag frames 24-30
    lies before the span. Its detection is not scored (it was a false positive without the span rule), and
    the remaining IDs map to the same video frames as in the full tag."""
    name = "000003M_FNN.avi"
    full_tag = (VIDEOS / name).with_suffix(".tag")
    trimmed = _write_tag(tmp_path / "000003M_FNN.tag", full_tag, drop_first=31)
    tag = read_tag(trimmed)
    assert (tag.first_id, tag.last_id, tag.frames, tag.blinks) == (32, 142, 111, ((79, 85), (133, 139)))
    trace = traces[name]
    full = labels_from_tag(read_tag(full_tag), trace.video_frames, "ids")
    cut = labels_from_tag(tag, trace.video_frames, "ids")
    assert cut.intervals == full.intervals[1:]  # same video frames: (82, 88) and (139, 145)
    assert [(i.onset_frame, i.last_frame) for i in cut.intervals] == [(82, 88), (139, 145)]
    assert cut.span.first_frame == round(31 * 149 / 142) == 33
    rows = labels_from_tag(tag, trace.video_frames, "rows")  # T = 111 rows: round((N - 1) 149 / 111), late
    assert [(i.onset_frame, i.last_frame) for i in rows.intervals] == [(105, 113), (148, 148)]

    s = score_trace(trace, LabelSpec(str(trimmed)))
    assert s.detected[0].onset_frame < cut.span.first_frame  # the detected blink at video frames 26-29
    assert s.match.excluded_detected == (0,)
    assert (s.true_events, s.scored_detections, s.matched, s.precision, s.recall) == (2, 2, 2, 1.0, 1.0)
    # the old protocol (every detection scored) counted it as a false positive
    old = match_events(s.detected, s.labelled, None, 3)
    assert old.unmatched_detected == (0,)


def test_mapping_ids_vs_rows(traces: dict[str, ClipTrace], tmp_path: Path) -> None:
    """On the shared tags (IDs 1..T, no gaps) both mappings give the same labels and F1 0.960. With IDs that skip
    (every 10th row dropped) or start late (first 8 rows dropped) only the ID range keeps the labels in place."""

    def f1(mapping: eval_blinks.Mapping, drop_first: int = 0, drop_every: int = 0) -> float:
        out = []
        for name in ZJU:
            src = (VIDEOS / name).with_suffix(".tag")
            tag = (
                src if not (drop_first or drop_every) else _write_tag(tmp_path / src.name, src, drop_first, drop_every)
            )
            out.append(score_trace(traces[name], LabelSpec(str(tag)), mapping=mapping))
        return eval_blinks.overall(out)["f1"]

    full = 2 * (12 / 13) / (12 / 13 + 1)
    assert f1("ids") == pytest.approx(full) and f1("rows") == pytest.approx(full)
    assert f1("ids", drop_every=10) == pytest.approx(full)
    assert f1("rows", drop_every=10) < 0.7
    # 8 rows dropped also cuts into 000009M_FTN's first blink (tag 3-23), whose detection then starts before the
    # span: 11 of 12 found with ids; rows loses more
    assert f1("ids", drop_first=8) == pytest.approx(11 / 12)
    assert f1("rows", drop_first=8) < f1("ids", drop_first=8) - 0.1  # rows moves the labels after the late start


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
    assert float(np.median(drowsy)) >= 0.9  # about 1 s (0.99 with the attention mesh, 1.0+ with FaceMesh + iris)
    assert float(np.median(drowsy)) > float(np.median(alert)) + 0.5


def test_cli_json_on_one_clip(
    results: Results, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # the CLI's own face stage would repeat the fixture's work: replay the cached results instead
    monkeypatch.setattr(
        eval_jobs, "FaceStageFactory", lambda config, device=None: lambda: _replay(results["000003M_FNN.avi"])
    )
    parser = argparse.ArgumentParser(prog="hmvfas")
    eval_cli.register(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(["eval", "blinks", str(VIDEOS / "000003M_FNN.avi"), "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    (clip,) = doc["clips"]
    assert clip["name"] == "000003M_FNN.avi" and clip["true_events"] == 3 and clip["matched"] == 3
    assert [m["label"] for m in clip["matches"]] == [0, 1, 2]
    assert set(doc["overall"]) == {"precision", "recall", "f1"}
    bad = parser.parse_args(["eval", "blinks", str(DATA / "images")])
    with pytest.raises(DmsError, match="no videos with a .tag"):
        bad.func(bad)


def test_csv_labels_score_like_the_tag(traces: dict[str, ClipTrace], tmp_path: Path) -> None:
    """The tag's blinks written as a CSV of seconds (frame / fps) give the same matches on every clip."""
    for name in ZJU:
        trace = traces[name]
        by_tag = score_trace(trace, LabelSpec(str((VIDEOS / name).with_suffix(".tag"))))
        csv = tmp_path / f"{Path(name).stem}.csv"
        rows = [f"{iv.onset_frame / trace.fps!r},{iv.last_frame / trace.fps!r},blink" for iv in by_tag.labelled]
        csv.write_text("start_s,end_s,kind\n" + "\n".join(rows) + "\n")
        by_csv = score_trace(trace, LabelSpec(str(csv)))
        assert by_csv.labelled == by_tag.labelled, name
        assert by_csv.match == by_tag.match, name
