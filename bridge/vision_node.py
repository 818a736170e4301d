"""The vision side of the bridge: publish each driver-state estimate, stay visible, answer "latest state".

:class:`VisionPublisher` owns, on one Zenoh session: the publisher on ``hmvfas/<vehicle>/driver/state`` (JSON,
real-time priority, express, congestion control BLOCK: the transport does not drop an estimate when a starved
TX thread lets its two-slot queue fill; a put can only wait while the link's send buffers are full, and Zenoh
closes a link that blocks for 5 s or whose peer is silent for the 1 s lease; the live source keeps only its
newest frame meanwhile), the liveliness token ``hmvfas/<vehicle>/driver/alive`` (its disappearance tells the
controller at once that the vision process is gone), and a queryable on the state key that answers with the
latest payload (a late or reconnecting controller gets the current state without waiting for the next frame,
and the first puts after a link comes up, which Zenoh may lose, are covered), and a matching listener
(Zenoh's matching status: whether a subscriber, i.e. a controller, matches the state key; ``on_matching`` is
called on each change).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from bridge import keys
from bridge.errors import BridgeError
from bridge.schema import DRIVER_STATE_SCHEMA, DRIVER_STATE_SCHEMAS, encode_driver_state
from dms.types import DriverState


class VisionPublisher:
    """Publishes DriverState estimates for one vehicle (use as a context manager, or call ``close``).

    ``schema``: the ``driver_state`` schema of every message (2: R, the frame's flags and the driver states of
    the DriverState; 1: R alone, for a controller that knows only schema 1). ``on_matching``: called with True /
    False when a subscriber (a controller) appears / the last one goes (Zenoh matching status)."""

    def __init__(
        self,
        session: Any,
        vehicle: str,
        schema: int = DRIVER_STATE_SCHEMA,
        on_matching: Callable[[bool], None] | None = None,
    ) -> None:
        # lazy: loads zenoh (start-up time)
        import zenoh

        if schema not in DRIVER_STATE_SCHEMAS:
            raise BridgeError(f"driver_state schema {schema} is not one of {DRIVER_STATE_SCHEMAS}")
        self.vehicle = keys.check_vehicle_id(vehicle)
        self.schema = schema
        self.source_id = uuid.uuid4().hex[:16]  # identifies this publisher instance (restarts get a new one)
        self._key = keys.driver_state(vehicle)
        self._lock = threading.Lock()
        self._latest: bytes | None = None
        self.published = 0
        self._pub = session.declare_publisher(
            self._key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._queryable = session.declare_queryable(self._key, self._on_query)
        self._token = session.liveliness().declare_token(keys.driver_alive(vehicle))
        # Zenoh's matching status: whether any subscriber (a controller) matches the state key right now
        self._on_matching_cb = on_matching
        self.published_matched = 0  # estimates put while a subscriber matched
        self._matching = self._pub.declare_matching_listener(self._on_matching)
        self.matched = bool(self._pub.matching_status.matching)

    def _on_matching(self, status: Any) -> None:
        self.matched = bool(status.matching)
        if self._on_matching_cb is not None:
            self._on_matching_cb(self.matched)

    def _on_query(self, query: Any) -> None:
        # lazy: loads zenoh (start-up time)
        import zenoh

        with self._lock:
            latest = self._latest
        if latest is None:
            query.reply_err(b"no driver state yet")
        else:
            query.reply(self._key, latest, encoding=zenoh.Encoding.APPLICATION_JSON)

    def publish(self, state: DriverState) -> bytes:
        """Encode and put one estimate (publish time stamped just before the put); returns the payload.

        The message ``seq`` counts this publisher's messages (0, 1, 2, ...) so the receiver can tell lost
        messages from frames the live source skipped; the frame index travels as ``frame_index``.
        """
        payload = encode_driver_state(
            state,
            self.vehicle,
            publish_time_s=time.time(),
            seq=self.published,
            source_id=self.source_id,
            schema=self.schema,
        )
        with self._lock:
            self._latest = payload
        self._pub.put(payload)
        self.published += 1
        if self.matched:
            self.published_matched += 1
        return payload

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """True once a matching subscriber exists (then the link is up), False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pub.matching_status.matching:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        for entity in (self._matching, self._token, self._queryable, self._pub):
            try:
                entity.undeclare()
            except Exception:  # the session may already be closed
                pass

    def __enter__(self) -> VisionPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
