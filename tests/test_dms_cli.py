"""``hmvfas dms`` as a real subprocess: outputs, bad input, and interruption by SIGINT / SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from bridge.cli import main as cli_main
from dms.outputs import read_frames_csv
from dms.records import PER_FRAME_COLUMNS
from tests.data_paths import SAMPLES

ROOT = Path(__file__).resolve().parents[1]
CLIP = SAMPLES / "id2_vcd_swwp2s.mpg"  # 75 frames, 25 fps
HMVFAS = [sys.executable, "-m", "bridge.cli"]


def _run(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*HMVFAS, "dms", *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_help_lists_options() -> None:
    r = _run("--help")
    assert r.returncode == 0
    for opt in ("--live", "--loop", "--out", "--config", "--device", "--jobs", "--json"):
        assert opt in r.stdout
    assert "--camera" not in r.stdout and "camera index" in r.stdout  # a bare integer SOURCE is a camera


def test_recorded_file_writes_outputs_and_json(tmp_path: Path) -> None:
    r = _run(CLIP, "--out", tmp_path, "--json", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["complete"] is True and summary["frames_processed"] == 75
    assert summary["latency_ms"]["p99"] is not None and summary["processing_fps"] > 0
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    rows = read_frames_csv(tmp_path / "frames.csv")
    assert [r.frame_index for r in rows] == list(range(75))
    assert isinstance(json.loads((tmp_path / "events.json").read_text()), list)
    assert r.stderr == ""  # not a terminal: no progress bar


def _bad_inputs(tmp: Path) -> dict[str, tuple[Path, str]]:
    (tmp / "empty").mkdir()
    (tmp / "zero.mp4").write_bytes(b"")
    (tmp / "text.mp4").write_text("this is not a video\n" * 20)
    full = tmp / "full.avi"
    w = cv2.VideoWriter(str(full), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (64, 48))
    for i in range(40):
        w.write(np.full((48, 64, 3), i * 6, np.uint8))
    w.release()
    data = full.read_bytes()
    (tmp / "cut.avi").write_bytes(data[: len(data) // 2])
    return {
        "missing": (tmp / "missing.mp4", "no such file"),
        "empty-dir": (tmp / "empty", "no videos or images"),
        "zero-byte": (tmp / "zero.mp4", "empty file"),
        "text-as-mp4": (tmp / "text.mp4", "cannot open video"),
        "truncated": (tmp / "cut.avi", "truncated"),
    }


def test_bad_inputs_give_one_line_error_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for name, (path, match) in _bad_inputs(tmp_path).items():
        code = cli_main(["dms", str(path), "--out", str(tmp_path / f"out_{name}")])
        err = capsys.readouterr().err
        assert code == 2, (name, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, (name, err)
        assert lines[0].startswith("hmvfas dms: error:") and match in lines[0], (name, lines)
    # the truncated file still got results for its decodable frames
    rows = read_frames_csv(tmp_path / "out_truncated" / "frames.csv")
    assert 1 <= len(rows) < 40


def test_backend_noise_does_not_break_the_one_line_error(tmp_path: Path) -> None:
    # OpenCV and FFmpeg log from C code straight to fd 2: only a subprocess sees that.
    text = tmp_path / "text.mp4"
    text.write_text("this is not a video\n" * 20)
    r = _run(text)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"hmvfas dms: error: cannot open video {text} (not a video OpenCV/FFmpeg can read, or corrupt)"
    ]
    for argv in (("57",), ("--camera", "57")):  # SOURCE 57 is camera 57; --camera is the old spelling
        r = _run(*argv)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [
            "hmvfas dms: error: cannot open camera 57 (no such device, or it is busy)"
        ], argv


def _wait_for_frames(summary: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        assert proc.poll() is None, proc.communicate()
        if summary.exists():
            try:
                if json.loads(summary.read_text())["frames_processed"] >= n:
                    return
            except json.JSONDecodeError:  # pragma: no cover - atomic writes make this impossible
                raise AssertionError("summary.json was read half-written") from None
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n} frames after {timeout_s} s")


@pytest.mark.parametrize(
    ("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"]
)
def test_interrupted_run_keeps_finished_frames_and_marks_summary_incomplete(
    tmp_path: Path, sig: signal.Signals, code: int
) -> None:
    cfg = tmp_path / "fast_checkpoints.toml"
    cfg.write_text("[pipeline]\ncheckpoint_s = 0.2\n")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*HMVFAS, "dms", str(CLIP), "--live", "--loop", "--out", str(out), "--config", str(cfg)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        _wait_for_frames(out / "summary.json", 30, proc)
        mid = read_frames_csv(out / "frames.csv")  # a checkpoint in the middle of the run is a complete file
        assert len(mid) >= 1 and [r.frame_index for r in mid] == sorted(r.frame_index for r in mid)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert f"interrupted by {sig.name}" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["stopped_by"] == sig.name
    rows = read_frames_csv(out / "frames.csv")
    assert len(rows) == summary["frames_processed"] >= len(mid)
    idx = [r.frame_index for r in rows]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    ts = [r.timestamp_s for r in rows]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))  # looping keeps the clock increasing
    assert "INCOMPLETE" in stdout
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temp files left behind


def test_print_config_round_trips(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["dms", "--print-config"]) == 0
    text = capsys.readouterr().out
    assert "[pipeline]" in text and "[temporal]" in text and "[face]" in text
    p = tmp_path / "all.toml"
    p.write_text(text)
    assert cli_main(["dms", "--print-config", "--config", str(p)]) == 0
    assert capsys.readouterr().out == text
    p.write_text("[pipeline]\nfase_mode = 'tracking'\n")
    assert cli_main(["dms", "--print-config", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert "unknown key" in err and len(err.strip().splitlines()) == 1


def test_cli_live_and_recorded_frames_csv_agree(tmp_path: Path) -> None:
    import csv

    rec, live = tmp_path / "rec", tmp_path / "live"
    per_frame = tmp_path / "per_frame.toml"  # the face mode in which a live run agrees with a recorded one
    per_frame.write_text('[pipeline]\nface_mode = "per_frame"\n')
    assert _run(CLIP, "--out", rec, "--config", per_frame).returncode == 0
    t0 = time.monotonic()
    r = _run(CLIP, "--live", "--out", live, "--json", "--config", per_frame)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["live"] is True and summary["frames_processed"] + summary["dropped_frames"] == 75
    assert time.monotonic() - t0 > 2.9  # 75 frames at 25 fps are released over 2.96 s of wall time

    def rows(p: Path) -> dict[str, dict[str, str]]:
        with (p / "frames.csv").open(newline="") as fh:
            return {row["frame_index"]: row for row in csv.DictReader(fh)}

    a, b = rows(rec), rows(live)
    assert len(a) == 75 and set(b) <= set(a) and len(b) >= 1
    for idx, row in b.items():
        assert {c: row[c] for c in PER_FRAME_COLUMNS} == {c: a[idx][c] for c in PER_FRAME_COLUMNS}, idx


def test_set_overrides_go_through_the_config_loader(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["dms", "--print-config", "--set", "face.max_faces=2", "--set", "pipeline.device=cpu"]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data["face"]["max_faces"] == 2 and data["pipeline"]["device"] == "cpu"
    assert cli_main(["dms", "--print-config", "--set", "pipeline.device=tpu"]) == 2
    err = capsys.readouterr().err
    assert "pipeline.device must be one of auto, cpu, cuda" in err and len(err.strip().splitlines()) == 1
