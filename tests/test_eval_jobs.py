"""--jobs across clips: worker processes give the same traces and reports as one process; the progress bar."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from dms.errors import DmsError
from dms.eval.blinks import BLINK_KINDS, LabelSpec, score_trace
from dms.eval.jobs import run_traces
from dms.eval.report import report_json
from dms.state.temporal import TemporalConfig
from tests.data_paths import SHARED_DATA
from tests.test_eval_fakes import FakeFace, write_video

VIDEOS = SHARED_DATA / "videos"


def _synthetic(tmp_path: Path) -> list[Path]:
    out = []
    for k in range(3):
        closed = {f for b in range(70 + 10 * k, 280, 45) for f in range(b, b + 4 + k)}
        out.append(write_video(tmp_path / f"s{k}.avi", 300, closed, set()))
    return out


def test_jobs_identical_on_synthetic_videos(tmp_path: Path) -> None:
    videos = _synthetic(tmp_path)
    one = run_traces(videos, FakeFace(), TemporalConfig(), jobs=1, progress=False)
    two = run_traces(videos, FakeFace(), TemporalConfig(), jobs=2, progress=False)
    assert [t.name for t in two] == ["s0.avi", "s1.avi", "s2.avi"]  # the order of the clips, not of completion
    assert one == two  # no NaN here (every frame has a face), so tuples compare exactly
    # the scripted closures are what was found: 5 blinks in each clip, lengths 4, 5 and 6 frames
    for k, t in enumerate(one):
        lengths = [e.last_frame - e.onset_frame + 1 for e in t.events if e.kind == "blink"]  # type: ignore[operator]
        assert lengths == [4 + k] * 5


def test_jobs_identical_on_real_clips() -> None:
    """The three ZJU clips through a fake face stage that depends on every decoded frame's content."""
    if not VIDEOS.is_dir():
        pytest.skip(f"labelled clips not found: {VIDEOS}")
    videos = [VIDEOS / n for n in ("000003M_FNN.avi", "000003M_UNN.avi", "000009M_FTN.avi")]
    docs = []
    for jobs in (1, 3):
        traces = run_traces(videos, FakeFace(from_content=True), TemporalConfig(), jobs=jobs, progress=False)
        scores = [
            score_trace(t, LabelSpec(str(v.with_suffix(".tag"))), BLINK_KINDS)
            for t, v in zip(traces, videos, strict=True)
        ]
        docs.append((json.dumps(report_json(scores)), json.dumps([t.efv for t in traces])))
    assert docs[0] == docs[1]
    clips = json.loads(docs[0][0])["clips"]
    assert sum(len(c["detected"]) for c in clips) > 3  # the fake's closures give events to compare


def test_a_failing_clip_raises_its_error(tmp_path: Path) -> None:
    good = _synthetic(tmp_path)[0]
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"not a video at all")
    for jobs in (1, 2):
        with pytest.raises(DmsError, match="broken.avi"):
            run_traces([good, bad], FakeFace(), TemporalConfig(), jobs=jobs, progress=False)
    with pytest.raises(DmsError, match="--jobs must be >= 1"):
        run_traces([good], FakeFace(), TemporalConfig(), jobs=0)


def test_progress_bar_on_a_terminal_and_quiet_otherwise(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    videos = _synthetic(tmp_path)[:2]
    run_traces(videos, FakeFace(), TemporalConfig(), jobs=1)  # stderr is captured: not a terminal
    assert capsys.readouterr().err == ""

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    for jobs in (1, 2):
        tty = Tty()
        monkeypatch.setattr("sys.stderr", tty)
        run_traces(videos, FakeFace(), TemporalConfig(), jobs=jobs)
        monkeypatch.undo()
        last = tty.getvalue().rstrip("\n").split("\r")[-1]
        assert last.startswith("eval 2 clips |########################| 600/600 100%"), last
