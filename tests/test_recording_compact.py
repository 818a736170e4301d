"""Recordings are compacted when they are closed (bridge.recording.sinks.optimize_rrd): the SDK cuts a chunk per
entity every 200 ms (an 11 s run wrote 2,310 chunks for ~60 entities); the file on disk holds the same rows in
few chunks. The SDK is made to cut a chunk per row here (RERUN_FLUSH_NUM_ROWS=1), so the uncompacted file's
chunk count is known (rows x entities) without waiting for its clock."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from bridge.cli.arguments import add_rerun_arguments
from bridge.cli.options import recording_config as config_from_args
from bridge.recording import RecordingConfig, RecordingHost
from bridge.recording.sinks import open_stream
from tests.recording_support import rrd_cli

ENTITIES, ROWS = ("a", "b", "c"), 60


def _stats(path: Path) -> dict[str, int]:
    out = rrd_cli("stats", str(path))
    assert out.returncode == 0, out.stderr
    found = {}
    for key in ("num_chunks", "num_rows"):
        m = re.search(rf"^{key} = ([^\n]+)$", out.stdout, re.M)
        assert m is not None, out.stdout[:500]
        found[key] = int(re.sub(r"\D", "", m.group(1)))  # "2 310": digits grouped with a narrow space
    return found


def _record(cfg: RecordingConfig) -> None:
    import rerun as rr

    opened = open_stream(cfg)
    for i in range(ROWS):
        opened.stream.set_time("frame", sequence=i)
        for e in ENTITIES:
            opened.stream.log(e, rr.Scalars(float(i)))
    opened.close()


@pytest.fixture()
def one_chunk_per_row(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RERUN_FLUSH_NUM_ROWS", "1")


def test_a_closed_recording_is_compacted_with_the_same_rows(tmp_path: Path, one_chunk_per_row: None) -> None:
    _record(RecordingConfig(rrd_path=tmp_path / "raw.rrd", recording_id="r", compact=False))
    _record(RecordingConfig(rrd_path=tmp_path / "compacted.rrd", recording_id="r"))
    raw, compacted = _stats(tmp_path / "raw.rrd"), _stats(tmp_path / "compacted.rrd")
    n = ROWS * len(ENTITIES)
    assert raw["num_chunks"] >= n and raw["num_rows"] >= n  # one chunk per row (+ the recording's properties)
    assert compacted["num_rows"] == raw["num_rows"]  # the same data
    assert compacted["num_chunks"] <= raw["num_chunks"] - n + len(ENTITIES)  # one chunk per entity
    assert (tmp_path / "compacted.rrd").stat().st_size < (tmp_path / "raw.rrd").stat().st_size
    assert not list(tmp_path.glob(".*.rrd"))  # no temporary file left


def test_run_parts_are_compacted_once_by_the_host(tmp_path: Path, one_chunk_per_row: None) -> None:
    host = RecordingHost(RecordingConfig(rrd_path=tmp_path / "run.rrd"))
    with host:
        child = host.child_config("vision")
        assert child.compact is False and "--rerun-part" in host.child_argv("vision")  # the parent compacts
        parser = argparse.ArgumentParser()
        add_rerun_arguments(parser)
        assert config_from_args(parser.parse_args(host.child_argv("vision"))).compact is False  # in the child
        assert config_from_args(parser.parse_args(["--rerun", "x.rrd"])).compact is True
        _record(child)
        part_path = host.part_path("vision")
        assert part_path is not None
        part = _stats(part_path)
    final = _stats(tmp_path / "run.rrd")
    assert part["num_chunks"] >= ROWS * len(ENTITIES)  # the part as the child wrote it
    assert final["num_rows"] == part["num_rows"] and final["num_chunks"] <= part["num_chunks"] / 10
