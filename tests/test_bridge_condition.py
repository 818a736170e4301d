"""The driver condition the controller steps with: schema 2's states mapped to control.types.DriverCondition,
never kept from a stale, missing or invalid estimate, and handed to the loop's step unchanged."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from bridge.condition import driver_condition, message_condition, step_condition, warning_level_of
from bridge.controller_node import StepDriver
from bridge.errors import BridgeError
from bridge.receiver import DriverStateReceiver
from bridge.schema import DriverStateMsg, encode_driver_state
from control.loop import SharedControlLoop
from control.types import ControlState, DriverCondition, ModeChange
from control.watchdog import Watchdog
from dms.types import DriverState
from tests.synthetic_vision import UNRESPONSIVE_FLAGS, unresponsive_status

STALE_S = 0.5
ASLEEP = DriverCondition(
    distracted=False,
    fatigue_level="sleep",
    unresponsive=True,
    unobserved=False,
    eyes_on_road=None,
    awareness=0.0,
    warning_level="critical",
    warning_reason="unresponsive",
)


def _msg(seq: int, r: float | None = 1.2, schema: int = 2, states: bool = True) -> DriverStateMsg:
    rx = DriverStateReceiver("ego", clock_window_s=math.inf)
    state = DriverState(
        sequence=seq,
        source_timestamp_s=seq / 30,
        wall_time_s=1.7e9,
        face_present=True,
        reaction_time_s=r,
        confidence=1.0 if r is not None else 0.0,
        unknown_reason=None if r is not None else "no_face",
        flags=UNRESPONSIVE_FLAGS,
        status=unresponsive_status(seq / 30) if states else None,
    )
    msg = rx.handle_payload(encode_driver_state(state, "ego", 1.7e9, seq=seq, schema=schema))
    assert msg is not None
    return msg


def test_mapping_is_field_by_field_and_inverts_eyes_off_road() -> None:
    status = unresponsive_status(0.0)
    assert driver_condition(status) == ASLEEP
    looking_away = replace(status, eyes_off_road=True, unresponsive=False, warning_level="alert")
    c = driver_condition(looking_away)
    assert c.eyes_on_road is False and c.unresponsive is False and c.warning_level == "alert"
    assert driver_condition(replace(status, eyes_off_road=False)).eyes_on_road is True
    with pytest.raises(BridgeError):
        warning_level_of("panic")


def test_schema1_and_null_states_give_no_condition() -> None:
    assert message_condition(_msg(0, schema=1)) is None
    assert message_condition(_msg(0, states=False)) is None
    assert message_condition(_msg(0)) == ASLEEP


@pytest.mark.parametrize(
    ("recv_s", "now_s", "alive", "expected"),
    [
        (10.0, 10.0, True, ASLEEP),
        (10.0, 10.0 + STALE_S, True, ASLEEP),  # at the limit: still current (the watchdog's > rule)
        (10.0, 10.0 + STALE_S + 0.01, True, None),  # stale: never kept
        (10.0, 10.2, False, None),  # the vision token is gone
        (None, 10.0, True, None),
    ],
)
def test_condition_only_from_the_current_estimate(
    recv_s: float | None, now_s: float, alive: bool, expected: DriverCondition | None
) -> None:
    assert step_condition(_msg(3), recv_s, now_s, alive, STALE_S) == expected
    assert step_condition(None, recv_s, now_s, alive, STALE_S) is None


def test_fresh_estimate_with_unknown_r_keeps_its_condition() -> None:
    """No R (e.g. no face) is the watchdog's fail-safe, but the states of that fresh estimate still count."""
    assert step_condition(_msg(4, r=None), 5.0, 5.1, True, STALE_S) == ASLEEP


class SpyLoop:
    """A real SharedControlLoop that records what each step was given."""

    def __init__(self) -> None:
        self.inner = SharedControlLoop("eq62")
        self.calls: list[tuple[float | None, str | None, DriverCondition | None]] = []

    def step(
        self, reaction_time_s: float | None, reason: str | None, condition: DriverCondition | None = None
    ) -> ControlState:
        self.calls.append((reaction_time_s, reason, condition))
        return self.inner.step(reaction_time_s, reason, condition=condition)

    @property
    def last_transition(self) -> ModeChange | None:
        return self.inner.last_transition


def test_step_driver_hands_the_condition_to_the_loop_and_traces_its_warning_level() -> None:
    spy = SpyLoop()
    driver = StepDriver(spy, Watchdog(STALE_S), vehicle="ego")
    a = driver.step(0, 0.0, 0.0, 1.2, 0.0, True, ASLEEP)
    b = driver.step(1, 0.01, 0.01, 1.2, 0.0, True, None)
    assert spy.calls == [(1.2, None, ASLEEP), (1.2, None, None)]
    assert (a.warning_level, b.warning_level) == ("critical", None)
    s = driver.result.summary(0.01)
    assert s["warning_level_steps"] == {"critical": 1}
    # an unresponsive driver starts the minimum-risk manoeuvre (control/response.py); with no condition after it
    # nothing says the driver is responsive again, so the second step stays in it: two mrm steps, hazard on both
    assert (a.mode, b.mode, a.hazard, b.hazard) == ("mrm", "mrm", True, True)
    assert s["mode_steps"] == {"mrm": 2} and s["hazard_steps"] == 2
