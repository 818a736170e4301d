"""Blink F1 on the shared ZJU clips on every path of the face networks (issue 20: "Blink F1 0.960 on the shared
clips with every path"): the attention mesh as one native operator and the eager modules with native blocks at
every instruction-set level this CPU runs, and torch's operators. The default path is chosen by measurement
(models/path_choice.py), so on another CPU the default is another of these: each must give the same events.

The expectation is the one of tests/test_eval_blinks_real.py (the labelled blinks, 12 labelled, 13 detected, 12
matched: F1 = 2 * (12/13) / (12/13 + 1)), not a comparison between paths.
"""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path

import numpy as np
import pytest

from dms.eval import blinks as eval_blinks
from dms.eval.blinks import LabelSpec, rebuilt_frames, score_trace, trace_clip
from models import native
from models.path_choice import BLOCKS, NATIVE, TORCH
from models.types import FrameResult
from tests.data_paths import SHARED_DATA
from tests.model_support import kernel_level

VIDEOS = SHARED_DATA / "videos"
ZJU = ("000003M_FNN.avi", "000003M_UNN.avi", "000009M_FTN.avi")
EXPECTED_COUNTS = [(3, 3, 3), (5, 5, 5), (4, 5, 4)]  # (labelled, detected, matched) per clip


LEVELS = native.runnable_isas()
VARIANTS = [(path, level) for path in (NATIVE, BLOCKS) for level in LEVELS] + [(TORCH, "")]


pytestmark = pytest.mark.usefixtures("native_loaded")  # tests/conftest.py


def _results(path: Path, forced: str) -> dict[int, FrameResult]:
    from dms.face import FaceStage, FaceStageConfig

    stage = FaceStage(FaceStageConfig(native_kernels=forced), device="cpu")
    record = stage.path_record()
    assert record is not None and record["chosen_by"] == "config"
    out: dict[int, FrameResult] = {}
    res: FrameResult | None = None
    for index, image, fresh in rebuilt_frames(path):
        if fresh or res is None:
            res = stage.process(image)
        out[index] = res
    return out


@pytest.mark.parametrize(("path", "level"), VARIANTS, ids=lambda v: v or "-")
def test_blink_f1_on_every_path(path: str, level: str) -> None:
    if not VIDEOS.is_dir():
        pytest.skip(f"labelled clips not found: {VIDEOS}")
    scores = []
    with kernel_level(level) if level else nullcontext():
        if level:
            assert native.active_isa() == level
        for name in ZJU:
            by_index = _results(VIDEOS / name, path)

            def process(index: int, image: np.ndarray, by_index: dict[int, FrameResult] = by_index) -> FrameResult:
                return by_index[index]

            trace = trace_clip(VIDEOS / name, process)
            scores.append(score_trace(trace, LabelSpec(str((VIDEOS / name).with_suffix(".tag")))))
    counts = [(s.true_events, s.scored_detections, s.matched) for s in scores]
    assert counts == EXPECTED_COUNTS, (path, level, counts)
    assert eval_blinks.overall(scores)["f1"] == pytest.approx(2 * (12 / 13) / (12 / 13 + 1))
