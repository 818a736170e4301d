"""File-system faults in the dms outputs: a failed write or checkpoint (disk full, permission) is one
OutputWriteError line, every row written so far is kept in frames.csv (the work file is never deleted after a
failed checkpoint), and on a real full tmpfs (root only; skipped where a tmpfs cannot be mounted)
``hmvfas dms`` ends with one line and exit 1 keeping its rows."""

from __future__ import annotations

import csv
import errno
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from control.infra.outputs import OutputWriteError
from dms.outputs import RunWriter, read_frames_csv
from dms.records import COLUMNS
from tests.test_pipeline import _record

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "id2_vcd_swwp2s.mpg"
ENOSPC = OSError(errno.ENOSPC, "No space left on device")


class _FullAfter(io.TextIOWrapper):
    """The work file: writes fail with ENOSPC once ``limit`` bytes are in it (flushed every write, as a disk
    that fills up mid-row: the failing write puts half its row on disk first)."""

    limit = 0

    def write(self, s: str) -> int:
        room = self.limit - self.tell()
        if len(s) > room:
            super().write(s[: max(room, 0)])
            self.flush()
            raise OSError(errno.ENOSPC, "No space left on device")
        n = super().write(s)
        self.flush()
        return n


def _writer(out: Path) -> RunWriter:
    return RunWriter(out, info={"source": "x"}, checkpoint_s=1e9)


def _fill(w: RunWriter, start: int, stop: int) -> None:
    for i in range(start, stop):
        w.write(_record(frame_index=i, timestamp_s=i / 25, latency_ms=float(i)))


def test_disk_full_mid_row_keeps_every_complete_row(tmp_path: Path) -> None:
    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 10)
    w.checkpoint(complete=False)  # 10 rows checkpointed
    fh = w._fh
    assert fh is not None
    fh.flush()
    size = fh.tell()
    fh.close()
    # the rows 10, 11, ... as text, to give the disk room for exactly 5 of them and half of the sixth
    buf = io.StringIO()
    text = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    ends = []
    for i in range(10, 16):
        text.writerow(_record(frame_index=i, timestamp_s=i / 25, latency_ms=float(i)).to_row())
        ends.append(len(buf.getvalue()))
    full = _FullAfter(open(w._work, "ab"), encoding="utf-8", newline="")
    full.limit = size + (ends[4] + ends[5]) // 2
    w._fh = full
    w._csv = csv.DictWriter(full, fieldnames=list(COLUMNS), lineterminator="\n")
    with pytest.raises(OutputWriteError) as err, w:
        _fill(w, 10, 100)
    msg = str(err.value)
    assert "\n" not in msg and "No space left on device" in msg and "rows kept in" in msg
    rows = read_frames_csv(out / "frames.csv")
    assert [r.frame_index for r in rows] == list(range(len(rows))) and len(rows) == 15
    assert f"({len(rows)} rows kept in {out / 'frames.csv'})" in msg
    assert not w._work.exists()  # renamed onto frames.csv, not deleted
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "write error"


class _FullRaw(io.RawIOBase):
    """A file on a disk with ``room`` bytes left: a write beyond it puts what fits and fails with ENOSPC."""

    def __init__(self, path: Path, room: int) -> None:
        self._fh = open(path, "ab", buffering=0)
        self.room = room

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = self._fh.write(data[: self.room]) or 0
        self.room -= n
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


def test_full_disk_summary_counts_the_rows_kept(tmp_path: Path) -> None:
    """Rows buffered in memory when the disk fills are lost at the flush: the summary written with the rows kept
    counts exactly those rows (frames_processed, latency samples), not the frames the writer had accepted."""
    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 10)
    w.checkpoint(complete=False)
    fh = w._fh
    assert fh is not None
    fh.close()
    row_bytes = len(",".join(str(v) for v in _record(frame_index=10).to_row().values())) + 1
    # room for about 3.5 more rows; the 8 KiB text buffer holds far more, so the writes succeed until a flush
    buffered = io.TextIOWrapper(
        io.BufferedWriter(_FullRaw(w._work, int(3.5 * row_bytes))), encoding="utf-8", newline=""
    )
    w._fh = buffered
    w._csv = csv.DictWriter(buffered, fieldnames=list(COLUMNS), lineterminator="\n")
    _fill(w, 10, 15)  # accepted into the buffer: the writer has seen 15 frames
    assert w.acc.frames == 15
    with pytest.raises(OutputWriteError) as err:
        w.close(complete=True)
    rows = read_frames_csv(out / "frames.csv")
    assert [r.frame_index for r in rows] == list(range(13))  # 10 checkpointed + 3 whole rows that fitted
    s = json.loads((out / "summary.json").read_text())
    assert s["frames_processed"] == len(rows) == 13, (s["frames_processed"], len(rows))
    assert s["latency_ms"]["max"] == 12.0 and s["complete"] is False and s["stopped_by"] == "write error"
    assert f"(13 rows kept in {out / 'frames.csv'})" in str(err.value)


