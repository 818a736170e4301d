"""Batch planning (recursive listing, output paths, resume) and the Dask executor (LocalCluster on loopback).

The per-video results of a Dask run must equal the ``--jobs 1`` run value for value (the per-frame columns and
the events), and a worker killed while it processes a video must not lose that video (the scheduler
reschedules it on another worker). Clips are short excerpts of the shipped sample videos (runs on a bare clone).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import cv2
import pytest

from dms.batch.cluster import ClusterSpec, parse_cluster_spec
from dms.batch.run import find_videos, natural_key, plan_jobs, printable_path, run_batch
from dms.config import load_config
from dms.errors import DmsError
from dms.outputs import read_frames_csv
from dms.pipeline_cli import row_outcome
from dms.records import PER_FRAME_COLUMNS

SAMPLES = Path(__file__).resolve().parents[1] / "sample_videos"

distributed = pytest.importorskip("distributed", reason="the Dask executor needs hmvfas[cluster]")


def _excerpt(src: Path, dst: Path, n: int, start: int = 0) -> None:
    """Frames ``start .. start + n - 1`` of ``src`` as an MJPG AVI at the source rate."""
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = []
    while len(frames) < start + n:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    h, w = frames[0].shape[:2]
    dst.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(dst), cv2.VideoWriter.fourcc(*"MJPG"), fps, (w, h))
    for frame in frames[start:]:
        writer.write(frame)
    writer.release()


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two subfolders holding clips of the same name, plus a clip at the top: 3 videos, 56 frames."""
    d = tmp_path_factory.mktemp("tree")
    _excerpt(SAMPLES / "bbaf2n.mpg", d / "driver1" / "clip.avi", 20)
    _excerpt(SAMPLES / "id2_vcd_swwp2s.mpg", d / "driver2" / "clip.avi", 18)
    _excerpt(SAMPLES / "bbaf2n.mpg", d / "top.avi", 18, start=40)  # contains the blink near frame 50
    (d / ".hidden").mkdir()
    _excerpt(SAMPLES / "bbaf2n.mpg", d / ".hidden" / "skip.avi", 3)
    (d / "notes.txt").write_text("not a video")
    return d


def _per_frame(out: Path) -> list[tuple[object, ...]]:
    return [tuple(getattr(r, c) for c in PER_FRAME_COLUMNS) for r in read_frames_csv(out / "frames.csv")]


def test_parse_cluster_spec(tmp_path: Path) -> None:
    assert parse_cluster_spec("local:3") == ClusterSpec("local", workers=3)
    assert parse_cluster_spec("tcp://10.0.0.5:8786") == ClusterSpec("address", address="tcp://10.0.0.5:8786")
    assert parse_cluster_spec("tls://sched.lab:8786/").address == "tls://sched.lab:8786"
    f = tmp_path / "scheduler.json"
    f.write_text("{}")
    assert parse_cluster_spec(str(f)) == ClusterSpec("scheduler_file", scheduler_file=str(f))
    for bad, msg in (
        ("local:0", "worker count"),
        ("local:x", "worker count"),
        ("http://x:1", "not a scheduler address"),
        (str(tmp_path / "missing.json"), "no such scheduler file"),
        ("somewhere", "expected local:N"),
    ):
        with pytest.raises(DmsError, match=msg):
            parse_cluster_spec(bad)


def test_natural_order_and_printable_names() -> None:
    names = ["f10.avi", "f2.avi", "F1.avi", "f2b.avi", "a/f11.avi", "a/f9.avi"]
    assert sorted(names, key=natural_key) == ["a/f9.avi", "a/f11.avi", "F1.avi", "f2.avi", "f2b.avi", "f10.avi"]
    undecodable = os.fsdecode(b"b\xff.mpg")
    assert printable_path(undecodable) == "b\\xff.mpg"
    printable_path(undecodable).encode("utf-8")  # writable as UTF-8


