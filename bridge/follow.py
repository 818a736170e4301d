"""Which vision stream the controller follows: exactly one live stream, or none while two claim to be the source.

A pure decision (:func:`assess`: state in, verdict and new state out, no clock, no I/O) and a thin stateful
wrapper (:class:`SourceFollower`) that the receiver calls under its lock. A message names its publisher by
``source_id`` (a random id per vision process) and numbers its messages ``seq`` = 0, 1, 2, ... (consecutive: a
real publisher never skips, repeats or goes back; Zenoh delivers one publisher's puts in order).

**Streams.** Every message belongs to a *stream*: a run of messages of one ``source_id`` with increasing
``seq``. A message joins the live stream of its id with the largest last ``seq`` below its own (ties: the most
recently heard) when it is not further ahead than a real publisher can get in the time since (``max_rate_hz`` x
elapsed + ``seq_slack``); otherwise it opens a new stream. A stream is live until it has been silent for
``stream_timeout_s`` or the vision liveliness token disappeared after its last message. At most ``max_streams``
are kept (the least recently heard one that is not followed goes first).

**The rule.** A message is used only while it belongs to the *only* live stream:

* ``first_source`` / ``takeover`` / ``resync``: a new stream while no other is live (the first one ever; another
  ``source_id``, e.g. a restarted vision process; the same id after a silence, e.g. a stopped process that
  resumed), or the stream left alone when a conflict ends: followed from this message on.
* ``in_order``: the followed stream, ``seq`` = previous + 1.
* ``held``: the followed stream, ``seq`` skips numbers: not used (counted as lost); its successor is used.
* ``duplicate``: the same ``seq`` and the same bytes as a stream's last message (the queryable's answer and the
  subscription each deliver a vision start's latest message): dropped quietly.
* **Conflict**: two or more live streams (``replay``: an older ``seq`` of a live id; ``seq_jump``: too far ahead;
  ``second_source``: another id while one is live; ``conflicting_duplicate``: a ``seq`` already heard with other
  bytes, which joins another stream or opens one). While a conflict lasts no message is used (the
  message that shows it gets its own reason, the others ``source_conflict``) and the receiver withdraws the
  newest estimate, so the controller is in fail-safe with a reason; when only one stream is live again (the
  other fell silent for ``stream_timeout_s``) its next message is followed (``resync``).
* A reply to the controller's own query for the latest state (``from_query``) that is not newer than its stream
  is dropped as a duplicate: it never opens a stream (it can be older than a put that overtook it).

**What this guarantees, for any pattern of forged messages** (a credentialed peer that publishes under the
followed ``source_id`` with any ``seq``: a ratchet, bursts, one huge jump, replays):

1. Only a message with ``seq`` = previous + 1 on the only live stream is used. A forged message can be used
   only if it arrives before the real publisher's message of that ``seq``; the real one then arrives as a
   ``conflicting_duplicate``, or (if the forger went further ahead) as an older ``seq`` that opens a second
   stream. So every forged message that is used is detected at the real publisher's next message (one frame
   period, ~40 ms at 25 frames/s), and from then on none is used.
2. No lock-out: once the forger stops, its streams fall silent and end after ``stream_timeout_s`` (0.5 s), and
   the real publisher's next message is followed (``resync``): within ``stream_timeout_s`` + one frame period,
   whatever ``seq`` the forger reached. (The real publisher's consecutive messages stay in one stream: each joins
   the stream holding its predecessor, the live one with the largest last ``seq`` below it.)
3. Two real publishers (two vision processes for one vehicle) are a conflict too: neither is followed.

What a peer with the bus credentials can still do: keep the controller in fail-safe while it sends (and 0.5 s
after); have a forged estimate used for up to one frame period per attempt (each attempt followed by at least
0.5 s of fail-safe); be followed while no real vision process publishes (before the first, between a crash and
the restart, after the end of a file) until the real one publishes again (then: a conflict). The transport
authentication and access control (:mod:`bridge.auth`, README "Trust model") keep other peers off the bus.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

ACCEPT_REASONS = ("first_source", "in_order", "takeover", "resync")
REJECT_REASONS = (
    "duplicate",
    "held",
    "replay",
    "seq_jump",
    "second_source",
    "conflicting_duplicate",
    "source_conflict",
)


@dataclass(frozen=True)
class FollowPolicy:
    max_rate_hz: float = 1000.0  # fastest plausible message rate of a real publisher, messages/s
    seq_slack: int = 100  # seq advance always allowed on top of max_rate_hz x elapsed, messages
    stream_timeout_s: float = 0.5  # a stream silent this long has ended (and a conflicting duplicate expired), s
    max_streams: int = 8  # streams remembered at once


@dataclass(frozen=True)
class Stream:
    """A run of messages of one ``source_id`` with increasing ``seq``."""

    sid: int  # number of the stream (unique within one follower)
    source_id: str
    last_seq: int
    last_s: float  # receiver clock at its last message, s
    digest: bytes  # of its last message's bytes
    token_losses: int  # the receiver's count of liveliness-token disappearances at its last message

    def live(self, now_s: float, token_losses: int, policy: FollowPolicy) -> bool:
        return token_losses == self.token_losses and now_s - self.last_s <= policy.stream_timeout_s


@dataclass(frozen=True)
class FollowState:
    streams: tuple[Stream, ...] = ()
    followed: int | None = None  # sid of the followed stream
    followed_source: str | None = None  # source_id of the last followed stream (kept after it ended)
    conflict: bool = False  # a conflict was detected and no message was used since
    next_sid: int = 0


@dataclass(frozen=True)
class Verdict:
    accept: bool
    reason: str  # one of ACCEPT_REASONS or REJECT_REASONS
    lost: int = 0  # messages of the followed stream skipped by this one
    conflict: bool = False  # a conflict holds after this message
    conflict_started: bool = False  # this message showed it (no conflict before)


def live_streams(state: FollowState, now_s: float, token_losses: int, policy: FollowPolicy) -> tuple[Stream, ...]:
    return tuple(s for s in state.streams if s.live(now_s, token_losses, policy))


def in_conflict(state: FollowState, now_s: float, token_losses: int, policy: FollowPolicy = FollowPolicy()) -> bool:
    """Whether two streams are live at ``now_s``."""
    return len(live_streams(state, now_s, token_losses, policy)) >= 2


def _fits(s: Stream, seq: int, now_s: float, policy: FollowPolicy) -> bool:
    return s.last_seq < seq and seq - s.last_seq <= policy.max_rate_hz * max(now_s - s.last_s, 0.0) + policy.seq_slack


def _new_stream_reason(state: FollowState, live: tuple[Stream, ...], source_id: str, seq: int) -> str:
    same = [s.last_seq for s in live if s.source_id == source_id]
    if same:
        return "replay" if seq < max(same) else "seq_jump"
    if live:
        return "second_source"
    if state.followed_source is None:
        return "first_source"
    return "resync" if source_id == state.followed_source else "takeover"


def assess(
    state: FollowState,
    source_id: str,
    seq: int,
    digest: bytes,
    now_s: float,
    token_losses: int,
    policy: FollowPolicy = FollowPolicy(),
    *,
    from_query: bool = False,
) -> tuple[Verdict, FollowState]:
    """Decide about one validated message (the module's rule); ``digest`` identifies its bytes."""
    live = live_streams(state, now_s, token_losses, policy)
    same = [s for s in live if s.source_id == source_id]
    if any(s.last_seq == seq and s.digest == digest for s in same) or (
        from_query and any(s.last_seq >= seq for s in same)
    ):
        return Verdict(False, "duplicate", conflict=state.conflict), replace(state, streams=live)
    fitting = [s for s in same if _fits(s, seq, now_s, policy)]
    host = max(fitting, key=lambda s: (s.last_seq, s.last_s)) if fitting else None
    if any(s.last_seq == seq for s in same):
        reason = "conflicting_duplicate"  # this seq was heard with other bytes: a second stream
    elif host is None:
        reason = _new_stream_reason(state, live, source_id, seq)
    else:
        reason = ""
    if host is not None:
        target = Stream(host.sid, source_id, seq, now_s, digest, token_losses)
        streams = tuple(target if s.sid == host.sid else s for s in live)
    else:
        target = Stream(state.next_sid, source_id, seq, now_s, digest, token_losses)
        kept = list(live)
        while len(kept) >= policy.max_streams:
            others = [s for s in kept if s.sid != state.followed] or kept
            kept.remove(min(others, key=lambda s: s.last_s))
        streams = (*kept, target)
    new = replace(state, streams=streams, next_sid=state.next_sid + (host is None))
    if len(streams) >= 2:
        started = not state.conflict
        verdict = Verdict(False, reason or "source_conflict", conflict=True, conflict_started=started)
        return verdict, replace(new, conflict=True)
    followed = replace(new, followed=target.sid, followed_source=source_id, conflict=False)
    if host is None:  # a new stream, alone
        return Verdict(True, reason), followed
    if state.conflict or state.followed != target.sid:  # the stream left alone after a conflict
        return Verdict(True, "resync"), followed
    if seq == host.last_seq + 1:
        return Verdict(True, "in_order"), followed
    return Verdict(False, "held", lost=seq - host.last_seq - 1), followed


class SourceFollower:
    """:func:`assess` with its state and counters (not thread-safe: the receiver calls it under its lock)."""

    def __init__(self, policy: FollowPolicy = FollowPolicy()) -> None:
        self.policy = policy
        self.state = FollowState()
        self.counts: dict[str, int] = dict.fromkeys((*ACCEPT_REASONS, *REJECT_REASONS), 0)
        self.lost = 0
        self.token_losses = 0
        self.conflicts = 0  # conflict episodes detected
        self.conflict_s = 0.0  # total time from the detection of a conflict to the next message used, s
        self._conflict_since_s: float | None = None

    def token_lost(self) -> None:
        """The vision liveliness token disappeared (no token left): every stream heard so far has ended."""
        self.token_losses += 1

    def accept(self, source_id: str, seq: int, digest: bytes, now_s: float, *, from_query: bool = False) -> Verdict:
        verdict, self.state = assess(
            self.state, source_id, seq, digest, now_s, self.token_losses, self.policy, from_query=from_query
        )
        self.counts[verdict.reason] += 1
        self.lost += verdict.lost
        if verdict.conflict_started:
            self.conflicts += 1
            self._conflict_since_s = now_s
        if verdict.accept and self._conflict_since_s is not None:
            self.conflict_s += now_s - self._conflict_since_s
            self._conflict_since_s = None
        return verdict

    def in_conflict(self) -> bool:
        """A conflict was detected and no message has been used since."""
        return self.state.conflict

    def stats(self) -> dict[str, object]:
        c = self.counts
        cur = next((s for s in self.state.streams if s.sid == self.state.followed), None)
        return {
            "received_in_order": c["first_source"] + c["in_order"] + c["takeover"] + c["resync"],
            "lost": self.lost,
            "out_of_order": c["replay"],
            "duplicates": c["duplicate"],
            "held": c["held"],
            "publisher_restarts": c["takeover"],
            "resyncs": c["resync"],
            "seq_jumps": c["seq_jump"],
            "second_source": c["second_source"],
            "conflicting_duplicates": c["conflicting_duplicate"],
            "source_conflict": c["source_conflict"],
            "source_conflicts": self.conflicts,
            "source_conflict_s": round(self.conflict_s, 6),
            "source_conflict_now": self.state.conflict,
            "sources_seen": c["first_source"] + c["takeover"],
            "token_losses": self.token_losses,
            "last_seq": None if cur is None else cur.last_seq,
            "source_id": self.state.followed_source,
        }
