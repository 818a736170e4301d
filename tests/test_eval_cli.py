"""``hmvfas eval blinks|events`` end to end on synthetic videos with a fake face stage: scores, JSON, plots,
--jobs, and one-line errors with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bridge.cli import build_parser, main
from dms.eval import jobs as eval_jobs
from tests.test_eval_fakes import FakeFace, write_video


@pytest.fixture(autouse=True)
def fake_face(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(eval_jobs, "FaceStageFactory", lambda config, device=None: FakeFace())


def _row(frame: int, blink: int) -> str:
    return f"{frame}:{blink}:X:X:X:X:X:1:1:1:1:1:1:1:1:1:1:1:1"


@pytest.fixture
def clips(tmp_path: Path) -> Path:
    """Two 300-frame videos with .tag files (frame N = video frame N - 1) and .csv yawn labels.

    a.avi: blinks at video frames 80-85 and 150-155 (both labelled), an unlabelled closure at 220-224;
      yawn 100-139 labelled 3.30-4.70 s (frames 99-141).
    b.avi: a blink at 20-24 before the annotated span (tag IDs 31..300), one at 120-125 (labelled).
    """
    d = tmp_path / "clips"
    (d / "sub").mkdir(parents=True)
    a_closed = set(range(80, 86)) | set(range(150, 156)) | set(range(220, 225))
    write_video(d / "a.avi", 300, a_closed, set(range(100, 140)))
    write_video(d / "sub" / "b.avi", 300, set(range(20, 25)) | set(range(120, 126)), set())
    a_blinks = {f: 0 for f in range(81, 87)} | {f: 1 for f in range(151, 157)}
    (d / "a.tag").write_text("#start\n" + "\n".join(_row(n, a_blinks.get(n, -1)) for n in range(1, 301)) + "\n#end\n")
    b_blinks = {f: 0 for f in range(121, 127)}
    (d / "sub" / "b.tag").write_text(
        "#start\n" + "\n".join(_row(n, b_blinks.get(n, -1)) for n in range(31, 301)) + "\n#end\n"
    )
    (d / "a.csv").write_text("start_s,end_s,kind\n3.30,4.70,yawn\n2.0,2.1,blink\n")
    return d


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main(argv) == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out)
    return out


def test_blinks_span_and_per_event_json(clips: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(capsys, ["eval", "blinks", str(clips), "--json"])
    a, b = doc["clips"]  # type: ignore[misc]
    assert a["name"] == "a.avi" and b["name"] == "b.avi"
    # a: 2 matched, the closure at 220-224 is an extra detection
    assert (a["true_events"], a["detected_events"], a["matched"]) == (2, 3, 2)
    assert [(e["onset_frame"], e["last_frame"]) for e in a["labelled"]] == [(80, 85), (150, 155)]
    assert [(e["onset_frame"], e["last_frame"]) for e in a["detected"]] == [(80, 85), (150, 155), (220, 224)]
    assert a["unmatched_detected"] == [2] and a["unmatched_labelled"] == []
    assert a["detected"][2]["onset_s"] == pytest.approx(220 / 30) and a["detected"][2]["offset_s"] == pytest.approx(
        225 / 30
    )
    # b: the blink at 20-24 lies before the span (tag IDs from 31 = video frame 30): not scored
    assert b["span"]["first_frame"] == 30 and b["excluded_detected"] == [0]
    assert (b["true_events"], b["detected_events"], b["matched"], b["precision"]) == (1, 1, 1, 1.0)
    assert doc["overall"]["precision"] == pytest.approx(3 / 4) and doc["overall"]["recall"] == 1.0  # type: ignore[index]
    assert doc["settings"] == {"kinds": ["blink", "long_closure"], "mapping": "ids", "slack_frames": 3}


def test_blinks_text_names_the_worst_clip(clips: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "blinks", str(clips)]) == 0
    out = capsys.readouterr().out
    worst = out[out.index("worst clips:") :]
    assert "a.avi  F1 0.800" in worst and "extra:  blink frames 220-224 (7.33-7.50 s)" in worst
    assert "b.avi" not in worst


def test_events_yawn_against_csv(clips: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(
        capsys, ["eval", "events", str(clips / "a.avi"), "--labels", str(clips / "a.csv"), "--kind", "yawn", "--json"]
    )
    (clip,) = doc["clips"]  # type: ignore[misc]
    assert [(e["onset_frame"], e["last_frame"], e["kind"]) for e in clip["labelled"]] == [(99, 141, "yawn")]
    assert [(e["onset_frame"], e["last_frame"], e["kind"]) for e in clip["detected"]] == [(100, 139, "yawn")]
    assert clip["matches"] == [{"label": 0, "detection": 0}] and clip["f1"] == 1.0
    # a folder: the .csv beside a.avi (b.avi has none); the blink row counts with --kind blink
    doc = _json(capsys, ["eval", "events", str(clips), "--kind", "blink", "--json"])
    (clip,) = doc["clips"]  # type: ignore[misc]
    assert clip["name"] == "a.avi" and clip["true_events"] == 1 and clip["detected_events"] == 3
    assert clip["matches"] == [] and clip["unmatched_labelled"] == [0]  # 2.0-2.1 s = frames 60-63: no closure there


def test_jobs_give_the_same_json(clips: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = _json(capsys, ["eval", "blinks", str(clips), "--json"])
    two = _json(capsys, ["eval", "blinks", str(clips), "--json", "--jobs", "2"])
    assert one == two


def test_slack_and_mapping_options(clips: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # a label at video frames 90-94, 5 frames after the detection at 80-85: a slack of 5 joins them, 4 does not
    (clips / "late.tag").write_text(
        "#start\n" + "\n".join(_row(n, 0 if 91 <= n <= 95 else -1) for n in range(1, 301)) + "\n#end\n"
    )
    base = ["eval", "blinks", str(clips / "a.avi"), "--labels", str(clips / "late.tag"), "--json"]
    assert _json(capsys, [*base, "--slack-frames", "4"])["clips"][0]["matched"] == 0  # type: ignore[index]
    assert _json(capsys, [*base, "--slack-frames", "5"])["clips"][0]["matched"] == 1  # type: ignore[index]
    doc = _json(capsys, [*base, "--mapping", "rows"])
    assert doc["settings"]["mapping"] == "rows"  # type: ignore[index]


def test_plots_one_png_per_clip(clips: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "plots"
    assert main(["eval", "blinks", str(clips), "--plots", str(out)]) == 0
    assert "plots: 2 PNG in" in capsys.readouterr().out
    files = sorted(p.name for p in out.iterdir())
    assert files == ["a.png", "b.png"]  # no temporary files left
    for f in files:
        data = (out / f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["eval", "blinks", "{d}/nope"], "no such file or directory"),
        (["eval", "blinks", "{d}/sub/b.tag"], "no videos with a .tag file beside them"),
        (["eval", "blinks", "{d}", "--labels", "{d}/a.tag"], "--labels needs PATH to be one video"),
        (["eval", "blinks", "{d}/a.avi", "--labels", "{d}/missing.tag"], "no such label file"),
        (["eval", "blinks", "{d}/a.avi", "--labels", "{d}/corrupt.tag"], "corrupt.tag:2: not a tag row"),
        (
            ["eval", "blinks", "{d}/a.avi", "--labels", "{d}/long.tag"],
            "the tag annotates 1000 frames but the video has 300",
        ),
        (
            ["eval", "events", "{d}/a.avi", "--labels", "{d}/nan.csv", "--kind", "yawn"],
            "nan.csv:1: start_s and end_s must be finite",
        ),
        (["eval", "events", "{d}/a.avi", "--labels", "{d}/late.csv", "--kind", "yawn"], "starts after the video"),
        (["eval", "events", "{d}/a.avi", "--labels", "{d}/a.csv", "--kind", "sneeze"], "unknown event kind sneeze"),
        (["eval", "events", "{d}/a.avi", "--labels", "{d}/a.tag", "--kind", "yawn"], "a .tag file labels blinks"),
    ],
)
def test_bad_input_one_line_exit_2(
    clips: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    (clips / "corrupt.tag").write_text("#start\n1:x:X\n#end\n")
    (clips / "long.tag").write_text("#start\n" + "\n".join(_row(n, -1) for n in range(1, 1001)) + "\n#end\n")
    (clips / "nan.csv").write_text("nan,1\n")
    (clips / "late.csv").write_text("11.0,12.0\n")
    assert main([a.replace("{d}", str(clips)) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hmvfas eval: error: ") and message in err[0], err


@pytest.mark.parametrize("bad", [["--jobs", "0"], ["--slack-frames", "-1"], ["--mapping", "frames"]])
def test_bad_option_values(clips: Path, capsys: pytest.CaptureFixture[str], bad: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["eval", "blinks", str(clips), *bad])
    assert exc.value.code == 2


@pytest.mark.parametrize("what", ["blinks", "events"])
def test_help_lists_every_option(what: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", what, "--help"])
    text = capsys.readouterr().out
    for opt in ("--labels", "--mapping", "--slack-frames", "--json", "--plots", "--jobs", "--device", "--config"):
        assert opt in text
    assert ("--kind" in text) == (what == "events")
    assert "annotated span" in text