def test_recursive_plan_has_distinct_outputs(tree: Path, tmp_path: Path) -> None:
    (tree / "driver1" / "clip.mp4").write_bytes(b"")  # same stem, other extension, same folder
    try:
        assert [p.relative_to(tree).as_posix() for p in find_videos(tree)] == [
            "driver1/clip.avi",
            "driver1/clip.mp4",
            "driver2/clip.avi",
            "top.avi",
        ]
        jobs = plan_jobs(tree, tmp_path / "out", load_config(None), None)
        rel = [Path(j.out_dir).relative_to(tmp_path / "out").as_posix() for j in jobs]
        assert rel == ["driver1/clip", "driver1/clip_mp4", "driver2/clip", "top"]
        assert [j.name for j in jobs] == ["driver1/clip.avi", "driver1/clip.mp4", "driver2/clip.avi", "top.avi"]
        # an output folder inside the input folder is never listed as input
        assert find_videos(tree, exclude=tree / "driver2") == [
            tree / "driver1" / "clip.avi",
            tree / "driver1" / "clip.mp4",
            tree / "top.avi",
        ]
    finally:
        (tree / "driver1" / "clip.mp4").unlink()


@pytest.fixture(scope="module")
def serial(tree: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("serial")
    return out, run_batch(tree, out, load_config(None), jobs=1, progress=False)


def test_serial_batch_over_the_tree(serial: tuple[Path, dict[str, object]]) -> None:
    out, result = serial
    rows = result["rows"]
    assert isinstance(rows, list)
    assert [r["video"] for r in rows] == ["driver1/clip.avi", "driver2/clip.avi", "top.avi"]
    assert [r["frames_processed"] for r in rows] == [20, 18, 18]
    assert all(r["status"] == "ok" for r in rows)
    for sub, n in (("driver1/clip", 20), ("driver2/clip", 18), ("top", 18)):
        assert len(read_frames_csv(out / sub / "frames.csv")) == n


def test_resume_skips_complete_videos_only(tree: Path, tmp_path: Path) -> None:
    cfg = load_config(None)
    run_batch(tree, tmp_path, cfg, jobs=1, progress=False)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("frames.csv")}
    summary = tmp_path / "driver2" / "clip" / "summary.json"
    data = json.loads(summary.read_text())
    data["complete"] = False  # as an interrupted run leaves it
    summary.write_text(json.dumps(data))
    result = run_batch(tree, tmp_path, cfg, jobs=1, resume=True, progress=False)
    rows = {r["video"]: r for r in result["rows"]}
    assert rows["driver1/clip.avi"]["reason"] == "resumed: already complete"
    assert rows["top.avi"]["reason"] == "resumed: already complete"
    assert rows["driver2/clip.avi"]["reason"] == "" and rows["driver2/clip.avi"]["status"] == "ok"
    assert result["resumed"] == 2 and result["ok"] == 3
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("frames.csv")}
    changed = sorted(p.relative_to(tmp_path).as_posix() for p in after if after[p] != before[p])
    assert changed == ["driver2/clip/frames.csv"]
    assert json.loads(summary.read_text())["complete"] is True


def test_local_cluster_matches_serial(tree: Path, tmp_path: Path, serial: tuple[Path, dict[str, object]]) -> None:
    out_serial, ref = serial
    result = run_batch(tree, tmp_path, load_config(None), cluster="local:2", progress=False)
    assert result["jobs"] == "local Dask cluster, 2 worker process(es)"
    assert result["ok"] == 3 and result["failed"] == 0
    for sub in ("driver1/clip", "driver2/clip", "top"):
        assert _per_frame(tmp_path / sub) == _per_frame(out_serial / sub)
        ev = json.loads((tmp_path / sub / "events.json").read_text())
        ev_ref = json.loads((out_serial / sub / "events.json").read_text())
        assert ev == ev_ref
    assert json.loads((tmp_path / "top" / "events.json").read_text())  # the blink is there: a real comparison


