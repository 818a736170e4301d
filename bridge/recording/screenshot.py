"""Screenshots of the Rerun web viewer in Debian's headless Chromium, driven by Playwright.

The wasm viewer compiles after the page's load event and JPEG frames decode later still, so a fixed wait
(40 s on a software rasteriser) is what works; see shared docs/zenoh-rerun-notes.md section 7.
``python -m bridge.recording.screenshot REC.rrd OUT.png`` serves a recording on 127.0.0.1 and saves one: the
viewer loads the file over plain HTTP (``?url=http://.../REC.rrd``), which is much faster in a
software-rendered browser than streaming the same file through the gRPC proxy.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from bridge.errors import BridgeError
from bridge.recording.sinks import LiveViewer
from control.infra.atomic import atomic_target

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")


def capture(url: str, out_png: Path, *, wait_s: float = 40.0, width: int = 1600, height: int = 1000,
            first_png: Path | None = None, executable: str = CHROMIUM) -> None:
    """Open ``url`` headless, wait ``wait_s``, save a screenshot (one right after load to ``first_png``)."""
    if not os.access(executable, os.X_OK):
        raise BridgeError(f"{executable} not found: install Debian chromium (apt-get install chromium)")
    try:
        # lazy: loads playwright (heavy, optional)
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise BridgeError("playwright is not installed (pip install playwright)") from exc
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, headless=True, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url, wait_until="load", timeout=60_000)
            if first_png is not None:
                page.screenshot(path=str(first_png))
            page.wait_for_timeout(wait_s * 1000.0)
            with atomic_target(out_png, suffix=".tmp.png") as tmp:  # playwright picks the format by the name
                page.screenshot(path=str(tmp))
        finally:
            browser.close()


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
    ap = argparse.ArgumentParser(prog="python -m bridge.recording.screenshot",
                                 description="Serve a .rrd in the web viewer on 127.0.0.1 and screenshot it.")
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path, help="PNG to write")
    ap.add_argument("--wait", type=float, default=40.0, help="seconds to wait after load (default 40)")
    ap.add_argument("--size", default="1600x1000", help="viewport WxH (default 1600x1000)")
    args = ap.parse_args(argv)
    try:
        if not args.rrd.is_file():
            raise BridgeError(f"no such recording: {args.rrd}")
        w, h = (int(v) for v in args.size.lower().split("x"))
        with serve_file_in_viewer(args.rrd) as url:
            capture(url, args.out, wait_s=args.wait, width=w, height=h)
    except (BridgeError, ValueError) as exc:
        print(f"screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