def test_final_summary_that_does_not_fit_still_agrees_with_frames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The last summary.json fails to fit (ENOSPC) at the close: frames.csv and summary.json still agree (the
    salvage renames the work file, freeing the last copy, then writes the summary of the rows kept)."""
    import dms.outputs as outputs

    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 10)
    w.checkpoint(complete=False)  # frames.csv and summary.json: 10 rows
    _fill(w, 10, 16)
    real = outputs.atomic_write_json
    failures: list[Path] = []

    def summary_fails_once(path: Path, obj: Any) -> None:
        if path.name == "summary.json" and not failures:
            failures.append(path)
            raise ENOSPC
        real(path, obj)

    monkeypatch.setattr(outputs, "atomic_write_json", summary_fails_once)
    with pytest.raises(OutputWriteError) as err:
        w.close(complete=True)
    assert failures and "No space left on device" in str(err.value)
    rows = read_frames_csv(out / "frames.csv")
    s = json.loads((out / "summary.json").read_text())
    assert len(rows) == s["frames_processed"] == 16 and s["complete"] is False
    assert s["stopped_by"] == "write error"


def test_failed_checkpoint_never_deletes_the_work_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 20)

    def no_space(*_: Any) -> None:
        raise ENOSPC

    monkeypatch.setattr(shutil, "copyfile", no_space)  # the checkpoint's copy needs space: it fails
    with pytest.raises(OutputWriteError, match="No space left on device"):
        w.checkpoint(complete=False)
    with pytest.raises(OutputWriteError) as err:
        w.close(complete=True)
    assert [r.frame_index for r in read_frames_csv(out / "frames.csv")] == list(range(20))  # none lost
    assert "20 rows kept in" in str(err.value)


def test_rename_refused_keeps_the_work_file_and_names_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dms.outputs as outputs

    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 7)

    def refused(*_: Any) -> None:
        raise OSError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(outputs, "commit", refused)
    with pytest.raises(OutputWriteError) as err:
        w.close(complete=True)
    msg = str(err.value)
    assert "Permission denied" in msg and f"7 rows kept in {w._work}" in msg
    assert w._work.exists() and len(w._work.read_text().splitlines()) == 8  # header + 7 rows


def _tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({p.stderr.decode(errors='replace').strip()})")


def test_dms_on_a_full_tmpfs_is_one_line_exit_1_and_keeps_rows(tmp_path: Path) -> None:
    if sys.platform != "linux":
        pytest.skip("tmpfs is Linux")
    mnt = tmp_path / "small"
    _tmpfs(mnt, "24k")
    try:
        p = subprocess.run(
            [sys.executable, "-m", "bridge.cli", "dms", str(CLIP), "--out", str(mnt / "o")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 1, p.stderr[-3000:]
        last = p.stderr.strip().splitlines()[-1]
        assert last.startswith("hmvfas dms: error: cannot write to") and "No space left on device" in last, last
        assert "Traceback" not in p.stderr
        files = sorted(f.name for f in (mnt / "o").iterdir())
        assert "frames.csv" in files and not any(f.endswith(".work") for f in files), files
        rows = read_frames_csv(mnt / "o" / "frames.csv")
        assert len(rows) > 0 and [r.frame_index for r in rows] == list(range(len(rows)))
        assert f"{len(rows)} rows kept in" in last
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_vanished_output_folder_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    w = _writer(out)
    _fill(w, 0, 5)
    w.checkpoint(complete=False)
    shutil.rmtree(out)  # the folder (and the work file's name) vanish mid-run
    _fill(w, 5, 9)
    with pytest.raises(OutputWriteError) as err:
        w.checkpoint(complete=False)
    assert "No such file or directory" in str(err.value)
    with pytest.raises(OutputWriteError) as err:
        w.close(complete=True)
    assert "\n" not in str(err.value) and "no rows kept" in str(err.value)


def test_simulate_on_a_full_tmpfs_is_one_line_exit_1(tmp_path: Path) -> None:
    if sys.platform != "linux":
        pytest.skip("tmpfs is Linux")
    mnt = tmp_path / "small"
    _tmpfs(mnt, "16k")
    try:
        p = subprocess.run(
            [sys.executable, "-m", "bridge.cli", "simulate", "--controller", "pid", "--out", str(mnt / "o")],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
        err = p.stderr.strip()
        assert p.returncode == 1 and err.count("\n") == 0, err[-2000:]
        assert err.startswith("hmvfas simulate: error: cannot write to") and "No space left on device" in err
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
