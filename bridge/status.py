"""Live status of the two processes: the controller's status line, and the Zenoh peer count both show.

The vision process's line is :class:`dms.live_status.LiveStatus` with :func:`zenoh_peers` and the controller
match added (``bridge.vision_main``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from bridge.controller_node import RunResult
from bridge.receiver import DriverStateReceiver
from bridge.schema import ControlStateMsg
from control.infra.statusline import StatusLine, fmt_seconds


def zenoh_peers(session: Any) -> int:
    """The Zenoh peers and routers linked to ``session`` now (0 while it closes)."""
    try:
        return len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
    except Exception:  # the session is closing
        return 0


class ControllerStatus:
    """The controller's live status line (sim time, mode, R, eta, vision liveliness, peers, deadline misses),
    redrawn twice a second from its own thread (the 100 Hz loop only stores its newest step) when stderr is a
    terminal; otherwise nothing is added to the loop at all (``publish`` is the forward itself)."""

    def __init__(
        self,
        receiver: DriverStateReceiver,
        session: Any,
        duration_s: float,
        allowed: bool,
        forward: Callable[[ControlStateMsg], None] | None,
    ) -> None:
        self.line = StatusLine("hmvfas control: ", enabled=None if allowed else False)
        self.receiver = receiver
        self.session = session
        self.duration_s = duration_s
        self.forward = forward
        self.last: ControlStateMsg | None = None
        self.publish: Callable[[ControlStateMsg], None] | None = self._keep if self.line.enabled else forward
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def _keep(self, msg: ControlStateMsg) -> None:
        self.last = msg
        if self.forward is not None:
            self.forward(msg)

    def start(self, result: RunResult) -> None:
        if not self.line.enabled:
            return
        self.line.attach_logging()

        def run() -> None:
            while not self._done.wait(self.line.min_interval_s):
                self.line.show(self.text(result))

        self._thread = threading.Thread(target=run, name="status-line", daemon=True)
        self._thread.start()

    def text(self, result: RunResult) -> str:
        msg = self.last
        alive = "alive" if self.receiver.snapshot().vision_alive else "GONE"
        peers = zenoh_peers(self.session)
        if msg is None:
            return f"waiting | vision {alive} | peers {peers}"
        mode = msg.mode if msg.reason is None else f"{msg.mode} ({msg.reason})"
        return (
            f"t {msg.sim_time_s:.1f}/{self.duration_s:.0f} s | {mode} | R {fmt_seconds(msg.reaction_time_s)} | "
            f"eta {msg.eta:.2f} | vision {alive} | peers {peers} | misses {result.deadline_misses}"
        )

    def close(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.line.close()
