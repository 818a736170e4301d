"""A real Dask cluster: ``dask scheduler`` and ``dask worker`` processes started in another folder (loopback only).

The client runs ``hmvfas dms vids --cluster tcp://... --out b_tcp2`` with relative paths from its own folder: every
video must be processed and every output (``batch_summary.csv`` and each video's ``frames.csv``) must land under
the client's ``b_tcp2``, none in the workers' folder. A worker that cannot see the client's files (a mount
namespace where the client's folder is an empty tmpfs, as a host without the shared file system) fails each
video with one line naming itself and the path, and writes nothing. Every process is bounded in time
(``--idle-timeout``, ``--death-timeout``) and killed by its process group at the end.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.cli import main as cli_main
from dms.outputs import read_frames_csv
from tests.test_cluster import SAMPLES, _excerpt

distributed = pytest.importorskip("distributed", reason="the Dask executor needs hmvfas[cluster]")
DASK = Path(sys.executable).with_name("dask")
if not DASK.exists():
    pytest.skip("no dask command line in this environment", allow_module_level=True)


class _Cluster:
    """A scheduler and its workers as child processes (each in its own process group)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: list[subprocess.Popen[bytes]] = []
        self.file = root / "scheduler.json"

    def _start(self, argv: list[str], log: str) -> None:
        fh = (self.root / log).open("wb")
        self.procs.append(
            subprocess.Popen(argv, cwd=self.root, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        )

    def scheduler(self) -> str:
        self._start(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--idle-timeout", "300",
             "--scheduler-file", str(self.file)],
            "scheduler.log",
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while not self.file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert self.file.exists(), (self.root / "scheduler.log").read_text()
        import json

        for _ in range(50):
            try:
                return str(json.loads(self.file.read_text())["address"])
            except ValueError:
                time.sleep(0.1)
        raise AssertionError("unreadable scheduler file")

    def worker(self, name: str, prefix: tuple[str, ...] = ()) -> None:
        argv = [str(DASK), "worker", "--scheduler-file", str(self.file), "--nthreads", "1", "--nworkers", "1",
                "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60", "--name", name]  # fmt: skip
        self._start([*prefix, *argv] if prefix else argv, f"{name}.log")

    def wait_for_workers(self, address: str, n: int) -> None:
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(n, timeout=120)

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=20)


@pytest.fixture
def folders(tmp_path: Path) -> Iterator[tuple[Path, Path]]:
    """(client folder holding vids/ with two short clips, the workers' folder elsewhere)."""
    client, workers = tmp_path / "client", tmp_path / "elsewhere"
    workers.mkdir()
    _excerpt(SAMPLES / "bbaf2n.mpg", client / "vids" / "a.avi", 8)
    _excerpt(SAMPLES / "id2_vcd_swwp2s.mpg", client / "vids" / "sub" / "b.avi", 6)
    yield client, workers


def test_relative_paths_resolve_on_the_client(
    folders: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    client, elsewhere = folders
    cluster = _Cluster(elsewhere)
    try:
        address = cluster.scheduler()
        cluster.worker("w1")
        cluster.worker("w2")
        cluster.wait_for_workers(address, 2)
        monkeypatch.chdir(client)
        code = cli_main(["dms", "vids", "--cluster", address, "--out", "b_tcp2"])
        err = capsys.readouterr().err
    finally:
        cluster.stop()
    assert code == 0, err
    out = client / "b_tcp2"
    with (out / "batch_summary.csv").open(newline="") as fh:
        rows = {r["video"]: r for r in csv.DictReader(fh)}
    assert {v: r["status"] for v, r in rows.items()} == {"a.avi": "ok", "sub/b.avi": "ok"}
    assert [r.frame_index for r in read_frames_csv(out / "a" / "frames.csv")] == list(range(8))
    assert [r.frame_index for r in read_frames_csv(out / "sub" / "b" / "frames.csv")] == list(range(6))
    assert rows["a.avi"]["out_dir"] == str(out / "a")  # absolute, the client's
    assert sorted(p.relative_to(elsewhere).as_posix() for p in elsewhere.rglob("frames.csv")) == []
    assert not (elsewhere / "b_tcp2").exists() and not (elsewhere / "vids").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".hmvfas-batch-")]  # the marker is removed


def test_worker_that_cannot_see_the_files_fails_each_video_in_one_line(
    folders: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    client, elsewhere = folders
    unshare = shutil.which("unshare")
    probe = subprocess.run(
        [unshare or "unshare", "-m", "sh", "-c", f"mount -t tmpfs tmpfs {client} && test ! -e {client / 'vids'}"],
        capture_output=True,
    )
    if unshare is None or probe.returncode != 0:
        pytest.skip(f"cannot hide a folder in a mount namespace here ({probe.stderr.decode(errors='replace')})")
    cluster = _Cluster(elsewhere)
    try:
        address = cluster.scheduler()
        # this worker's view of the client's folder is an empty tmpfs: a host without the shared file system
        hide = f'mount -t tmpfs tmpfs {client} && exec "$@"'
        cluster.worker("blind", prefix=("unshare", "-m", "sh", "-c", hide, "-"))
        cluster.wait_for_workers(address, 1)
        monkeypatch.chdir(client)
        code = cli_main(["dms", "vids", "--cluster", address, "--out", "b_tcp2"])
        err = capsys.readouterr().err
    finally:
        cluster.stop()
    assert code == 1, err
    lines = sorted(line.strip() for line in err.splitlines() if "cannot see" in line)
    hint = "the cluster needs the same paths on every host (a shared file system; see README, Batches)"
    assert len(lines) == 2, err
    for line, video in zip(lines, ("a.avi", "sub/b.avi"), strict=True):
        assert line.startswith(f"{video}: failed (worker tcp://127.0.0.1:"), line
        assert line.endswith(f"cannot see the input {client / 'vids' / video}: {hint})"), line
    out = client / "b_tcp2"
    assert sorted(p.name for p in out.iterdir()) == ["batch_summary.csv", "batch_summary.json"]  # nothing else
