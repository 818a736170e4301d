"""Gaze from the iris centres and head pose (dms.gaze), against hand-computed angles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dms.features import FrameFeatures
from dms.gaze import eye_in_head_deg, frame_gaze, gaze_of
from models.types import FrameResult

GAIN = 2.5


def test_centred_iris_is_straight_ahead_and_offsets_follow_asin() -> None:
    a, b = np.array([100.0, 50.0]), np.array([130.0, 50.0])  # eye 30 px wide, centre (115, 50)
    assert eye_in_head_deg(a, b, np.array([115.0, 50.0]), GAIN) == (0.0, 0.0)
    # 3 px towards image right: asin(2.5 * 3 / 30) = asin(0.25) = 14.4775 deg; 3 px up: pitch +14.4775
    yaw, pitch = eye_in_head_deg(a, b, np.array([118.0, 47.0]), GAIN)
    assert yaw == pytest.approx(math.degrees(math.asin(0.25))) and pitch == pytest.approx(14.4775, abs=1e-4)
    assert eye_in_head_deg(a, b, np.array([200.0, 50.0]), GAIN)[0] == 90.0  # clipped
    assert math.isnan(eye_in_head_deg(a, a, np.array([115.0, 50.0]), GAIN)[0])


def test_a_rolled_head_measures_the_offset_along_the_eye_line() -> None:
    # eye line rotated 90 deg (image down): an iris 3 px further down the line is "towards the second corner"
    a, b = np.array([100.0, 50.0]), np.array([100.0, 80.0])
    yaw, pitch = eye_in_head_deg(a, b, np.array([100.0, 68.0]), GAIN)
    assert yaw == pytest.approx(math.degrees(math.asin(0.25))) and pitch == pytest.approx(0.0, abs=1e-12)


def _landmarks() -> np.ndarray:
    lm = np.zeros((468, 3))
    lm[33, :2], lm[133, :2] = (100.0, 50.0), (130.0, 50.0)
    lm[362, :2], lm[263, :2] = (170.0, 50.0), (200.0, 50.0)
    return lm


def test_gaze_is_head_pose_plus_the_mean_eye_angle() -> None:
    iris = np.array([[118.0, 50.0], [188.0, 50.0]])  # both 3 px right
    gz = gaze_of(_landmarks(), iris, 10.0, -5.0, GAIN)
    assert gz.source == "iris" and gz.eye_yaw_deg == pytest.approx(14.4775, abs=1e-4)
    assert gz.yaw_deg == pytest.approx(24.4775, abs=1e-4) and gz.pitch_deg == pytest.approx(-5.0)
    head = gaze_of(_landmarks(), None, 10.0, -5.0, GAIN)
    assert (head.yaw_deg, head.pitch_deg, head.source) == (10.0, -5.0, "head")
    assert gaze_of(_landmarks(), iris, math.nan, 0.0, GAIN).source == "none"


def test_frame_gaze_of_a_face_stage_result() -> None:
    f = FrameFeatures(0.3, 0.3, 0.3, 0.1, 1.0, 4.0, 2.0, 0.0)
    face = FrameResult(
        face_present=True, num_faces=1, landmarks=_landmarks(), iris_px=np.array([[115.0, 50], [185, 50]])
    )
    gz = frame_gaze(face, f, GAIN)
    assert (gz.yaw_deg, gz.pitch_deg, gz.source) == (4.0, 2.0, "iris")
    assert frame_gaze(FrameResult.no_face("x"), None, GAIN).source == "none"
