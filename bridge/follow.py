"""Which vision source the controller follows: one publisher at a time, sequence numbers checked per source.

A pure decision (:func:`assess`: state in, verdict and new state out, no clock, no I/O) and a thin stateful
wrapper (:class:`SourceFollower`) that the receiver calls under its lock. A message names its publisher by
``source_id`` (a random id per vision process) and numbers its messages ``seq`` = 0, 1, 2, ...

Rules, each with its reason code (``accept`` is True only for the first three):

* ``first_source``: no source followed yet (and the id was never retired): follow it.
* ``in_order``: the followed source, ``seq`` greater than the last accepted one and not further ahead than a
  real publisher can get in the time since (``max_rate_hz`` x elapsed + ``seq_slack``); skipped numbers are
  counted as lost.
* ``takeover``: another source, while the followed one is gone: its liveliness token disappeared since its
  last accepted message (a killed or hung vision process), or it has been silent for ``takeover_after_s``.
  The old id is retired (never followed again, ``retired_memory`` ids kept).
* ``duplicate`` (same seq), ``replay`` (older seq), ``seq_jump`` (too far ahead: a forged seq such as
  2^63 - 1 or seq + 10^9; the state is left unchanged, so it can neither lock the real source out nor take
  over), ``second_source`` (another source while the followed one is alive), ``retired_source`` (an id
  followed before). Rejected messages never change what is followed.

What this does not stop: a peer that knows the followed ``source_id`` and its current ``seq`` can inject the
next message (then the real one is dropped as a duplicate). Keeping such peers off the bus is the job of the
transport authentication and access control (:mod:`bridge.auth`, README "Trust model").
"""

from __future__ import annotations

from dataclasses import dataclass, replace

ACCEPT_REASONS = ("first_source", "in_order", "takeover")
REJECT_REASONS = ("duplicate", "replay", "seq_jump", "second_source", "retired_source")


@dataclass(frozen=True)
class FollowPolicy:
    max_rate_hz: float = 1000.0  # fastest plausible message rate of a real publisher, messages/s
    seq_slack: int = 100  # seq advance always allowed on top of max_rate_hz x elapsed, messages
    takeover_after_s: float = 0.5  # silence of the followed source after which another may take over, s
    retired_memory: int = 16  # retired source ids remembered


@dataclass(frozen=True)
class Followed:
    source_id: str
    last_seq: int
    last_accept_s: float  # receiver clock at the last accepted message, s
    token_losses: int  # the receiver's count of liveliness-token disappearances at that time


@dataclass(frozen=True)
class FollowState:
    current: Followed | None = None
    retired: tuple[str, ...] = ()  # oldest first


@dataclass(frozen=True)
class Verdict:
    accept: bool
    reason: str  # one of ACCEPT_REASONS or REJECT_REASONS
    lost: int = 0  # messages of the followed source skipped by this one (in_order only)


def assess(
    state: FollowState,
    source_id: str,
    seq: int,
    now_s: float,
    token_losses: int,
    policy: FollowPolicy = FollowPolicy(),
) -> tuple[Verdict, FollowState]:
    """Decide about one validated message; the returned state equals ``state`` for a rejected message."""
    cur = state.current
    if source_id in state.retired:
        return Verdict(False, "retired_source"), state
    new = Followed(source_id, seq, now_s, token_losses)
    if cur is None:
        return Verdict(True, "first_source"), replace(state, current=new)
    if source_id != cur.source_id:
        gone = token_losses > cur.token_losses or now_s - cur.last_accept_s > policy.takeover_after_s
        if not gone:
            return Verdict(False, "second_source"), state
        retired = (*state.retired, cur.source_id)[-policy.retired_memory :]
        return Verdict(True, "takeover"), FollowState(new, retired)
    if seq == cur.last_seq:
        return Verdict(False, "duplicate"), state
    if seq < cur.last_seq:
        return Verdict(False, "replay"), state
    allowed = policy.max_rate_hz * max(now_s - cur.last_accept_s, 0.0) + policy.seq_slack
    if seq - cur.last_seq > allowed:
        return Verdict(False, "seq_jump"), state
    return Verdict(True, "in_order", lost=seq - cur.last_seq - 1), replace(state, current=new)


class SourceFollower:
    """:func:`assess` with its state and counters (not thread-safe: the receiver calls it under its lock)."""

    def __init__(self, policy: FollowPolicy = FollowPolicy()) -> None:
        self.policy = policy
        self.state = FollowState()
        self.counts: dict[str, int] = dict.fromkeys((*ACCEPT_REASONS, *REJECT_REASONS), 0)
        self.lost = 0
        self.token_losses = 0

    def token_lost(self) -> None:
        """The vision liveliness token disappeared (no token left)."""
        self.token_losses += 1

    def accept(self, source_id: str, seq: int, now_s: float) -> Verdict:
        verdict, self.state = assess(self.state, source_id, seq, now_s, self.token_losses, self.policy)
        self.counts[verdict.reason] += 1
        self.lost += verdict.lost
        return verdict

    def stats(self) -> dict[str, object]:
        c = self.counts
        cur = self.state.current
        return {
            "received_in_order": c["first_source"] + c["in_order"] + c["takeover"],
            "lost": self.lost,
            "out_of_order": c["replay"],
            "duplicates": c["duplicate"],
            "publisher_restarts": c["takeover"],
            "seq_jumps": c["seq_jump"],
            "second_source": c["second_source"],
            "retired_source": c["retired_source"],
            "sources_seen": c["first_source"] + c["takeover"],
            "token_losses": self.token_losses,
            "last_seq": None if cur is None else cur.last_seq,
            "source_id": None if cur is None else cur.source_id,
        }
