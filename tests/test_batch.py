"""Batch mode (``hmvfas dms FOLDER --jobs N``): failures reported, others finish."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from dms.batch.run import format_table, run_batch
from dms.config import load_config
from dms.errors import DmsError
from dms.outputs import read_frames_csv
from tests.data_paths import SAMPLES

ROOT = Path(__file__).resolve().parents[1]
def _excerpt(src: Path, dst: Path, n: int, size: tuple[int, int] | None = None) -> None:
    """The first ``n`` frames of ``src`` as an MJPG AVI at the source rate (short clips: fast tests), resized to
    ``size`` (w, h) when given."""
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS)
    ok, frame = cap.read()
    assert ok
    h, w = frame.shape[:2]
    w, h = size or (w, h)
    writer = cv2.VideoWriter(str(dst), cv2.VideoWriter.fourcc(*"MJPG"), fps, (w, h))
    for _ in range(n):
        writer.write(cv2.resize(frame, (w, h)) if size else frame)
        ok, frame = cap.read()
        if not ok:
            break
    writer.release()
    cap.release()


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("videos")
    # three sizes: the GRID clips at 360x288, at QCIF 176x144 (as the Carphone sequence) and at 320x240 (as ZJU)
    _excerpt(SAMPLES / "bbaf2n.mpg", d / "a_grid.avi", 12)
    _excerpt(SAMPLES / "id2_vcd_swwp2s.mpg", d / "b_car.avi", 15, size=(176, 144))
    _excerpt(SAMPLES / "bbaf2n.mpg", d / "c_zju.avi", 10, size=(320, 240))
    (d / "d_broken.mp4").write_text("definitely not a video\n" * 10)
    (d / "notes.txt").write_text("ignored: not a video extension")
    return d


def test_batch_two_jobs_reports_failure_and_finishes_others(folder: Path, tmp_path: Path) -> None:
    seen: list[str] = []
    cfg = load_config(None)
    result = run_batch(folder, tmp_path, cfg, jobs=2, on_result=lambda r: seen.append(r["video"]))
    rows = {r["video"]: r for r in result["rows"]}
    assert list(rows) == ["a_grid.avi", "b_car.avi", "c_zju.avi", "d_broken.mp4"]  # table in folder order
    assert sorted(seen) == sorted(rows)
    assert result["videos"] == 4 and result["ok"] == 3 and result["failed"] == 1
    broken = rows["d_broken.mp4"]
    assert broken["status"] == "failed" and "cannot open video" in broken["reason"]
    for name, n in (("a_grid", 12), ("b_car", 15), ("c_zju", 10)):
        row = rows[f"{name}.avi"]
        assert row["status"] == "ok" and row["frames_processed"] == n
        out = tmp_path / name
        assert len(read_frames_csv(out / "frames.csv")) == n
        assert json.loads((out / "summary.json").read_text())["complete"] is True
    assert result["frames_processed"] == 37
    with (tmp_path / "batch_summary.csv").open(newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["video"] for t in table] == list(rows) and table[3]["status"] == "failed"
    assert json.loads((tmp_path / "batch_summary.json").read_text())["ok"] == 3
    text = format_table(result["rows"])
    assert text.splitlines()[0].startswith("video") and len(text.splitlines()) == 5


def test_batch_cli_json_and_exit_status(folder: Path, tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "bridge.cli", "dms", str(folder), "--jobs", "1", "--out", str(tmp_path)]
        + ["--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1, r.stderr  # one video failed
    result = json.loads(r.stdout)
    assert result["jobs"] == 1 and result["ok"] == 3 and result["failed"] == 1
    assert (tmp_path / "c_zju" / "frames.csv").exists()


def test_batch_rejects_empty_folder_and_bad_jobs(tmp_path: Path) -> None:
    with pytest.raises(DmsError, match="no videos"):
        run_batch(tmp_path, tmp_path / "out", load_config(None))
    (tmp_path / "x.avi").write_bytes(b"\0" * 10)
    with pytest.raises(DmsError, match="--jobs"):
        run_batch(tmp_path, tmp_path / "out", load_config(None), jobs=0)


def test_interrupted_batch_says_what_finished_and_how_to_continue(folder: Path, tmp_path: Path) -> None:
    """Ctrl-C after the first finished video: the tables are written, BatchInterrupted carries them, and the one
    line says how many videos finished and that --resume continues; a resumed run then counts only its own
    frames in its frames/s."""
    from dms.batch.run import BatchInterrupted
    from dms.pipeline_cli import interrupted_note, throughput_note

    cfg = load_config(None)
    calls: list[str] = []

    def stop_after_first(row: dict[str, object]) -> None:
        calls.append(str(row["video"]))
        if len(calls) == 1:
            raise KeyboardInterrupt

    with pytest.raises(BatchInterrupted) as stopped:
        run_batch(folder, tmp_path, cfg, jobs=1, on_result=stop_after_first, progress=False)
    result = stopped.value.result
    rows = result["rows"]
    # videos already handed to the worker finish and are listed; the table agrees with the folders on disk
    finished = [r for r in rows if r["status"] != "not run"]
    assert (
        result["complete"] is False
        and 1 <= len(finished) <= 4
        and sorted(calls) == sorted(r["video"] for r in finished)
    )
    for r in rows:
        summary = Path(r["out_dir"]) / "summary.json"
        assert summary.exists() == (r["status"] == "ok"), r  # the broken file fails before any output
    ok, failed, not_run = result["ok"], result["failed"], result["not_run"]
    assert ok + failed + not_run == 4 and not_run == 4 - len(finished)
    assert json.loads((tmp_path / "batch_summary.json").read_text())["not_run"] == not_run
    assert interrupted_note(result, tmp_path) == (
        f"{ok + failed} of 4 videos finished ({ok} ok, {failed} failed), {not_run} not run; "
        f"{tmp_path / 'batch_summary.csv'} lists them; run the same command with --resume to continue"
    )
    resumed = run_batch(folder, tmp_path, cfg, jobs=1, resume=True, progress=False)
    done_before = sum(int(r["frames_processed"] or 0) for r in rows if r["status"] == "ok")
    assert resumed["resumed"] == ok and resumed["ok"] == 3
    assert resumed["frames_processed"] == 37 and resumed["frames_this_run"] == 37 - done_before
    assert resumed["throughput_fps"] == pytest.approx((37 - done_before) / resumed["wall_s"])
    assert throughput_note(resumed).endswith(f"frames/s; {ok} video(s) already complete, not counted)")
    assert throughput_note(resumed).startswith(f"{37 - done_before} frames in {resumed['wall_s']:.1f} s (")


def test_ctrl_c_on_a_batch_says_how_far_it_got(tmp_path: Path) -> None:
    """SIGINT to ``hmvfas dms FOLDER`` after its first video: exit 130 and one line naming what finished and
    --resume (not a bare "interrupted"); the table agrees."""
    import os
    import signal

    folder = tmp_path / "vids"
    folder.mkdir()
    for i in range(6):
        _excerpt(SAMPLES / "bbaf2n.mpg", folder / f"v{i}.avi", 75)
    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, "-m", "bridge.cli", "dms", str(folder), "--jobs", "1", "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr is not None
        lines = []
        for line in p.stderr:  # the first finished video's line, then Ctrl-C
            lines.append(line)
            if line.startswith("  v0.avi: "):
                os.kill(p.pid, signal.SIGINT)
                break
        rest = p.communicate(timeout=300)[1]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, "".join(lines) + rest
    last = rest.strip().splitlines()[-1]
    table = json.loads((out / "batch_summary.json").read_text())
    ok, not_run = table["ok"], table["not_run"]
    assert 1 <= ok < 6 and ok + not_run == 6, last
    assert last == (
        f"hmvfas dms: interrupted; {ok} of 6 videos finished ({ok} ok, 0 failed), {not_run} not run; "
        f"{out / 'batch_summary.csv'} lists them; run the same command with --resume to continue"
    )
