"""The controller follows one live vision stream: the pure rule (bridge.follow.assess) and forged-sequence attacks
(issues 12 and 22) replayed against the receiver on a simulated clock (no network, no timing).

The independent expectation in the attack tests is the guarantee of bridge/follow.py's docstring, checked message
by message: a forged message is never used once the conflict it causes is detected (the real publisher's next
message after it), and the real publisher is followed again within stream_timeout_s + one period of the forger's
last message, whatever the forger did."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import keys
from bridge.follow import FollowPolicy, FollowState, assess
from bridge.receiver import DriverStateReceiver
from bridge.schema import encode_driver_state
from dms.types import DriverState

PERIOD_S = 1 / 25  # the real vision publishes at 25 Hz here
REAL = "real0vision0aaaa"
POLICY = FollowPolicy()
TIMEOUT_S = POLICY.stream_timeout_s
D0, D1 = b"0" * 16, b"1" * 16  # two different message digests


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
        source_timestamp_s=(seq % 10**6) * PERIOD_S,  # a forged seq of 2^63 - 1 still has a valid time
        wall_time_s=1.79728e9 + (seq % 10**6) * PERIOD_S,
        face_present=r is not None,
        reaction_time_s=r,
        confidence=1.0 if r is not None else 0.0,
        unknown_reason=None if r is not None else "forged",
        features={"perclos": 0.1},
    )
    return encode_driver_state(state, "ego", publish_time_s=state.wall_time_s, seq=seq, source_id=source_id)


def _receiver() -> tuple[DriverStateReceiver, Clock]:
    clock = Clock()
    rx = DriverStateReceiver("ego", clock=clock, clock_window_s=math.inf)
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
def test_in_order_duplicate_and_held_gap() -> None:
    s = FollowState()
    v, s = assess(s, "a", 0, D0, 0.0, 0)
    assert (v.accept, v.reason) == (True, "first_source")
    v, s = assess(s, "a", 1, D0, 0.04, 0)
    assert (v.accept, v.reason) == (True, "in_order")
    v, s2 = assess(s, "a", 1, D0, 0.05, 0)  # the same bytes again (queryable answer + subscription)
    assert (v.accept, v.reason, v.conflict) == (False, "duplicate", False)
    v, s = assess(s, "a", 4, D1, 0.08, 0)  # two messages lost: not used, counted
    assert (v.accept, v.reason, v.lost) == (False, "held", 2)
    v, s = assess(s, "a", 5, D0, 0.12, 0)  # its successor is used
    assert (v.accept, v.reason) == (True, "in_order")


@pytest.mark.parametrize(
    ("seq", "digest", "reason"),
    [(1, D0, "replay"), (3, D1, "conflicting_duplicate"), (3 + 141, D0, "seq_jump")],
)
def test_a_second_stream_of_the_followed_id_is_a_conflict(seq: int, digest: bytes, reason: str) -> None:
    s = FollowState()
    for k in range(4):
        _, s = assess(s, "a", k, D0, 0.04 * k, 0)
    # 0.02 s after seq 3: a real publisher gets at most 1000/s x 0.02 s + 100 = 120 ahead
    v, s = assess(s, "a", seq, digest, 0.14, 0)
    assert (v.accept, v.reason, v.conflict, v.conflict_started) == (False, reason, True, True)
    v, s = assess(s, "a", 4, D0, 0.16, 0)  # the real stream's next message: not used during the conflict
    assert (v.accept, v.reason, v.conflict_started) == (False, "source_conflict", False)
    # the other stream falls silent: at most 0.5 s after its message the real stream is followed again
    k, t = 5, 0.16
    while not (v := assess(s, "a", k, D0, t + 0.04, 0)[0]).accept:
        _, s = assess(s, "a", k, D0, t + 0.04, 0)
        k, t = k + 1, t + 0.04
    assert (v.reason, v.conflict) == ("resync", False) and 0.12 + TIMEOUT_S < t + 0.04 <= 0.14 + TIMEOUT_S + 0.04


def test_jump_allowance_grows_with_elapsed_time() -> None:
    pol = FollowPolicy(max_rate_hz=1000.0, seq_slack=100, stream_timeout_s=10.0)
    _, s = assess(FollowState(), "a", 10, D0, 0.0, 0, pol)
    assert assess(s, "a", 10 + 100, D1, 0.0, 0, pol)[0].reason == "held"  # within the slack: same stream
    assert assess(s, "a", 10 + 101, D1, 0.0, 0, pol)[0].reason == "seq_jump"
    assert assess(s, "a", 10 + 2100, D1, 2.0, 0, pol)[0].reason == "held"  # 2 s at 1 kHz + slack
    assert assess(s, "a", 10 + 2101, D1, 2.0, 0, pol)[0].reason == "seq_jump"


def test_takeover_by_token_loss_or_silence_and_second_source_conflict() -> None:
    _, s = assess(FollowState(), "a", 0, D0, 0.0, 0)
    v, s_two = assess(s, "b", 0, D0, TIMEOUT_S, 0)  # a is still live: two sources, neither followed
    assert (v.reason, v.conflict) == ("second_source", True)
    v, _ = assess(s, "b", 0, D0, TIMEOUT_S + 0.01, 0)  # a silent for more than 0.5 s
    assert (v.accept, v.reason) == (True, "takeover")
    v, s_token = assess(s, "b", 2, D0, 0.01, 1)  # a's token disappeared since its last message
    assert (v.accept, v.reason, s_token.followed_source) == (True, "takeover", "b")
    v, _ = assess(s_two, "a", 1, D0, TIMEOUT_S + 0.02, 0)  # both live again: still a conflict
    assert (v.accept, v.conflict) == (False, True)
    v, _ = assess(s_token, "a", 1, D0, 0.02, 1)  # the old id again while b is live: a conflict, not followed
    assert (v.accept, v.reason) == (False, "second_source")
    v, _ = assess(s, "a", 3, D0, 0.9, 0)  # the same id after a silence (a process that resumed)
    assert (v.accept, v.reason) == (True, "resync")


def test_a_query_answer_never_opens_a_stream() -> None:
    s = FollowState()
    for k in range(3):
        _, s = assess(s, "a", k, bytes([k]) * 16, 0.04 * k, 0)
    v, s2 = assess(s, "a", 1, D1, 0.1, 0, from_query=True)  # an answer overtaken by later puts
    assert (v.reason, v.conflict, len(s2.streams)) == ("duplicate", False, 1)
    v, _ = assess(s, "a", 3, D1, 0.12, 0, from_query=True)  # a newer one is used as any message
    assert (v.accept, v.reason) == (True, "in_order")


def test_the_number_of_streams_is_bounded() -> None:
    pol = FollowPolicy(max_streams=3)
    _, s = assess(FollowState(), "a", 1000, D0, 0.0, 0, pol)
    for k in range(10):
        _, s = assess(s, "a", 999 - k, D0, 0.001 * k, 0, pol)  # every one an older seq: a new stream
    assert len(s.streams) == 3 and s.followed in {x.sid for x in s.streams}


# ------------------------------------------------------------------------------------------ the attacks
def test_ratchet_forger_is_never_used_and_the_real_source_is_back_after_it_stops() -> None:
    """Issue 22: seq = max(own, real) + 100 every 20 ms for 6 s (each step inside the jump allowance)."""
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 25)) == 25
    real_seq, forged_seq = 25, 0
    forged_used = real_used_during = 0
    detected_at: float | None = None
    t_attack = clock.t
    while clock.t < t_attack + 6.0:
        clock.t += 0.02
        forged_seq = max(forged_seq, real_seq - 1) + 100
        forged_used += rx.handle_payload(_msg(forged_seq, REAL, 0.137)) is not None
        if round((clock.t - t_attack) / 0.02) % 2 == 0:  # the real vision every 40 ms
            real_used_during += rx.handle_payload(_msg(real_seq, REAL, 1.2)) is not None
            real_seq += 1
        if detected_at is None and rx.snapshot().conflict is not None:
            detected_at = clock.t
    assert forged_used == 0 and real_used_during == 0
    assert detected_at is not None and detected_at - t_attack <= PERIOD_S + 1e-9  # at the real's next message
    snap = rx.snapshot()
    assert snap.latest is None and snap.last_valid_recv_s is None and snap.conflict is not None
    t_stop = clock.t
    used: list[float] = []
    for _ in range(int(10.0 / PERIOD_S)):
        clock.t += PERIOD_S
        if rx.handle_payload(_msg(real_seq, REAL, 1.2)) is not None:
            used.append(clock.t)
        real_seq += 1
    assert used[0] - t_stop <= TIMEOUT_S + PERIOD_S + 1e-9
    assert len(used) == int(10.0 / PERIOD_S) - round(TIMEOUT_S / PERIOD_S)  # every one after the first
    st_ = rx.stats()
    assert st_["source_conflicts"] == 1 and st_["resyncs"] == 1 and st_["source_id"] == REAL
    assert st_["source_conflict_s"] == pytest.approx(used[0] - detected_at)
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 1.2 and rx.snapshot().conflict is None


def test_forged_max_seq_keeps_the_controller_out_only_briefly() -> None:
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 30)) == 30
    assert rx.handle_payload(_msg(2**63 - 1, REAL, None)) is None  # one huge jump: a second stream
    assert rx.snapshot().conflict is not None
    n_blocked = round(TIMEOUT_S / PERIOD_S)
    assert _real(rx, clock, range(30, 330)) == 300 - n_blocked
    snap = rx.snapshot()
    assert snap.latest is not None and snap.latest.seq == 329 and snap.latest.reaction_time_s == 1.2
    st_ = rx.stats()
    assert (st_["seq_jumps"], st_["lost"], st_["last_seq"], st_["sources_seen"]) == (1, 0, 329, 1)


def test_next_seq_injection_is_used_until_the_real_message_and_then_never() -> None:
    """The one forgery that can be used: seq = last + 1 arriving before the real one. The real message of that
    seq then shows the conflict (other bytes), and nothing of either stream is used until the forger stops."""
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 10)) == 10
    clock.t += 0.01
    assert rx.handle_payload(_msg(10, REAL, 0.137)) is not None  # used: indistinguishable so far
    clock.t += 0.03
    assert rx.handle_payload(_msg(10, REAL, 1.2)) is None  # the real one: conflicting duplicate
    assert rx.snapshot().latest is None and rx.snapshot().conflict is not None
    for k in range(11, 40):  # the forger keeps injecting the next seq ahead of the real one
        clock.t += 0.01
        assert rx.handle_payload(_msg(k, REAL, 0.137)) is None
        clock.t += 0.03
        assert rx.handle_payload(_msg(k, REAL, 1.2)) is None
    t_stop = clock.t
    first = next(clock.t for k in range(40, 80) if _real(rx, clock, range(k, k + 1)))
    assert first - t_stop <= TIMEOUT_S + PERIOD_S + 1e-9
    assert rx.stats()["conflicting_duplicates"] >= 30


def test_replays_and_a_second_source_are_a_conflict_until_they_stop() -> None:
    rx, clock = _receiver()
    _real(rx, clock, range(0, 60))
    old = [_msg(k, REAL, 0.137) for k in range(0, 60)]  # recorded earlier by an eavesdropper
    forged_accepted = real_accepted = 0
    for k in range(60, 120):
        forged_accepted += rx.handle_payload(old[k - 60]) is not None
        forged_accepted += rx.handle_payload(_msg(k, "other0source0bb", 0.137)) is not None
        real_accepted += _real(rx, clock, range(k, k + 1))
    assert forged_accepted == 0 and real_accepted == 0
    # the forger's last messages came with real seq 118's clock: real seq k arrives (k - 118) periods later, and
    # is used once that is more than 0.5 s (12.5 periods): from seq 131 on
    assert _real(rx, clock, range(120, 200)) == 200 - 131
    st_ = rx.stats()
    assert st_["source_conflicts"] == 1 and st_["source_id"] == REAL
    assert st_["out_of_order"] >= 1 and st_["second_source"] >= 1
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 1.2


def test_restarted_vision_is_taken_over_at_its_first_message() -> None:
    rx, clock = _receiver()
    _real(rx, clock, range(0, 30))
    rx._on_liveliness(_Token(zenoh.SampleKind.DELETE))  # the vision process died
    assert not rx.snapshot().vision_alive
    rx._on_liveliness(_Token(zenoh.SampleKind.PUT))  # its replacement declares its token
    new = "restarted0vision"
    clock.t += 0.05  # well inside the 0.5 s silence: the token loss is what allows the takeover
    assert rx.handle_payload(_msg(2, new, 0.9)) is not None  # its first two puts were lost
    st_ = rx.stats()
    assert (st_["publisher_restarts"], st_["source_id"], st_["last_seq"]) == (1, new, 2)
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 0.9


def test_duplicate_is_quiet_a_conflict_warns_once_and_its_end_once(caplog: pytest.LogCaptureFixture) -> None:
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 5)) == 5
    with caplog.at_level(logging.DEBUG, logger="hmvfas"):
        assert rx.handle_payload(_msg(4, REAL, 1.2)) is None  # seq 4 again, same bytes
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
        for k in range(3):  # three old seqs in a row: one conflict
            assert rx.handle_payload(_msg(k, REAL, 1.2)) is None
        assert _real(rx, clock, range(5, 40)) > 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 2, warnings
    assert "source conflict" in warnings[0] and "replay" in warnings[0] and "conflict over" in warnings[1]
    assert (rx.stats()["duplicates"], rx.stats()["out_of_order"]) == (1, 1)


# -------------------------------------------------------------------- the guarantee, for any forging pattern
_forgery = st.tuples(
    st.floats(0.0, PERIOD_S),  # when, within the real period
    st.one_of(st.integers(-60, 300), st.sampled_from([2**63 - 1, 10**9])),  # seq relative to the real's last
    st.booleans(),  # relative (True) or absolute seq
)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(_forgery, max_size=3), min_size=1, max_size=60), st.integers(0, 5))
def test_no_forged_estimate_after_detection_and_no_lock_out(
    pattern: list[list[tuple[float, int, bool]]], gap: int
) -> None:
    """Per real period, up to three forged messages at any time and any seq; then the forger stops. Checked: (1)
    a forged message used is followed by a rejected real message (the detection) and none is used while a
    conflict is flagged; (2) from stream_timeout_s + one period after the forger's last message on, every real
    message is used."""
    rx, clock = _receiver()
    assert _real(rx, clock, range(0, 20 + gap)) == 20 + gap
    real_seq = 20 + gap
    t0 = clock.t
    forged_last_s = t0
    pending_forged_use = False
    for period, forgeries in enumerate(pattern):
        base = t0 + period * PERIOD_S
        for when, seq, relative in sorted(forgeries):
            clock.t = base + when * 0.999
            s = max(0, real_seq - 1 + seq) if relative else abs(seq)
            flagged = rx.snapshot().conflict is not None
            used = rx.handle_payload(_msg(s, REAL, 0.137)) is not None
            assert not (flagged and used), "a forged estimate was used during a conflict"
            pending_forged_use |= used
            forged_last_s = clock.t
        clock.t = base + PERIOD_S
        real_used = rx.handle_payload(_msg(real_seq, REAL, 1.2)) is not None
        real_seq += 1
        if pending_forged_use:
            assert not real_used and rx.snapshot().conflict is not None, "a used forgery was not detected"
            pending_forged_use = False
    for _ in range(40):
        clock.t += PERIOD_S
        real_used = rx.handle_payload(_msg(real_seq, REAL, 1.2)) is not None
        real_seq += 1
        if clock.t > forged_last_s + TIMEOUT_S + PERIOD_S:
            assert real_used, "locked out after the forger stopped"
    latest = rx.snapshot().latest
    assert latest is not None and latest.reaction_time_s == 1.2
