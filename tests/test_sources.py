"""Frame sources: every source kind, timestamps from the container, live pacing and drops, bad input."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.sources import Frame, as_bgr, open_source
from tests.data_paths import SAMPLES, shared

VIDEOS = SAMPLES


def _write_video(path: Path, n: int, fps: float = 25.0, size: tuple[int, int] = (64, 48)) -> None:
    fourcc = cv2.VideoWriter.fourcc(*("MJPG" if path.suffix == ".avi" else "mp4v"))
    writer = cv2.VideoWriter(str(path), fourcc, fps, size)
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), (i * 5) % 256, np.uint8))
    writer.release()


def test_mpeg1_clip_timestamps_follow_container_rate() -> None:
    # SOURCES.md: bbaf2n.mpg is MPEG-1 360x288, 25 fps, 75 frames.
    with open_source(VIDEOS / "bbaf2n.mpg") as src:
        frames = list(src)
        assert src.fps == pytest.approx(25.0)
        assert src.frame_count_hint == 75
        assert src.dropped_frames == 0
        assert src.kind == "video"
    assert len(frames) == 75
    assert [f.index for f in frames] == list(range(75))
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(75) / 25.0, atol=1e-6)
    for f in frames[:3]:
        assert f.image.shape == (288, 360, 3) and f.image.dtype == np.uint8
    walls = [f.capture_wall_s for f in frames]
    assert walls == sorted(walls)


def test_mp4_clip() -> None:
    # carphone: H.264 176x144, 29.97 fps, 120 frames, 4.0 s.
    with open_source(shared("videos", "carphone_pristine.mp4")) as src:
        frames = list(src)
    assert len(frames) == 120
    np.testing.assert_allclose(frames[-1].timestamp_s, 119 * 1001 / 30000, atol=1e-3)
    assert frames[0].image.shape == (144, 176, 3)


def test_indeo_null_frames_appear_as_timestamp_gaps() -> None:
    # SOURCES.md: the header says ~149 frames at 30 fps, FFmpeg returns 94-141, the clip spans about 4.9 s.
    with open_source(shared("videos", "000003M_FNN.avi")) as src:
        frames = list(src)
        hint = src.frame_count_hint
        fps = src.fps
        assert src.warnings == []  # null frames are not truncation
    assert fps is not None and hint is not None
    assert 94 <= len(frames) <= 141 < hint
    ts = np.array([f.timestamp_s for f in frames])
    assert ts[-1] == pytest.approx(4.9, abs=0.15)
    steps = np.diff(ts) * fps  # in frame periods
    assert np.all(steps > 0.5)
    np.testing.assert_allclose(steps, np.round(steps), atol=0.05)  # gaps are whole frame periods
    assert steps.max() >= 2  # at least one null frame skipped
    # the container index round(t * fps) never collides and spans the header's frame count
    idx = np.round(ts * fps).astype(int)
    assert len(set(idx.tolist())) == len(idx) and idx[-1] <= hint


def test_image_folder_sorted_with_nominal_timestamps(tmp_path: Path) -> None:
    names = ["b_002.png", "a_001.png", "c_003.jpg"]
    for k, name in enumerate(names):
        cv2.imwrite(str(tmp_path / name), np.full((20, 30, 3), 40 * (k + 1), np.uint8))
    cv2.imwrite(str(tmp_path / "d_004.png"), np.full((20, 30), 200, np.uint8))  # grayscale
    (tmp_path / "notes.txt").write_text("not an image")
    with open_source(tmp_path, image_fps=10.0) as src:
        frames = list(src)
        assert src.kind == "images" and src.frame_count_hint == 4
    assert [f.index for f in frames] == [0, 1, 2, 3]
    np.testing.assert_allclose([f.timestamp_s for f in frames], [0.0, 0.1, 0.2, 0.3])
    # sorted by name: a_001 (80), b_002 (40), c_003 (120, jpeg), d_004 (gray 200 -> BGR)
    assert int(frames[0].image[0, 0, 0]) == 80 and int(frames[1].image[0, 0, 0]) == 40
    assert abs(int(frames[2].image[5, 5, 0]) - 120) <= 2
    assert frames[3].image.shape == (20, 30, 3) and np.all(frames[3].image == 200)


def test_as_bgr_conversions() -> None:
    assert as_bgr(np.zeros((4, 5), np.uint8)).shape == (4, 5, 3)  # type: ignore[union-attr]
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., 2] = 9
    out = as_bgr(bgra)
    assert out is not None and out.shape == (4, 5, 3) and np.all(out[..., 2] == 9)
    assert as_bgr(None) is None and as_bgr(np.zeros((0, 0, 3), np.uint8)) is None
    assert as_bgr(np.zeros((4, 5, 3), np.float32)) is None


class FakeCamera:
    """Stands in for cv2.VideoCapture(index): frames at 100 fps of camera clock, then the device fails."""

    def __init__(self, n: int, opened: bool = True, period_s: float = 0.0) -> None:
        self.n, self.opened, self.period_s, self.k, self.released = n, opened, period_s, 0, False

    def isOpened(self) -> bool:
        return self.opened

    def read(self) -> tuple[bool, Any]:
        if self.k >= self.n:
            return False, None
        if self.period_s:
            time.sleep(self.period_s)
        self.k += 1
        return True, np.full((8, 8, 3), self.k % 256, np.uint8)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return 1000.0 + 10.0 * self.k  # camera clock, ms
        if prop == cv2.CAP_PROP_FPS:
            return 100.0
        return 0.0

    def release(self) -> None:
        self.released = True


def test_fake_camera_uses_device_clock_and_stops_after_failures() -> None:
    cams: list[FakeCamera] = []

    def factory(target: Any) -> FakeCamera:
        assert target == 3
        cams.append(FakeCamera(12))
        return cams[-1]

    with open_source(None, camera=3, capture_factory=factory, camera_max_failures=2) as src:
        assert src.kind == "camera" and src.live and src.fps == 100.0
        frames = []
        for f in src:
            frames.append(f)
        assert any("consecutive failed reads" in w for w in src.warnings)
        delivered, dropped = src.frames_delivered, src.dropped_frames
    assert delivered + dropped == 12  # every captured frame was either delivered or counted as dropped
    ts = [f.timestamp_s for f in frames]
    assert ts == sorted(ts) and ts[-1] == pytest.approx(1.12)
    assert cams[0].released


def test_camera_latest_frame_semantics_with_slow_consumer() -> None:
    factory = lambda _t: FakeCamera(40, period_s=0.005)  # noqa: E731
    with open_source(0, capture_factory=factory, camera_max_failures=1) as src:
        got = []
        for f in src:
            got.append(f.index)
            time.sleep(0.03)
        assert src.dropped_frames > 10
        assert src.frames_delivered + src.dropped_frames == 40
    assert got == sorted(got) and got[-1] == 39  # the newest frame is never lost


def test_unopenable_camera_is_one_line_error() -> None:
    with pytest.raises(DmsError, match="cannot open camera 7"):
        open_source(None, camera=7, capture_factory=lambda _t: FakeCamera(0, opened=False))


def test_live_replay_paces_at_real_time_and_drops_when_slow() -> None:
    clip = VIDEOS / "id2_vcd_swwp2s.mpg"  # 75 frames, 3.0 s
    t0 = time.monotonic()
    with open_source(clip, live=True) as src:
        fast = list(src)
        fast_dropped = src.dropped_frames
    fast_s = time.monotonic() - t0
    assert 2.4 < fast_s < 6.0  # ~2.96 s of timestamps, generous bounds for a loaded machine
    assert len(fast) + fast_dropped == 75
    # frames are released no earlier than their timestamps
    start = fast[0].capture_wall_s - fast[0].timestamp_s
    assert all(f.capture_wall_s - start >= f.timestamp_s - 0.02 for f in fast)

    t0 = time.monotonic()
    with open_source(clip, live=True) as src:
        slow = []
        for f in src:
            slow.append(f)
            time.sleep(0.12)  # 3x slower than the 25 fps camera
        slow_dropped = src.dropped_frames
    slow_s = time.monotonic() - t0
    assert slow_s < 6.0  # a slow consumer does not make the replay fall behind
    assert slow_dropped >= 30 and len(slow) + slow_dropped == 75
    assert slow[-1].index == 74
    # a dropped frame keeps its index: delivered frames carry the recorded run's timestamps for that index
    for f in slow:
        assert f.timestamp_s == pytest.approx(f.index / 25.0, abs=1e-6)


def test_live_loop_timestamps_keep_increasing(tmp_path: Path) -> None:
    clip = tmp_path / "short.avi"
    _write_video(clip, 10, fps=50.0)  # 0.2 s per pass
    got: list[Frame] = []
    with open_source(clip, live=True, loop=True, live_queue_size=64) as src:
        for f in src:
            got.append(f)
            if len(got) >= 25:
                break
    ts = [f.timestamp_s for f in got]
    assert [f.index for f in got] == list(range(25))
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    np.testing.assert_allclose(ts, np.arange(25) / 50.0, atol=1e-6)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.mp4", "no such file"),
        (lambda p: (p / "empty").mkdir() or p / "empty", "no videos or images"),
        (lambda p: (p / "zero.mp4").write_bytes(b"") or p / "zero.mp4", "empty file"),
        (lambda p: (p / "text.mp4").write_text("hello, not a video\n" * 50) or p / "text.mp4", "cannot"),
    ],
    ids=["missing", "empty-dir", "zero-byte", "text-named-mp4"],
)
def test_bad_input_is_one_line_dms_error(tmp_path: Path, make: Any, match: str) -> None:
    with pytest.raises(DmsError, match=match) as info:
        open_source(make(tmp_path))
    assert "\n" not in str(info.value)


def test_folder_of_videos_points_to_batch_mode(tmp_path: Path) -> None:
    _write_video(tmp_path / "a.avi", 3)
    with pytest.raises(DmsError, match="batch"):
        open_source(tmp_path)


def test_truncated_video_decodes_what_it_can_then_warns(tmp_path: Path) -> None:
    full = tmp_path / "full.avi"
    _write_video(full, 50)
    data = full.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    with open_source(cut) as src:
        frames = list(src)
        warnings = src.warnings
    assert 1 <= len(frames) < 50
    assert any("truncated" in w for w in warnings)
    np.testing.assert_allclose([f.timestamp_s for f in frames], np.arange(len(frames)) / 25.0, atol=1e-6)
    # a truncated mp4 loses its index (moov atom) and cannot be opened at all: one-line error
    mp4 = tmp_path / "full.mp4"
    _write_video(mp4, 50)
    d = mp4.read_bytes()
    (tmp_path / "cut.mp4").write_bytes(d[: len(d) // 2])
    with pytest.raises(DmsError, match="cannot"):
        open_source(tmp_path / "cut.mp4")


def test_close_mid_stream_stops_decode_thread() -> None:
    src = open_source(shared("videos", "carphone_pristine.mp4"), queue_size=2)
    first = next(src)
    assert first.index == 0
    src.close()
    assert src._thread is not None and not src._thread.is_alive()
    with pytest.raises(StopIteration):
        next(src)


def test_mp4_sample_clip() -> None:
    # sample_videos/grid_joined_covered.mp4: MPEG-4 part 2, 360x288, 25 fps, 265 frames (10.6 s), shipped.
    with open_source(SAMPLES / "grid_joined_covered.mp4") as src:
        frames = list(src)
        assert src.warnings == [] and not src.truncated
    assert len(frames) == 265
    np.testing.assert_allclose([f.timestamp_s for f in frames[:3]], [0.0, 0.04, 0.08], atol=1e-6)
    np.testing.assert_allclose(frames[-1].timestamp_s, 264 / 25, atol=1e-3)
    assert frames[0].image.shape == (288, 360, 3)
