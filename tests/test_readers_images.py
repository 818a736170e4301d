"""dms.readers.images: a folder of images on its nominal clock; unreadable images are skipped, not fatal."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.readers.images import ImageFolderReader


def test_image_folder_reader_nominal_clock_and_skips(tmp_path: Path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((20, 30), 40 * i, np.uint8))  # greyscale -> BGR
    (tmp_path / "1b.png").write_bytes(b"broken")
    files = sorted(tmp_path.iterdir())  # 0, 1, 1b, 2
    reader = ImageFolderReader(tmp_path, files, image_fps=10.0, loop=False)
    got = list(reader.frames())
    assert [t for t, _ in got] == [0.0, 0.1, 0.3]  # the unreadable image still takes its slot
    assert [int(img[0, 0, 0]) for _, img in got] == [0, 40, 80] and got[0][1].shape == (20, 30, 3)
    assert reader.warnings == ["unreadable image skipped: 1b.png"]
    with pytest.raises(DmsError, match="image_fps"):
        ImageFolderReader(tmp_path, files, image_fps=0.0, loop=False)


def test_folder_in_natural_order_with_names(tmp_path: Path) -> None:
    """f1, f2, f10 (not f1, f10, f2), each frame named after its file, through the source and the pipeline."""
    from dms.config import load_config
    from dms.pipeline import iter_records
    from dms.sources import list_images, natural_key, open_source

    for n in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"f{n}.png"), np.full((24, 32, 3), n, np.uint8))
    assert [p.name for p in list_images(tmp_path)] == ["f1.png", "f2.png", "f10.png"]
    assert sorted(["b10", "B9", "a"], key=natural_key) == ["a", "B9", "b10"]
    with open_source(tmp_path) as src:
        frames = list(src)
    assert [f.name for f in frames] == ["f1.png", "f2.png", "f10.png"]
    assert [int(f.image[0, 0, 0]) for f in frames] == [1, 2, 10]  # the name is that frame's file
    records = list(iter_records(tmp_path, load_config(None)))
    assert [r.image_name for r in records] == ["f1.png", "f2.png", "f10.png"]
    assert all(not r.face_present for r in records)  # flat grey: no face, and the run still names its frames


def test_unreadable_image_warns_on_stderr_once_per_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Through ``hmvfas dms``: each corrupt file named once on stderr (not only in summary.json), also when
    --loop passes over it again; the summary lists the same files once."""
    import itertools
    import json

    from bridge.cli import main as cli_main

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((24, 32, 3), 10 * i, np.uint8))
    (folder / "f1.png").write_bytes(b"\x89PNG broken")
    (folder / "f3.png").write_bytes(b"")
    assert cli_main(["dms", str(folder), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "unreadable image skipped" in line]
    assert lines == [
        f"hmvfas: unreadable image skipped: {folder / 'f1.png'}",
        f"hmvfas: unreadable image skipped: {folder / 'f3.png'}",
    ]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["frames_processed"] == 2
    assert summary["source_warnings"] == ["unreadable image skipped: f1.png", "unreadable image skipped: f3.png"]
    # three passes of a looping reader: still one warning per file
    reader = ImageFolderReader(folder, sorted(folder.iterdir()), image_fps=10.0, loop=True)
    got = list(itertools.islice(reader.frames(), 6))
    assert [t for t, _ in got] == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert reader.warnings == ["unreadable image skipped: f1.png", "unreadable image skipped: f3.png"]
