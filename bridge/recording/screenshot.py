"""Screenshots of the Rerun web viewer in Debian's headless Chromium, driven by Playwright.

The wasm viewer compiles after the page's load event and JPEG frames decode later still (40 s and more on a
software rasteriser; see shared docs/zenoh-rerun-notes.md section 7). Two signals say when it is done: the
viewer reports on the browser console when it has taken in a whole file (``Data source URL has finished``,
Rerun 0.41; its earlier ``Finished decoding .rrd file`` only means downloaded: the layout then shows "No data"
for a minute and more while the chunks are ingested, a still picture that is not the recording), and after that
the picture stops changing once everything is drawn (egui repaints only on change, and its spinners move).
:func:`capture` takes a screenshot every ``poll_s`` and saves the last one once the file is in (when
``wait_for_file``) and the picture has changed from the loading page and then stayed the same for ``settle_s``;
after ``timeout_s`` without that it fails in one line (:class:`BridgeError`) instead of saving a half-loaded view.
The decision is :class:`LoadWatch`, a pure function of its inputs.
``python -m bridge.recording.screenshot REC.rrd OUT.png`` serves a recording on 127.0.0.1 and saves one: the
viewer loads the file over plain HTTP (``?url=http://.../REC.rrd``), which is much faster in a
software-rendered browser than streaming the same file through the gRPC proxy.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from bridge.errors import BridgeError
from bridge.logs import configure_logging
from bridge.recording.sinks import LiveViewer
from control.infra.atomic import atomic_target

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")


log = logging.getLogger("hmvfas.screenshot")

DRAWN_MEAN_DIFF = 2.0  # mean |difference| (0-255) from the loading page that counts as "the viewer drew data"
STILL_MEAN_DIFF = 0.05  # mean |difference| between two polls below which the picture counts as unchanged


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two images of one shape, 0-255 scale (inf for different shapes)."""
    if a.shape != b.shape:
        return float("inf")
    return float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16))))


@dataclass
class LoadWatch:
    """Decides, from successive screenshots, when the viewer has loaded and drawn the recording: the picture
    differs from the first one (the loading page) by more than ``drawn`` and has not changed by more than
    ``still`` for ``settle_s``, counted from when the data was all in (``data_in``: the viewer said it read the
    whole file; True from the start for a live stream, where nothing says so). Feed it ``(t_s, image)``;
    ``loaded`` says when. An image of None is a poll the browser could not answer in time (its main thread busy
    compiling or decoding): not still. ``ready`` replaces the stillness test where the caller knows what the
    finished picture shows (a live view never stands still: its latency readout and time cursor move)."""

    settle_s: float = 10.0
    drawn: float = DRAWN_MEAN_DIFF
    still: float = STILL_MEAN_DIFF
    first: np.ndarray | None = None
    last: np.ndarray | None = None
    still_since_s: float | None = None
    changed_from_loading: bool = False
    data_in: bool = True
    ready: Callable[[np.ndarray], bool] | None = None
    history: list[tuple[float, float]] = field(default_factory=list)  # (t_s, change since the previous poll)

    def add(self, t_s: float, image: np.ndarray | None) -> bool:
        """One screenshot at time ``t_s`` (monotonic seconds); True once the recording counts as loaded."""
        if image is None:
            self.history.append((t_s, float("inf")))
            self.still_since_s = None
            return False
        if self.first is None:
            self.first = self.last = image
            return False
        assert self.last is not None
        change = mean_abs_diff(image, self.last)
        self.history.append((t_s, change))
        self.changed_from_loading = self.changed_from_loading or mean_abs_diff(image, self.first) > self.drawn
        if not self.changed_from_loading or not self.data_in:
            self.still_since_s = None  # nothing drawn yet, or the viewer is still reading the file
        elif change > self.still:
            self.still_since_s = t_s  # still moving (a spinner, data being drawn)
        elif self.still_since_s is None:
            self.still_since_s = t_s
        self.last = image
        if self.ready is not None:
            return self.data_in and self.changed_from_loading and self.ready(image)
        return self.loaded(t_s)

    def loaded(self, t_s: float) -> bool:
        return (
            self.changed_from_loading and self.still_since_s is not None and t_s - self.still_since_s >= self.settle_s
        )


