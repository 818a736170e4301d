"""The controller follows one vision source at a time: the pure rule (bridge.follow.assess) and the forged
sequence attacks of issue 12 replayed against the receiver (simulated clock, no network, no timing)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import pytest
import zenoh

from bridge import keys
from bridge.follow import FollowPolicy, FollowState, assess
from bridge.receiver import DriverStateReceiver
from bridge.schema import encode_driver_state
from dms.types import DriverState

PERIOD_S = 1 / 30  # the real vision publishes at 30 Hz here
REAL = "real0vision0aaaa"


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@dataclass
class _Token:
    """Stands for a zenoh liveliness sample (kind, key_expr)."""

    kind: zenoh.SampleKind
    key_expr: str = keys.driver_alive("ego")


def _msg(seq: int, source_id: str, r: float | None) -> bytes:
    state = DriverState(
        sequence=seq,
        source_timestamp_s=seq * PERIOD_S,
        wall_time_s=1.79728e9 + seq * PERIOD_S,
        face_present=r is not None,
        reaction_time_s=r,
        confidence=1.0 if r is not None else 0.0,
        unknown_reason=None if r is not None else "forged",
        features={"perclos": 0.1},
    )
    return encode_driver_state(state, "ego", publish_time_s=state.wall_time_s, seq=seq, source_id=source_id)


def _receiver() -> tuple[DriverStateReceiver, Clock]:
    clock = Clock()
    rx = DriverStateReceiver("ego", clock=clock)
    rx._on_liveliness(_Token(zenoh.SampleKind.PUT))
    return rx, clock


def _real(rx: DriverStateReceiver, clock: Clock, seqs: range, r: float = 1.2) -> int:
    """Deliver the real source's messages one period apart; returns how many were accepted."""
    n = 0
    for k in seqs:
        clock.t += PERIOD_S
        n += rx.handle_payload(_msg(k, REAL, r)) is not None
    return n


# ------------------------------------------------------------------------------------------ the pure rule
def test_assess_in_order_gap_duplicate_replay() -> None:
    s = FollowState()
    v, s = assess(s, "a", 0, 0.0, 0)
    assert (v.accept, v.reason) == (True, "first_source")
    v, s = assess(s, "a", 3, 0.1, 0)
    assert (v.accept, v.reason, v.lost) == (True, "in_order", 2)
    for seq, reason in ((3, "duplicate"), (2, "replay"), (0, "replay")):
        v, s2 = assess(s, "a", seq, 0.2, 0)
        assert (v.accept, v.reason) == (False, reason) and s2 == s


def test_assess_jump_bound_grows_with_elapsed_time() -> None:
    pol = FollowPolicy(max_rate_hz=1000.0, seq_slack=100)
    _, s = assess(FollowState(), "a", 10, 0.0, 0, pol)
    assert assess(s, "a", 10 + 100, 0.0, 0, pol)[0].accept  # the slack
    assert assess(s, "a", 10 + 101, 0.0, 0, pol)[0].reason == "seq_jump"
    assert assess(s, "a", 10 + 2100, 2.0, 0, pol)[0].accept  # 2 s at 1 kHz + slack
    assert assess(s, "a", 10 + 2101, 2.0, 0, pol)[0].reason == "seq_jump"


def test_assess_second_source_takeover_and_retired() -> None:
    pol = FollowPolicy(takeover_after_s=0.5)
    _, s = assess(FollowState(), "a", 0, 0.0, 0, pol)
    assert assess(s, "b", 0, 0.5, 0, pol)[0].reason == "second_source"  # a is not silent for > 0.5 s yet
    v, s_silent = assess(s, "b", 0, 0.51, 0, pol)
    assert (v.reason, s_silent.retired) == ("takeover", ("a",))
    v, s_token = assess(s, "b", 0, 0.01, 1, pol)  # a's token disappeared since its last message
    assert v.reason == "takeover" and s_token.current is not None and s_token.current.source_id == "b"
    assert assess(s_token, "a", 1, 5.0, 1, pol)[0].reason == "retired_source"  # never followed again


def test_assess_remembers_a_bounded_number_of_retired_ids() -> None:
    pol = FollowPolicy(retired_memory=3)
    _, s = assess(FollowState(), "s0", 0, 0.0, 0, pol)
    for i in range(1, 6):
        _, s = assess(s, f"s{i}", 0, float(i), i, pol)
    assert s.retired == ("s2", "s3", "s4")


