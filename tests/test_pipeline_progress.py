"""Progress bar: drawn on a terminal with fps and ETA, silent otherwise."""

from __future__ import annotations

import io

from dms.progress import Progress, format_eta, render


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_format_eta() -> None:
    assert format_eta(0) == "0:00" and format_eta(75.4) == "1:15" and format_eta(3725) == "1:02:05"
    assert format_eta(None) == "?" and format_eta(float("nan")) == "?" and format_eta(-1) == "?"


def test_render_percent_fps_eta() -> None:
    text = render("clip", 30, 120, 15.0, width=10)
    # 30/120 = 25 % -> 2.5 -> round to 2 of 10 cells; (120-30)/15 fps = 6 s left
    assert "|##........|" in text and "30/120" in text and " 25%" in text and "15.0 fps" in text
    assert text.endswith("ETA 0:06")
    assert render("cam", 7, None, None) == "cam 7 frames   ... fps"


def test_progress_draws_only_on_a_terminal() -> None:
    t = [0.0]
    tty = _Tty()
    p = Progress("clip", 10, stream=tty, min_interval_s=0.5, clock=lambda: t[0])
    for _ in range(10):
        t[0] += 0.1
        p.update()
    p.close()
    frames = tty.getvalue().split("\r")
    assert len(frames) - 1 == 3  # first update, one redraw 0.5 s later, the final draw on close
    assert "10/10 100%" in frames[-1] and "10.0 fps" in frames[-1] and tty.getvalue().endswith("\n")
    plain = io.StringIO()  # not a TTY: nothing at all
    q = Progress("clip", 10, stream=plain)
    q.update(5)
    q.close()
    assert plain.getvalue() == ""


def test_finished_stream_completes_the_bar_when_the_header_overstated_the_count() -> None:
    tty = _Tty()
    p = Progress("zju", 148, stream=tty, min_interval_s=0.0, clock=lambda: 1.0)
    p.update(141)
    p.close(finished=True)
    assert "141/141 100%" in tty.getvalue().split("\r")[-1]
