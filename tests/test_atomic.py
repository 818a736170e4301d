"""control.infra.atomic: one atomic-write policy (content, permissions from the umask, fsync, clean failure)."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from control.infra.atomic import atomic_target, atomic_write, commit, temp_path_for


@pytest.fixture
def umask_027() -> Iterator[None]:
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def test_writes_text_bytes_and_replaces(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "a.csv"  # the folder is created
    atomic_write(target, "x,y\r\n1,2\n")
    assert target.read_bytes() == b"x,y\r\n1,2\n"  # newlines untranslated
    atomic_write(target, b"\x00\xff")
    assert target.read_bytes() == b"\x00\xff"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.csv"]


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_mode_follows_the_umask(tmp_path: Path, mask: int, mode: int) -> None:
    old = os.umask(mask)
    try:
        atomic_write(tmp_path / "t.txt", "t")
        with atomic_target(tmp_path / "p.png") as tmp:
            tmp.write_bytes(b"png")  # a producer that rewrites the file by name keeps the mode
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "t.txt").stat().st_mode) == mode
    assert stat.S_IMODE((tmp_path / "p.png").stat().st_mode) == mode


def test_failure_leaves_target_and_no_temp(tmp_path: Path, umask_027: None) -> None:
    target = tmp_path / "keep.json"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_target(target) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]


def test_fsyncs_file_then_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    target = tmp_path / "f.txt"
    atomic_write(target, "data")
    assert len(synced) == 2 and synced[1] == "dir"
    assert Path(synced[0]).name.startswith(".f.txt.") and Path(synced[0]).name.endswith(".tmp")


def test_temp_names_are_hidden_unique_and_keep_a_suffix(tmp_path: Path) -> None:
    a, b = temp_path_for(tmp_path / "run.rrd", ".tmp.rrd"), temp_path_for(tmp_path / "run.rrd", ".tmp.rrd")
    assert a != b and a.parent == tmp_path
    assert a.name.startswith(f".run.rrd.{os.getpid()}.") and a.name.endswith(".tmp.rrd")
    assert not a.exists()


def test_commit_moves_a_finished_file(tmp_path: Path) -> None:
    tmp = temp_path_for(tmp_path / "out.bin")
    tmp.write_bytes(b"abc")
    assert commit(tmp, tmp_path / "out.bin") == tmp_path / "out.bin"
    assert (tmp_path / "out.bin").read_bytes() == b"abc" and not tmp.exists()
