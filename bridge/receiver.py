"""The controller's receiving side: validated latest-value driver state, liveliness, and receive statistics.

Zenoh delivers each sample to a short callback on its own thread; the callback validates the payload
(:mod:`bridge.schema`), counts it, and keeps only the newest valid estimate in a lock-protected slot.
Nothing is queued, so a slow control loop can never stall the session (the head-of-line blocking of an
undrained FIFO). Invalid payloads are counted by reason, logged (rate-limited) and dropped: they never
reach the controller. Accepted ones are counted by schema (``driver_state`` 1 and 2 are both accepted).
A message whose ``wall_time_s`` or ``publish_time_s`` is further than ``clock_window_s`` from this process's
clock is rejected as ``clock_window`` (:func:`bridge.schema.check_times`).

Which valid message becomes the newest is :mod:`bridge.follow`'s rule (one live stream at a time). When it
detects a conflict (two streams claim the source) the newest estimate is withdrawn at once and
:attr:`Snapshot.conflict` says why until a message is used again, so the controller goes fail-safe with that
reason and never uses a message of either stream meanwhile; each conflict is one warning, its end one line.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bridge import keys
from bridge.follow import SourceFollower, Verdict
from bridge.schema import (
    CLOCK_WINDOW_S,
    DriverStateMsg,
    MessageRejected,
    RejectCounter,
    check_times,
    decode_driver_state,
)

log = logging.getLogger("hmvfas.controller")


@dataclass(frozen=True)
class Snapshot:
    """What the control loop reads at one step (all times ``time.monotonic()`` of this process, s)."""

    latest: DriverStateMsg | None  # newest accepted message (R may be None = unknown)
    latest_recv_s: float | None
    last_valid_recv_s: float | None  # when the newest message with a known R arrived
    vision_alive: bool
    accepted: int
    conflict: str | None = None  # why no message is used (two streams claim the source), None when none


@dataclass
class _State:
    latest: DriverStateMsg | None = None
    latest_recv_s: float | None = None
    last_valid_recv_s: float | None = None
    alive_tokens: set[str] = field(default_factory=set)
    follow: SourceFollower = field(default_factory=SourceFollower)  # one source at a time (bridge.follow)
    rejects: RejectCounter = field(default_factory=RejectCounter)
    latencies_s: list[float] = field(default_factory=list)  # publish -> receive, wall clock (same host)
    conflict: str | None = None  # see Snapshot.conflict


class DriverStateReceiver:
    """Subscribes to one vehicle's driver state and liveliness; thread-safe snapshot for the control loop.

    ``keep_latencies`` stores publish->receive latencies (``time.time()`` on both sides, meaningful when both
    processes share a clock) for the benchmark and tests; ``on_accept`` is called (on the Zenoh thread) with
    each accepted message, e.g. to log it to Rerun.
    """

    def __init__(
        self,
        vehicle: str,
        *,
        keep_latencies: bool = False,
        on_accept: Callable[[DriverStateMsg, float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        clock_window_s: float = CLOCK_WINDOW_S,
    ) -> None:
        self.vehicle = keys.check_vehicle_id(vehicle)
        self._lock = threading.Lock()
        self._s = _State()
        self._keep_latencies = keep_latencies
        self._on_accept = on_accept
        self._clock = clock
        self._wall_clock = wall_clock
        self.clock_window_s = clock_window_s
        self._last_reject_log_s = -1e9
        self._last_follow_log_s = -1e9
        self._subs: list[Any] = []

    # ------------------------------------------------------------------ Zenoh wiring
    def attach(self, session: Any) -> None:
        """Declare the state subscriber and the liveliness subscriber (with history) on ``session``."""
        self._subs.append(session.declare_subscriber(keys.driver_state(self.vehicle), self._on_sample))
        self._subs.append(
            session.liveliness().declare_subscriber(keys.driver_alive(self.vehicle), self._on_liveliness, history=True)
        )

    def fetch_latest(self, session: Any, timeout_s: float = 0.5) -> bool:
        """Ask the vision queryable for its latest state (covers puts lost before the link was up)."""
        got = False
        for reply in session.get(keys.driver_state(self.vehicle), timeout=timeout_s):
            if reply.ok is not None:
                self.handle_payload(bytes(reply.ok.payload.to_bytes()), from_query=True)
                got = True
        return got

    def detach(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # already closed with its session
                pass
        self._subs.clear()

    def _on_sample(self, sample: Any) -> None:
        self.handle_payload(bytes(sample.payload.to_bytes()))

    def _on_liveliness(self, sample: Any) -> None:
        # lazy: loads zenoh (start-up time)
        import zenoh

        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._s.alive_tokens.add(key)
            elif key in self._s.alive_tokens:
                self._s.alive_tokens.discard(key)
                if not self._s.alive_tokens:
                    self._s.follow.token_lost()  # the followed source may now be taken over at once
            alive = bool(self._s.alive_tokens)
        log.info("vision token %s: %s", "PUT" if alive else "DELETE", key)

    # ------------------------------------------------------------------ validation (also used by tests)
    def handle_payload(self, payload: bytes, *, from_query: bool = False) -> DriverStateMsg | None:
        """Validate one payload; keep it if :mod:`bridge.follow` uses it; count it either way. Never raises.
        ``from_query``: the answer to this receiver's own query for the latest state."""
        now = self._clock()
        try:
            msg = decode_driver_state(payload, self.vehicle)
            check_times(msg, self._wall_clock(), self.clock_window_s)
        except MessageRejected as exc:
            with self._lock:
                self._s.rejects.add(exc.reason)
                n = self._s.rejects.rejected
            if now - self._last_reject_log_s > 1.0:  # rate-limited: at most one line a second
                self._last_reject_log_s = now
                log.warning("dropped invalid driver-state message (%d so far): %s", n, exc)
            return None
        except Exception as exc:  # defensive: validation must never kill the receiver thread
            with self._lock:
                self._s.rejects.add("not_json")
            log.warning("dropped undecodable driver-state message: %s", exc)
            return None
        digest = hashlib.blake2b(payload, digest_size=16).digest()
        with self._lock:
            s = self._s
            s.rejects.accept(msg.schema)
            was_conflict = s.conflict
            verdict = s.follow.accept(msg.source_id, msg.seq, digest, now, from_query=from_query)
            if verdict.conflict_started:
                # withdraw the newest estimate: it may be the forged one (used until this message showed it)
                s.latest = None
                s.latest_recv_s = None
                s.last_valid_recv_s = None
                s.conflict = (
                    f"source conflict: two streams claim to be the vision source ({verdict.reason}, "
                    f"source_id {msg.source_id})"
                )
            if verdict.accept:
                s.conflict = None
                s.latest = msg
                s.latest_recv_s = now
                if msg.reaction_time_s is not None:
                    s.last_valid_recv_s = now
                if self._keep_latencies:
                    s.latencies_s.append(time.time() - msg.publish_time_s)
            conflict_s = s.follow.conflict_s
        if not verdict.accept:
            self._log_drop(msg, verdict, now)
            return None
        if was_conflict is not None:
            log.warning(
                "source conflict over (%.2f s in conflicts so far): following source_id %s from seq %d (%s)",
                conflict_s,
                msg.source_id,
                msg.seq,
                verdict.reason,
            )
        if self._on_accept is not None:
            self._on_accept(msg, now)
        return msg

    def _log_drop(self, msg: DriverStateMsg, verdict: Verdict, now: float) -> None:
        """One warning per conflict (its messages quietly); other drops at most one line a second; duplicates
        quietly."""
        reason = verdict.reason
        if verdict.conflict_started:
            log.warning(
                "source conflict: two streams claim to be the vision source (source_id %s seq %d: %s): no "
                "estimate is used until one stops (fail-safe)",
                msg.source_id,
                msg.seq,
                reason,
            )
        elif reason in ("duplicate", "held") or verdict.conflict:
            # the same message twice is expected once per vision start (the queryable's answer to the
            # controller's request for the latest estimate, and the subscription): counted, not alarming
            log.debug("dropped driver-state seq %d from %s: %s", msg.seq, msg.source_id, reason)
        elif now - self._last_follow_log_s > 1.0:  # rate-limited: at most one line a second
            self._last_follow_log_s = now
            log.warning("dropped driver-state seq %d from %s: %s", msg.seq, msg.source_id, reason)

    # ------------------------------------------------------------------ reading
    def snapshot(self) -> Snapshot:
        with self._lock:
            s = self._s
            return Snapshot(
                s.latest, s.latest_recv_s, s.last_valid_recv_s, bool(s.alive_tokens), s.rejects.accepted, s.conflict
            )

    def stats(self) -> dict[str, Any]:
        with self._lock:
            s = self._s
            return {
                "accepted": s.rejects.accepted,
                "rejected": s.rejects.rejected,
                "rejected_by_reason": {k: v for k, v in s.rejects.counts.items() if v},
                "accepted_by_schema": {str(k): v for k, v in s.rejects.by_schema.items()},
                **s.follow.stats(),
            }

    def latencies_s(self) -> list[float]:
        with self._lock:
            return list(self._s.latencies_s)
