"""Pieces both recorders share: finite scalars, scalar logging, the stream + worker lifecycle."""

from __future__ import annotations

import atexit
import math
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from bridge.recording import layout
from bridge.recording.config import RecordingConfig
from bridge.recording.sinks import LiveViewer, OpenStream, open_stream
from bridge.recording.worker import LogWorker, WorkerStats

T = TypeVar("T")


def finite(value: Any) -> float | None:
    """``value`` as a float when it is a finite number, else None (unknown values leave a gap in the plot)."""
    if isinstance(value, bool):
        return float(value)
    if value is None or isinstance(value, str):
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


class Recorder:
    """Base: one RecordingStream with its sinks, fed by one LogWorker; context manager; closes at exit."""

    def __init__(self, config: RecordingConfig, handle: Callable[[Any], None],
                 strip_image: Callable[[Any], Any] | None = None, name: str = "rerun-log",
                 on_idle: Callable[[], None] | None = None) -> None:
        self.config = config
        self._open: OpenStream | None = None
        if config.enabled:
            live = config.spawn or config.serve or config.connect_url is not None
            self._open = open_stream(config, layout.default_blueprint(live=live))
        self.stream: Any = self._open.stream if self._open is not None else None
        self._worker: LogWorker[Any] | None = None
        if self._open is not None:
            self._worker = LogWorker(handle, maxsize=config.queue_size, policy=config.queue_policy,
                                     strip_image=strip_image, on_idle=on_idle, name=name)
            atexit.register(self.close)
        self._closed = False

    @property
    def enabled(self) -> bool:
        return self._worker is not None

    @property
    def viewer(self) -> LiveViewer | None:
        return self._open.viewer if self._open is not None else None

    @property
    def stats(self) -> WorkerStats:
        return self._worker.stats if self._worker is not None else WorkerStats()

    def _submit(self, item: Any, droppable: bool = True) -> bool:
        return self._worker.submit(item, droppable=droppable) if self._worker is not None else False

    def _style(self, paths: Mapping[str, tuple[str, tuple[int, int, int]]] | None = None) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        for path, (name, color) in (paths or {}).items():
            self.stream.log(path, rr.SeriesLines(names=name, colors=[color], widths=1.5), static=True)

    def _style_states(self, lanes: Mapping[str, tuple[tuple[str, str, tuple[int, int, int]], ...]]) -> None:
        """The labels and colours of each state lane's values (layout.STATES), static."""
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        for path, values in lanes.items():
            self.stream.log(path, rr.StateConfiguration(values=[v for v, _, _ in values],
                                                        labels=[lb for _, lb, _ in values],
                                                        colors=[c for _, _, c in values]), static=True)

    def scalar(self, path: str, value: Any) -> None:
        # lazy: loads rerun (heavy, optional)
        import rerun as rr

        v = finite(value)
        if v is not None:
            self.stream.log(path, rr.Scalars(v))

    def _summary(self) -> str:
        s = self.stats
        return (f"recorder: {s.handled} items logged, {s.images_dropped} images and {s.items_dropped} "
                f"items dropped (queue max depth {s.max_depth}), {s.errors} errors, "
                f"mean {s.mean_handle_ms:.2f} ms per item")

    def close(self, stop_viewer: bool = True) -> None:
        """Write out everything queued, flush the sinks, move the .rrd into place (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        if self._worker is not None:
            self._worker.close()
        if self._open is not None:
            # lazy: loads rerun (heavy, optional)
            import rerun as rr

            if self.stats.items_dropped or self.stats.images_dropped or self.stats.errors:
                self.stream.set_time(layout.TL_WALL, timestamp=time.time())
                summary = rr.TextLog(self._summary(), level=rr.TextLogLevel.WARN)
                self.stream.log(layout.RECORDER_EVENTS, summary)
            self._open.close(stop_viewer=stop_viewer)

    def __enter__(self: T) -> T:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        """Close. A web viewer this recorder started keeps serving the recording until Ctrl-C when the block
        ended normally (a process run alone with --rerun-serve); on an error it is stopped at once."""
        viewer = self.viewer
        if exc_type is None and viewer is not None and viewer.is_web and viewer.running:
            self.close(stop_viewer=False)
            print(f"hmvfas: still serving the recording at {viewer.web_url} (Ctrl-C to stop)",
                  file=sys.stderr, flush=True)
            viewer.wait_until_interrupted()
        else:
            self.close()