def wait_until_loaded(
    snap: Callable[[], np.ndarray | None],
    *,
    timeout_s: float,
    poll_s: float = 2.0,
    settle_s: float = 10.0,
    data_in: Callable[[], bool] = lambda: True,
    ready: Callable[[np.ndarray], bool] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> float:
    """Poll ``snap`` until :class:`LoadWatch` says loaded; returns the seconds waited. ``data_in`` says whether
    the viewer has reported the whole recording read. BridgeError after ``timeout_s`` (saying how far it got)."""
    watch = LoadWatch(settle_s=settle_s, data_in=data_in(), ready=ready)
    start = clock()
    while True:
        image = snap()  # may itself take long: the browser answers when its main thread is free
        watch.data_in = data_in()
        now = clock() - start
        log.debug("viewer poll at %.1f s: change %s", now, "busy" if image is None else
                  f"{mean_abs_diff(image, watch.last):.3f}" if watch.last is not None else "first")
        if watch.add(now, image):
            log.debug("viewer loaded after %.1f s (%s)", now,
                      "the ready test passed" if ready is not None else f"picture unchanged for {settle_s:.1f} s")
            return now
        if now >= timeout_s:
            what = (
                "the viewer had not reported the whole file read" if not watch.data_in
                else "the picture was still changing" if watch.changed_from_loading
                else "it still showed the loading page"
            )
            raise BridgeError(
                f"the viewer had not finished drawing after {timeout_s:.0f} s ({what}); give a longer --timeout"
            )
        sleep(poll_s)


# the viewer's console line once it has taken in a whole file ("Data source URL has finished", Rerun 0.41)
FILE_READ_MESSAGE = re.compile(r"Data source \S+ has finished")


def capture(url: str, out_png: Path, *, timeout_s: float = 600.0, settle_s: float = 10.0, poll_s: float = 2.0,
            width: int = 1600, height: int = 1000, first_png: Path | None = None, wait_for_file: bool = False,
            ready: Callable[[np.ndarray], bool] | None = None, executable: str = CHROMIUM) -> float:
    """Open ``url`` headless, wait until the viewer has drawn the recording (:func:`wait_until_loaded`; with
    ``wait_for_file``, only after the viewer said it read the whole file), save a screenshot (one right after
    the load event to ``first_png``; ``ready``: see :class:`LoadWatch`). Returns the seconds waited after load."""
    file_read = threading.Event()

    def on_console(text: str) -> None:
        if FILE_READ_MESSAGE.search(text):
            log.debug("viewer: %s", text.strip())
            file_read.set()

    if not os.access(executable, os.X_OK):
        raise BridgeError(f"{executable} not found: install Debian chromium (apt-get install chromium)")
    try:
        # lazy: loads playwright (heavy, optional)
        from playwright.sync_api import TimeoutError as PlaywrightTimeout
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise BridgeError("playwright is not installed (pip install playwright)") from exc
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, headless=True, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.on("console", lambda msg: on_console(msg.text))
            page.goto(url, wait_until="load", timeout=60_000)
            if first_png is not None:
                page.screenshot(path=str(first_png))
            def snap() -> np.ndarray | None:
                try:
                    return _png_to_rgb(page.screenshot(timeout=max(poll_s, 1.0) * 15_000.0))
                except PlaywrightTimeout:
                    return None  # the page's main thread is busy (compiling, decoding): still loading

            waited = wait_until_loaded(
                snap,
                data_in=lambda: file_read.is_set() or not wait_for_file,
                ready=ready,
                timeout_s=timeout_s,
                poll_s=poll_s,
                settle_s=settle_s,
                sleep=lambda s: page.wait_for_timeout(s * 1000.0),
            )
            try:
                with atomic_target(out_png, suffix=".tmp.png") as tmp:  # playwright picks the format by the name
                    page.screenshot(path=str(tmp), timeout=60_000.0)
            except PlaywrightTimeout:
                raise BridgeError("the browser did not answer the final screenshot within 60 s") from None
        finally:
            browser.close()
    return waited


def _png_to_rgb(png: bytes) -> np.ndarray:
    # lazy: loads OpenCV (start-up time)
    import cv2

    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BridgeError("the browser returned an unreadable screenshot")
    return np.ascontiguousarray(bgr[..., ::-1])


def colour_pixels(rgb: np.ndarray, colour: Sequence[int], tol: int = 40) -> int:
    """Pixels of an (H, W, 3) image within ``tol`` (per channel) of ``colour``."""
    diff = np.abs(rgb[..., :3].astype(np.int16) - np.asarray(colour, dtype=np.int16))
    return int(np.count_nonzero(np.all(diff <= tol, axis=-1)))


def read_png_rgb(path: Path) -> np.ndarray:
    # lazy: loads OpenCV (start-up time)
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BridgeError(f"cannot read image {path}")
    return np.ascontiguousarray(bgr[..., ::-1])


class _CorsHandler(SimpleHTTPRequestHandler):
    """Static files with ``Access-Control-Allow-Origin: *`` (the viewer page is on another port)."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, format: str, *args: Any) -> None:
        pass


@contextmanager
def serve_file_in_viewer(rrd: Path) -> Iterator[str]:
    """The web viewer (``rerun --serve-web``, 127.0.0.1) opening ``rrd`` served over HTTP; yields the URL."""

    handler = functools.partial(_CorsHandler, directory=str(rrd.resolve().parent))
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, name="rrd-http", daemon=True)
    thread.start()
    viewer = LiveViewer.serve_web("127.0.0.1", 0, 0)
    try:
        viewer.start()
        assert viewer.web_url is not None
        file_url = f"http://127.0.0.1:{httpd.server_address[1]}/{quote(rrd.name)}"
        yield viewer.web_url.split("?")[0] + "?url=" + quote(file_url, safe="")
    finally:
        viewer.stop()
        httpd.shutdown()
        httpd.server_close()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bridge.recording.screenshot",
        description="Serve a .rrd in the web viewer on 127.0.0.1 and screenshot it once the viewer has drawn it "
        "(the picture changed from the loading page, then stayed the same for --settle seconds). Exit status: 0 "
        "written, 2 bad input or not loaded within --timeout (one line).",
    )
    ap.add_argument("rrd", type=Path, metavar="REC.rrd")
    ap.add_argument("out", type=Path, metavar="OUT.png", help="PNG to write")
    ap.add_argument(
        "--timeout", type=float, default=600.0, metavar="S", help="longest wait for the viewer (default 600)"
    )
    ap.add_argument("--wait", dest="timeout", type=float, help=argparse.SUPPRESS)  # the old fixed wait: now a limit
    ap.add_argument(
        "--settle",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds the picture must stay unchanged to count as drawn (default 10)",
    )
    ap.add_argument("--size", default="1600x1000", metavar="WxH", help="viewport (default 1600x1000)")
    ap.add_argument("-v", "--verbose", action="store_true", help="say what each poll saw (stderr)")
    args = ap.parse_args(argv)
    if args.verbose:

        configure_logging(logging.DEBUG, role="screenshot")
    try:
        if not args.rrd.is_file():
            raise BridgeError(f"no such recording: {args.rrd}")
        w, h = (int(v) for v in args.size.lower().split("x"))
        with serve_file_in_viewer(args.rrd) as url:
            waited = capture(url, args.out, timeout_s=args.timeout, settle_s=args.settle, width=w, height=h,
                             wait_for_file=True)
    except (BridgeError, ValueError) as exc:
        print(f"screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} (the viewer had drawn {args.rrd.name} {waited:.0f} s after the page loaded)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
