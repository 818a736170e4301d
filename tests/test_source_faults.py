"""Bad sources: a non-UTF-8 file name works (OpenCV used to segfault on it) in single and --jobs mode, and a
stream damaged mid-file is reported: an mp4 that stops decoding is ``complete: false`` (and exit 2), an mpg that
resumes after the damage counts the frames it lost (``frames_missing``, a warning), and a pristine clip says
nothing. The damaged files are made here from the shipped samples (64 KiB overwritten mid-file)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.readers.capture import needs_safe_name, read_image
from dms.sources import open_source

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_videos"
ODD = os.fsdecode(b"b\xff.mpg")  # not valid UTF-8: held as a surrogate escape


def _cli(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "bridge.cli", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        errors="surrogateescape",
        timeout=300,
        env=env,
    )


def _damage(src: Path, dst: Path) -> None:
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 65536] = np.random.default_rng(1).integers(0, 256, 65536, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(data))


def _container(path: Path) -> tuple[int, float]:
    """(frame count, fps) as the container's header announces them (independent of the reader)."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), float(cap.get(cv2.CAP_PROP_FPS))
    finally:
        cap.release()


def test_non_utf8_video_name_decodes_like_its_ascii_copy(tmp_path: Path) -> None:
    odd = tmp_path / ODD
    odd.write_bytes((SAMPLES / "bbaf2n.mpg").read_bytes())
    assert needs_safe_name(odd) and not needs_safe_name(SAMPLES / "bbaf2n.mpg")
    with open_source(odd) as a, open_source(SAMPLES / "bbaf2n.mpg") as b:
        fa, fb = list(a), list(b)
    assert len(fa) == len(fb) == 75
    assert all(np.array_equal(x.image, y.image) and x.timestamp_s == y.timestamp_s for x, y in zip(fa, fb, strict=True))
    assert not any(p.name.startswith("hmvfas-open-") for p in Path(tempfile.gettempdir()).iterdir())


def test_non_utf8_image_name_reads(tmp_path: Path) -> None:
    img = np.arange(48 * 64 * 3, dtype=np.uint8).reshape(48, 64, 3)
    path = os.path.join(os.fsencode(tmp_path), b"f\xfe.png")
    ok, buf = cv2.imencode(".png", img)
    assert ok
    with open(path, "wb") as fh:
        fh.write(buf.tobytes())
    got = read_image(os.fsdecode(path))
    assert got is not None and np.array_equal(got, img)
    assert read_image(tmp_path / "missing.png") is None


def test_cli_on_a_non_utf8_name_single_and_jobs(tmp_path: Path) -> None:
    folder = tmp_path / "clips"
    folder.mkdir()
    (folder / ODD).write_bytes((SAMPLES / "bbaf2n.mpg").read_bytes())
    env = {**os.environ, "PYTHONIOENCODING": "utf-8:strict"}  # a strict terminal: no crash on printing the name
    p = _cli("dms", str(folder / ODD), "--out", str(tmp_path / "one"), env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads((tmp_path / "one" / "summary.json").read_text())["frames_processed"] == 75
    p = _cli("dms", str(folder), "--jobs", "2", "--out", str(tmp_path / "batch"), env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    table = (tmp_path / "batch" / "batch_summary.csv").read_bytes().decode("utf-8", "surrogateescape")
    header, row = table.splitlines()[:2]
    cells = dict(zip(header.split(","), row.split(","), strict=True))
    assert cells["status"] == "ok" and cells["frames_processed"] == "75"
    assert Path(cells["out_dir"]).is_dir()  # the original bytes: the folder name reads back to the real folder


def test_mp4_damaged_mid_file_is_not_complete(tmp_path: Path) -> None:
    bad = tmp_path / "damaged.mp4"
    _damage(SAMPLES / "grid_joined_covered.mp4", bad)
    count, _ = _container(bad)
    p = _cli("dms", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "truncated" in p.stderr, p.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is False and s["stopped_by"] == "source truncated" and s["source_truncated"] is True
    assert 0 < s["frames_processed"] < count == 265
    assert any("truncated" in w for w in s["source_warnings"])


def test_mpg_damaged_mid_file_counts_the_missing_frames(tmp_path: Path) -> None:
    bad = tmp_path / "damaged.mpg"
    _damage(SAMPLES / "bbaf2n.mpg", bad)
    count, fps = _container(bad)
    p = _cli("dms", str(bad), "--out", str(tmp_path / "o"))
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["frames_missing"] > 0 and s["frames_processed"] + s["frames_missing"] == count == 75
    assert any("frames missing" in w and "damaged" in w for w in s["source_warnings"])
    assert "warning:" in p.stdout and "frames missing" in p.stdout
    assert fps == 25.0


@pytest.mark.parametrize("name", ["bbaf2n.mpg", "grid_joined_covered.mp4"])
def test_pristine_samples_report_nothing(name: str) -> None:
    with open_source(SAMPLES / name) as src:
        n = sum(1 for _ in src)
        assert src.warnings == [] and src.frames_missing == 0 and not src.truncated
    assert n == _container(SAMPLES / name)[0]
