"""The screenshot tool waits until the viewer has drawn the recording (bridge.recording.screenshot.LoadWatch):
driven here by synthetic screenshots and a fake clock, so the decision is checked frame by frame (the browser
itself runs in tests/test_recording_browser.py)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from bridge.errors import BridgeError
from bridge.recording.screenshot import LoadWatch, main, mean_abs_diff, wait_until_loaded

H, W = 60, 80
LOADING = np.full((H, W, 3), 20, np.uint8)  # the dark loading page


def _spinner(k: int) -> np.ndarray:
    """The loading page with a moving 6x6 spinner (a different place on each poll)."""
    img = LOADING.copy()
    x = 5 + 7 * (k % 8)
    img[10:16, x : x + 6] = 255
    return img


def _viewer(stage: int) -> np.ndarray:
    """The drawn viewer: panels filled in stage by stage (stage 3 = everything)."""
    img = LOADING.copy()
    img[:, : W // 2] = 120  # the camera panel
    if stage >= 2:
        img[: H // 2, W // 2 :] = 200  # the signals
    if stage >= 3:
        img[H // 2 :, W // 2 :] = 90  # the decoded image / events
    return img


class FakeScreen:
    """Screenshots from a script of (until_t_s, image-of-t) and a clock that the sleeps advance."""

    def __init__(self, script: list[tuple[float, object]]) -> None:
        self.script = script
        self.t = 0.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s

    def snap(self) -> np.ndarray:
        for until, image in self.script:
            if self.t < until:
                return image(self.t) if callable(image) else image  # type: ignore[return-value]
        last = self.script[-1][1]
        return last(self.t) if callable(last) else last  # type: ignore[return-value]


def test_mean_abs_diff() -> None:
    a, b = np.zeros((2, 2, 3), np.uint8), np.full((2, 2, 3), 255, np.uint8)
    assert mean_abs_diff(a, b) == 255.0 and mean_abs_diff(a, a) == 0.0
    assert mean_abs_diff(a, np.zeros((3, 2, 3), np.uint8)) == float("inf")


def test_waits_through_spinner_and_partial_drawing_then_captures() -> None:
    """Loading page to 8 s (spinner), then panels appear at 8, 14 and 20 s; with polls every 2 s and a 10 s
    settle the recording counts as loaded at the first poll >= 30 s (20 + 10), not before."""
    screen = FakeScreen(
        [
            (8.0, lambda t: _spinner(int(t))),
            (14.0, _viewer(1)),
            (20.0, _viewer(2)),
            (1e9, _viewer(3)),
        ]
    )
    waited = wait_until_loaded(screen.snap, timeout_s=300, poll_s=2.0, settle_s=10.0, clock=screen.clock,
                               sleep=screen.sleep)
    assert waited == 30.0
    assert mean_abs_diff(screen.snap(), _viewer(3)) == 0.0  # the picture it stopped on is the complete one


def test_a_still_loading_page_is_not_loaded() -> None:
    """A loading page that does not move never counts as drawn: the timeout says so."""
    screen = FakeScreen([(1e9, LOADING)])
    with pytest.raises(BridgeError, match="after 30 s .it still showed the loading page"):
        wait_until_loaded(screen.snap, timeout_s=30, poll_s=2.0, settle_s=10.0, clock=screen.clock,
                          sleep=screen.sleep)
    assert screen.t == 30.0


def test_a_picture_that_keeps_changing_times_out_clearly() -> None:
    screen = FakeScreen([(1e9, lambda t: _viewer(1) if int(t) % 4 else _viewer(2))])
    with pytest.raises(BridgeError, match="the picture was still changing.*--timeout"):
        wait_until_loaded(screen.snap, timeout_s=20, poll_s=2.0, settle_s=10.0, clock=screen.clock,
                          sleep=screen.sleep)


def test_load_watch_settle_counts_from_the_last_change() -> None:
    watch = LoadWatch(settle_s=4.0)
    frames: Iterator[tuple[float, np.ndarray]] = iter(
        [(0.0, LOADING), (1.0, _viewer(1)), (2.0, _viewer(1)), (3.0, _viewer(2)), (6.0, _viewer(2)),
         (7.0, _viewer(2))]
    )
    assert [watch.add(t, img) for t, img in frames] == [False, False, False, False, False, True]


def test_missing_recording_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: object) -> None:
    assert main(["/nonexistent/x.rrd", "out.png"]) == 2
    assert capsys.readouterr().err.strip() == "screenshot: error: no such recording: /nonexistent/x.rrd"


def test_a_still_picture_counts_only_once_the_viewer_has_read_the_whole_file() -> None:
    """The viewer draws the first chunks (a still picture from 4 s) and reports the whole file read at 20 s:
    the settle time counts from then, so the capture comes at 30 s (20 + 10), not at 14 s."""
    screen = FakeScreen([(4.0, lambda t: _spinner(int(t))), (1e9, _viewer(3))])
    waited = wait_until_loaded(screen.snap, timeout_s=300, poll_s=2.0, settle_s=10.0, clock=screen.clock,
                               sleep=screen.sleep, data_in=lambda: screen.t >= 20.0)
    assert waited == 30.0
    never = FakeScreen([(1e9, _viewer(3))])
    with pytest.raises(BridgeError, match="had not reported the whole file read"):
        wait_until_loaded(never.snap, timeout_s=20, poll_s=2.0, settle_s=10.0, clock=never.clock,
                          sleep=never.sleep, data_in=lambda: False)


def test_a_ready_test_replaces_stillness_for_a_live_view() -> None:
    """A live view keeps changing (here: a spinner that never stops beside the panels); with ``ready`` the
    capture comes at the first poll whose picture passes it (the third panel drawn at 12 s)."""

    def live(t: float) -> np.ndarray:
        img = _viewer(3 if t >= 12.0 else 1)
        img[0:4, int(t) % 40 : int(t) % 40 + 4] = 255  # the moving latency readout
        return img

    screen = FakeScreen([(4.0, lambda t: _spinner(int(t))), (1e9, live)])

    def third_panel(img: np.ndarray) -> bool:
        return bool(np.all(img[H // 2 + 5 :, W // 2 + 5 :] == 90))

    waited = wait_until_loaded(screen.snap, timeout_s=60, poll_s=2.0, clock=screen.clock, sleep=screen.sleep,
                               ready=third_panel)
    assert waited == 12.0


def test_the_file_is_in_only_when_the_viewer_says_its_data_source_finished() -> None:
    """The console lines of Rerun 0.41's web viewer loading a file, as seen (in this order, 31 s and 240 s after
    the page loaded on the loaded 2-core machine): the first means downloaded, the layout still says "No data"."""
    from bridge.recording.screenshot import FILE_READ_MESSAGE

    decoded = 'DEBUG re_log_encoding::rrd::stream_from_http: Finished decoding .rrd file from "http://127.0.0.1:34955/r.rrd"…\n'
    finished = "DEBUG re_viewer::app::logic: Data source http://127.0.0.1:34955/r.rrd has finished\n"
    assert FILE_READ_MESSAGE.search(decoded) is None
    assert FILE_READ_MESSAGE.search(finished) is not None
