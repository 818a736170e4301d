"""End to end: both recorders stream live to the web viewer on 127.0.0.1; headless Debian Chromium shows it.

The check is against the loading page, screenshotted right after the page's load event: the loading page is
dark and has none of the overlay/series colours; the loaded viewer draws the green face box and the named
series in their colours (layout.SERIES), which only happens once the wasm viewer has received the data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bridge.recording import ControlRecorder, RecordingConfig, VisionRecorder, layout
from bridge.recording.screenshot import CHROMIUM, capture, colour_pixels, read_png_rgb
from bridge.recording.sinks import free_port
from tests.recording_support import sample_frames, synthetic_control, synthetic_face, synthetic_record

COLOURS = {
    "face box": layout.BOX_COLOR,
    "eta": layout.SERIES[layout.ETA][1],
    "a_machine": layout.SERIES[layout.A_MACHINE][1],
    "R used": layout.SERIES[layout.CONTROL_R][1],
    "mode lane normal": layout.STATES[layout.MODE][0][2],  # the controller-mode state lane (StateChange)
}


def _drawn(rgb: np.ndarray) -> bool:
    return sum(colour_pixels(rgb, c, tol=30) >= 50 for c in COLOURS.values()) >= 3


@pytest.mark.browser
@pytest.mark.timeout(450)
def test_live_web_viewer_renders_in_headless_chromium(tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} missing: `make test` installs Debian chromium (apt-get install chromium)")
    cfg = RecordingConfig(serve=True, web_port=free_port(), grpc_port=free_port(), queue_policy="block",
                          recording_id="browser-test").with_recording_id()
    vision = VisionRecorder(cfg)
    try:
        assert vision.viewer is not None and vision.viewer.web_url is not None
        web_url = vision.viewer.web_url
        assert web_url.startswith(f"http://127.0.0.1:{cfg.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1")
        ccfg = RecordingConfig(connect_url=vision.viewer.url, recording_id=cfg.recording_id)
        control = ControlRecorder(ccfg)  # the second process streams to the same proxy
        frames = sample_frames(40)
        h, w = frames[0].shape[:2]
        t0 = 1_750_000_000.0
        for i, img in enumerate(frames):
            vision.log(synthetic_record(i, t0), img, synthetic_face(i, w, h))
        for k in range(60):
            control.log_step(synthetic_control(k, t0, failsafe_from=40))
        control.close()
        vision.close(stop_viewer=False)  # flushed to the proxy; keep serving for the browser
        first, final = tmp_path / "loading.png", tmp_path / "viewer.png"
        # a live view never stands still (latency readout, time cursor): ready when the series are drawn
        capture(web_url, final, first_png=first, timeout_s=330.0, ready=_drawn)  # 180 s on a loaded 2-core machine
    finally:
        if vision.viewer is not None:
            vision.viewer.stop()
    loading, shot = read_png_rgb(first), read_png_rgb(final)
    assert shot.shape[:2] == (1000, 1600)
    counts = {name: colour_pixels(shot, c, tol=30) for name, c in COLOURS.items()}
    base = {name: colour_pixels(loading, c, tol=30) for name, c in COLOURS.items()}
    assert all(v == 0 for v in base.values()), base  # the loading page has none of them
    assert sum(v >= 50 for v in counts.values()) >= 3, counts  # as _drawn, on the saved file
    # and the picture changed a lot from the loading page (not just a spinner)
    assert float(np.mean(np.abs(shot.astype(float) - loading.astype(float)))) > 10.0