# ------------------------------------------------------------------------------------------ the attacks
def test_forged_max_seq_with_unknown_r_does_not_lock_the_controller_out() -> None:
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 30)) == 30
    assert rx.handle_payload(_msg(2**63 - 1, REAL, None)) is None
    assert _real(rx, clock, range(30, 330)) == 300  # issue 12: 257 real estimates were dropped before
    snap = rx.snapshot()
    assert snap.latest is not None and snap.latest.seq == 329 and snap.latest.reaction_time_s == 1.2
    st = rx.stats()
    assert (st["seq_jumps"], st["lost"], st["last_seq"], st["sources_seen"]) == (1, 0, 329, 1)


def test_forged_seq_plus_1e9_does_not_take_over() -> None:
    rx, clock = _receiver()
    _real(rx, clock, range(0, 30))
    accepted_forged = 0
    for k in range(30, 363):  # 333 steps, as in the issue
        accepted_forged += rx.handle_payload(_msg(k + 10**9, REAL, 0.137)) is not None
        assert _real(rx, clock, range(k, k + 1)) == 1
    assert accepted_forged == 0
    snap = rx.snapshot()
    assert snap.latest is not None and snap.latest.reaction_time_s == 1.2 and snap.latest.seq == 362
    assert rx.stats()["seq_jumps"] == 333


def test_replayed_old_seqs_alternating_with_another_source_are_not_accepted() -> None:
    rx, clock = _receiver()
    _real(rx, clock, range(0, 60))
    old = [_msg(k, REAL, 0.137) for k in range(0, 60)]  # recorded earlier by an eavesdropper
    forged_accepted = 0
    for k in range(60, 120):
        forged_accepted += rx.handle_payload(old[k - 60]) is not None
        forged_accepted += rx.handle_payload(_msg(k, "other0source0bb", 0.137)) is not None
        assert _real(rx, clock, range(k, k + 1)) == 1
    assert forged_accepted == 0
    st = rx.stats()
    assert (st["out_of_order"], st["second_source"], st["sources_seen"], st["source_id"]) == (60, 60, 1, REAL)
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 1.2


def test_restarted_vision_is_taken_over_cleanly() -> None:
    rx, clock = _receiver()
    _real(rx, clock, range(0, 30))
    rx._on_liveliness(_Token(zenoh.SampleKind.DELETE))  # the vision process died
    assert not rx.snapshot().vision_alive
    rx._on_liveliness(_Token(zenoh.SampleKind.PUT))  # its replacement declares its token
    new = "restarted0vision"
    clock.t += 0.05  # well inside the 0.5 s silence rule: the token loss is what allows the takeover
    assert rx.handle_payload(_msg(2, new, 0.9)) is not None  # its first two puts were lost
    assert rx.handle_payload(_msg(25, REAL, 1.2)) is None  # the old process (e.g. a stale socket) is retired
    st = rx.stats()
    assert (st["publisher_restarts"], st["retired_source"], st["source_id"], st["last_seq"]) == (1, 1, new, 2)
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 0.9


def test_forged_first_source_blocks_the_real_one_only_until_it_falls_silent() -> None:
    rx, clock = _receiver()
    assert rx.handle_payload(_msg(2**63 - 1, "forged0source0cc", None)) is not None
    accepted = _real(rx, clock, range(0, 30))  # 30 periods = 1 s: refused while the forger is fresh
    policy = FollowPolicy()
    assert accepted == 30 - int(policy.takeover_after_s / PERIOD_S)
    st = rx.stats()
    assert st["second_source"] == int(policy.takeover_after_s / PERIOD_S) and st["source_id"] == REAL


def test_the_same_message_twice_is_counted_quietly_but_a_replay_warns(caplog: pytest.LogCaptureFixture) -> None:
    """Each vision start delivers its latest message twice (the queryable's answer and the subscription): the
    second copy is dropped and counted as a duplicate without a warning; an older seq (a replay) still warns."""
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 5)) == 5
    with caplog.at_level(logging.DEBUG, logger="hmvfas"):
        assert rx.handle_payload(_msg(4, REAL, 1.2)) is None  # seq 4 again
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
        clock.t += 2.0  # past the one-line-a-second limit of the warnings
        assert rx.handle_payload(_msg(1, REAL, 1.2)) is None  # an old seq
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "replay" in warnings[0]
    assert (rx.stats()["duplicates"], rx.stats()["out_of_order"]) == (1, 1)
