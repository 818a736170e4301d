"""One name per quantity from the plant to the wire to Rerun: the engine's StepOut, control.types.ControlState,
the control_state message and the controller's Rerun entities use the same field names (units in the name)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from bridge.controller_node import to_message
from bridge.schema import ControlStateMsg, decode_control_state, encode_control_state
from control.engine import StepOut
from control.types import ControlState

# names the vocabulary replaced; none of them may come back in a boundary type
OLD_NAMES = {"h_mps2", "u_mps2", "v_mps", "v_lead_mps", "t_s", "adaptive_gains", "mode_reason"}


def _state() -> ControlState:
    """A ControlState whose every number is different, so a field read under another name shows."""
    return ControlState(
        sim_time_s=12.5,
        reaction_time_s=1.1,
        eta=0.7,
        a_driver_mps2=-0.25,
        a_machine_mps2=0.5,
        a_applied_mps2=0.3,
        a_mps2=0.2,
        speed_mps=17.0,
        lead_speed_mps=18.0,
        gap_m=31.0,
        desired_gap_m=29.0,
        e1_m=2.0,
        e2_mps=-0.4,
        gains=(1.5, 0.25, 0.125),
        mode="normal",
        reason=None,
        collision=False,
    )


def test_state_message_and_engine_share_the_names() -> None:
    state_names = {f.name for f in dataclasses.fields(ControlState)}
    msg_names = {f.name for f in dataclasses.fields(ControlStateMsg)}
    assert state_names - {"collision"} <= msg_names  # every quantity of a step goes on the wire as it is named
    assert not (state_names | msg_names | set(StepOut._fields)) & OLD_NAMES
    shared = state_names & set(StepOut._fields)
    assert {"sim_time_s", "a_machine_mps2", "a_applied_mps2", "speed_mps", "lead_speed_mps", "gap_m"} <= shared


def test_to_message_copies_each_field_under_its_own_name() -> None:
    state = _state()
    msg = to_message(
        state,
        vehicle="ego",
        seq=3,
        wall_time_s=1e9,
        reaction_time_s=1.1,
        mode="normal",
        reason=None,
        estimate_age_s=0.05,
    )
    for f in dataclasses.fields(ControlState):
        if f.name in ("collision", "gains"):
            continue
        assert getattr(msg, f.name) == getattr(state, f.name), f.name
    assert msg.gains == {"xi0": 1.5, "xi1": 0.25, "xi2": 0.125}
    assert decode_control_state(encode_control_state(msg)) == msg  # and the wire keeps them


def test_non_finite_values_become_zero_and_gains_are_dropped() -> None:
    state = dataclasses.replace(_state(), gap_m=math.nan, gains=(math.inf, 2.0))
    msg = to_message(
        state,
        vehicle="ego",
        seq=0,
        wall_time_s=0.0,
        reaction_time_s=None,
        mode="failsafe",
        reason="estimate stale 0.60 s",
        estimate_age_s=math.inf,
    )
    assert msg.gap_m == 0.0 and msg.gains == {"xi1": 2.0} and msg.estimate_age_s is None


def test_reading_an_old_name_is_a_type_error(tmp_path: Path) -> None:
    """Under mypy --strict a field read under a name that is not the vocabulary's is an error, never a 0.0."""
    from mypy import api

    probe = tmp_path / "probe.py"
    probe.write_text(
        "from control.types import ControlState\n\n\ndef speed(state: ControlState) -> float:\n    return state.v_mps\n"
    )
    out, _err, status = api.run(["--strict", "--no-incremental", "--follow-imports=silent", str(probe)])
    assert status == 1 and '"ControlState" has no attribute "v_mps"' in out, out
