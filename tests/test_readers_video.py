"""dms.readers.video: container timestamps, looping, non-video input (the reader alone, no thread)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dms.errors import DmsError
from dms.readers.capture import default_capture_factory
from dms.readers.video import VideoReader

SAMPLES = Path(__file__).resolve().parents[1] / "sample_videos"


def test_video_reader_container_timestamps_and_loop() -> None:
    # sample_videos/SOURCES.md: bbaf2n.mpg is 75 frames at 25 fps
    reader = VideoReader(SAMPLES / "bbaf2n.mpg", default_capture_factory, loop=True)
    assert (reader.name, reader.fps, reader.frame_count_hint) == ("bbaf2n.mpg", 25.0, 75)
    ts = []
    for t, image in reader.frames():
        assert image.shape == (288, 360, 3) and image.dtype == np.uint8
        ts.append(t)
        if len(ts) == 160:
            break
    reader.close()
    # second pass continues one frame period after the last frame of the first: 75 / 25 = 3.0 s
    np.testing.assert_allclose(ts, np.arange(160) / 25.0, atol=1e-9)
    assert reader.warnings == [] and reader.truncated is False


def test_video_reader_rejects_non_video(tmp_path: Path) -> None:
    fake = tmp_path / "x.mp4"
    fake.write_text("not a video")
    with pytest.raises(DmsError, match="x.mp4"):
        VideoReader(fake, default_capture_factory, loop=False)
