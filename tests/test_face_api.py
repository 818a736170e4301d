"""The face API: the README's example runs as written, and detect_for_video enforces increasing timestamps."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest

from models.errors import ModelError

ROOT = Path(__file__).resolve().parents[1]


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Face API") :]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match is not None, "README: no python example under ### Face API"
    return match.group(1)


def test_readme_face_api_example_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # the example opens sample_videos/... relative to the repository root
    out = io.StringIO()
    scope: dict[str, object] = {}
    with contextlib.redirect_stdout(out):
        exec(compile(_readme_example(), "README.md", "exec"), scope)
    printed = out.getvalue()
    assert "(478, 3) (478, 3)" in printed and "(80, 2) (71, 2)" in printed
    result = scope["result"]
    # the example's values are the real ones: normalised = px / frame size, iris centres = landmarks 468 / 473
    w, h = result.frame_wh  # type: ignore[attr-defined]
    assert (w, h) == (360, 288)
    lm, norm = result.landmarks, result.landmarks_norm  # type: ignore[attr-defined]
    np.testing.assert_allclose(norm * np.array([w, h, w]), lm)
    np.testing.assert_array_equal(result.right_iris_px[0], lm[468, :2])  # type: ignore[attr-defined]
    np.testing.assert_array_equal(result.iris_px, lm[[468, 473], :2])  # type: ignore[attr-defined]
    box = result.box_xyxy  # type: ignore[attr-defined]
    assert box[0] <= lm[:, 0].min() + 1e-9 and lm[:, 0].max() <= box[2] + 1e-9


def test_detect_for_video_requires_increasing_integer_timestamps() -> None:
    from dms.face import FaceStage, FaceStageConfig

    stage = FaceStage(FaceStageConfig(), device="cpu")
    frame = np.zeros((120, 160, 3), np.uint8)
    assert not stage.detect_for_video(frame, 10).face_present  # a black frame: a defined "no face" result
    with pytest.raises(ModelError, match="must increase: 10 after 10"):
        stage.detect_for_video(frame, 10)
    with pytest.raises(ModelError, match="integer"):
        stage.detect_for_video(frame, 20.5)  # type: ignore[arg-type]
    stage.reset()  # a new stream may start again at 0
    assert stage.detect_for_video(frame, 0).reason == "no face detected"
