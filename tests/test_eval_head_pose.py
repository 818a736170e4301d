"""``hmvfas eval head-pose``: the scorer by hand (dms/eval/head_pose.py) and the command on a frames.csv."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main
from dms.eval.head_pose import PoseLabel, pose_class, read_labels, score_head_pose


def test_scores_by_hand() -> None:
    labels = [PoseLabel(str(i), y) for i, y in enumerate([-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 0.0])]
    preds = {"0": (-40.0, None), "1": (-20.0, None), "2": (-10.0, None), "3": (4.0, None), "4": (18.0, None),
             "5": (33.0, None), "6": (47.0, None)}  # fmt: skip
    s = score_head_pose(labels, preds, threshold_deg=22.5)
    err = np.array([5, 10, 5, 4, 3, 3, 2], dtype=float)
    assert (s.labelled, s.scored, s.unscored) == (8, 7, ["7"]) and s.coverage == pytest.approx(7 / 8)
    assert s.yaw.mae_deg == pytest.approx(err.mean()) and s.yaw.rmse_deg == pytest.approx(math.sqrt((err**2).mean()))
    assert s.yaw.bias_deg == pytest.approx((5 + 10 + 5 + 4 + 3 + 3 + 2) / 7)
    want_r = np.corrcoef([-45, -30, -15, 0, 15, 30, 45], [-40, -20, -10, 4, 18, 33, 47])[0, 1]
    assert s.yaw.correlation == pytest.approx(want_r)
    # labelled -30 predicted -20: a "right" read as frontal; everything else in its class
    assert s.confusion["right"] == {"right": 1, "frontal": 1, "left": 0}
    assert s.confusion["left"] == {"right": 0, "frontal": 0, "left": 2}
    assert s.recall == {"right": 0.5, "frontal": 1.0, "left": 1.0}
    assert s.balanced_accuracy == pytest.approx(2.5 / 3)
    assert s.yaw.by_label["-30"] == {"n": 1, "mae_deg": 10.0, "mean_predicted_deg": -20.0}
    assert s.pitch is None
    assert pose_class(-22.5, 22.5) == "frontal" and pose_class(-22.6, 22.5) == "right"
    assert pose_class(23.0, 22.5) == "left"


def test_label_files_and_their_errors(tmp_path: Path) -> None:
    good = tmp_path / "l.csv"
    good.write_text("# driver 1\nimage,yaw_deg,pitch_deg\nd1/a.jpg,-15,5\nb.png,30,\n")
    assert read_labels(good) == ("image", [PoseLabel("a.jpg", -15.0, 5.0), PoseLabel("b.png", 30.0, None)])
    for text, msg in (
        ("name,yaw\nx,1\n", "must name image or frame"),
        ("frame,yaw_deg\n1.5,3\n", "whole number"),
        ("frame,yaw_deg\n1,abc\n", "must be a number"),
        ("frame,yaw_deg\n1,400\n", r"\[-180, 180\]"),
        ("", "no labels"),
    ):
        good.write_text(text)
        with pytest.raises(Exception, match=msg):
            read_labels(good)


def test_the_command_scores_a_frames_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    labels = tmp_path / "labels.csv"
    labels.write_text("frame,yaw_deg,pitch_deg\n0,0,0\n1,30,10\n2,-30,-10\n3,45,0\n")
    frames = tmp_path / "frames.csv"
    frames.write_text(
        "frame_index,yaw_deg,pitch_deg,yaw_from_neutral_deg,pitch_from_neutral_deg\n"
        "0,2,1,0,0\n1,28,9,26,8\n2,-31,-12,-33,-13\n3,,,,\n"
    )
    assert main(["eval", "head-pose", str(labels), "--predictions", str(frames), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scored"] == 3 and out["unscored"] == ["3"] and out["yaw"]["mae_deg"] == pytest.approx(5 / 3)
    assert out["pitch"]["mae_deg"] == pytest.approx(4 / 3) and out["balanced_accuracy"] == 1.0
    neutral = ["--column", "yaw_from_neutral_deg"]
    assert main(["eval", "head-pose", str(labels), "--predictions", str(frames), *neutral]) == 0
    text = capsys.readouterr().out
    assert "MAE 2.33 deg" in text and "balanced accuracy: 1.00" in text  # errors 0, 4, 3 (neutral columns): 7 / 3
    assert main(["eval", "head-pose", str(tmp_path / "none.csv"), "--predictions", str(frames)]) == 2
    assert "hmvfas eval: error: cannot read labels" in capsys.readouterr().err
