"""Rebuild ``grid_joined_covered.mp4`` from the two GRID clips in this folder (OpenCV only, no ffmpeg).

Content, 25 fps, 360x288, 10.6 s: ``bbaf2n.mpg`` (3.0 s), ``id2_vcd_swwp2s.mpg`` (3.0 s), 1.6 s of dark
frames (grey level 12: the camera covered, no face), then ``bbaf2n.mpg`` again (3.0 s). Encoded with OpenCV's
MPEG-4 part 2 writer (``mp4v``). Run from the repository root::

    .venv/bin/python sample_videos/make_demo_clip.py
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "grid_joined_covered.mp4"
FPS = 25.0
SIZE = (360, 288)  # width, height
COVERED_FRAMES = 40  # 1.6 s


def _copy(writer: cv2.VideoWriter, path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        writer.write(frame)
        n += 1
    cap.release()
    return n


def main() -> int:
    tmp = OUT.with_name(".grid_joined_covered.tmp.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), FPS, SIZE)
    if not writer.isOpened():
        raise SystemExit("OpenCV cannot write mp4v video here")
    n = _copy(writer, HERE / "bbaf2n.mpg") + _copy(writer, HERE / "id2_vcd_swwp2s.mpg")
    dark = np.full((SIZE[1], SIZE[0], 3), 12, np.uint8)
    for _ in range(COVERED_FRAMES):
        writer.write(dark)
    n += COVERED_FRAMES + _copy(writer, HERE / "bbaf2n.mpg")
    writer.release()
    tmp.replace(OUT)
    print(f"wrote {OUT} ({n} frames, {n / FPS:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