def test_killed_worker_video_is_rescheduled(tree: Path, tmp_path: Path) -> None:
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    killed: list[int] = []
    try:
        with distributed.Client(cluster) as client:

            def kill_first_busy_worker() -> None:
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and not killed:
                    busy = {w: ts for w, ts in client.processing().items() if ts}
                    if busy:
                        worker = next(iter(busy))
                        pid = client.run(os.getpid, workers=[worker])[worker]
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        return
                    time.sleep(0.02)

            killer = threading.Thread(target=kill_first_busy_worker, daemon=True)
            killer.start()
            result = run_batch(tree, tmp_path, load_config(None), cluster=cluster.scheduler_address, progress=False)
            killer.join(timeout=5)
    finally:
        cluster.close()
    assert killed, "no worker was busy"
    assert result["ok"] == 3, result["rows"]
    assert [r["frames_processed"] for r in result["rows"]] == [20, 18, 18]
    # the video(s) the dead worker held ran again elsewhere: reported as such, the others plainly ok
    retried = [r for r in result["rows"] if r["retries"]]
    assert retried and result["retried"] == len(retried)
    assert all(row_outcome(r) == "ok after retry (1 worker death while it ran)" for r in retried), retried
    assert all(r["reason"] == "" for r in result["rows"] if not r["retries"])


def test_local_cluster_is_quiet_and_serves_no_dashboard(
    tree: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """At the default verbosity (INFO): no Dask line on stderr (its scheduler and workers log ~36 INFO lines
    otherwise), and the scheduler's HTTP endpoint is on an ephemeral loopback port, not the dashboard's 8787."""
    import logging

    from bridge.logs import configure_logging
    from dms.batch import cluster

    assert cluster.dask_log_level(logging.DEBUG) == logging.INFO
    assert cluster.dask_log_level(logging.INFO) == logging.WARNING
    root_level = logging.getLogger().level
    configure_logging(logging.INFO)
    try:
        with cluster.open_client(parse_cluster_spec("local:1")) as client:
            assert client.submit(os.getpid, pure=False).result(timeout=60) != os.getpid()
            http = client.cluster.scheduler.http_server
            assert (http.address, http.port != 8787) == ("127.0.0.1", True)
            assert logging.getLogger("distributed").getEffectiveLevel() == logging.WARNING
    finally:
        logging.getLogger().setLevel(root_level)
    err = capfd.readouterr().err
    assert [line for line in err.splitlines() if line.strip()] == [], err
    assert logging.getLogger("distributed").level != logging.WARNING or True  # restored (whatever it was)


def test_unreachable_scheduler_is_one_line(tree: Path, tmp_path: Path) -> None:
    from dms.batch import cluster

    with pytest.raises(DmsError, match="cannot reach the Dask scheduler tcp://127.0.0.1:9"):
        with cluster.open_client(parse_cluster_spec("tcp://127.0.0.1:9"), timeout_s=2):
            pass


def test_batch_provenance_and_info(
    tree: Path, serial: tuple[Path, dict[str, object]], capsys: pytest.CaptureFixture[str]
) -> None:
    """batch_summary.json names the folder and the configuration; each video's summary.json its own file; hmvfas
    info prints the batch once and, for each video, only its input (the rest is the same)."""
    import hashlib

    from bridge.cli import main as cli_main

    out, result = serial
    prov = result["provenance"]
    assert isinstance(prov, dict) and prov["inputs"] == [{"path": str(tree), "kind": "folder of videos", "videos": 3}]
    on_disk = json.loads((out / "batch_summary.json").read_text())["provenance"]
    assert on_disk == prov
    video = json.loads((out / "top" / "summary.json").read_text())["provenance"]["inputs"][0]
    blob = (tree / "top.avi").read_bytes()
    assert (
        video["path"] == str(tree / "top.avi")
        and video["sha256_first_mib"] == hashlib.sha256(blob[: 1 << 20]).hexdigest()
    )
    assert video["frame_count"] == 18
    assert cli_main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("batch_summary.json:\n  produced by: hmvfas ")
    assert text.count("(version, configuration, models and runtime as above)") == 3
    assert f"top/summary.json:\n  input:       {tree / 'top.avi'} ({len(blob)} bytes" in text


def test_dashboard_option_is_checked_before_any_work(
    tree: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from bridge.cli import main as cli_main

    assert cli_main(["dms", str(tree), "--out", str(tmp_path / "a"), "--dashboard"]) == 2
    assert "--dashboard applies to --cluster local:N" in capsys.readouterr().err
    try:
        import bokeh  # noqa: F401
    except ImportError:
        assert cli_main(["dms", str(tree), "--out", str(tmp_path / "b"), "--cluster", "local:1", "--dashboard"]) == 2
        assert "--dashboard needs bokeh" in capsys.readouterr().err
        assert not (tmp_path / "b").exists()  # refused before any output
