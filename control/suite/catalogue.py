"""The named driver-state scenarios of ``hmvfas scenarios`` (issue 14, item 6): what the driver does, the R the
estimator reports, the lead's profile, and what must happen by when.

Times of the expectations are hand-computed from the dms defaults (:class:`control.suite.driver.DmsTimings`,
i.e. ``dms/state/states_config.py``) and the response's (``[response]``); the comment at each scenario shows
the arithmetic. A deadline allows :data:`TOL_S` after the computed time (the step grid and float rounding);
a ``Never`` before it guards against a response that comes too early. Every scenario also checks that there is
no collision and the gap never falls below the standstill gap s0, and the unresponsive ones behind a constant lead
that the MRM's deceleration keeps its limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from control.suite.driver import Look

TOL_S = 0.05  # allowance after a hand-computed time, s (5 control steps)
Kind = Literal["warning", "mode", "state"]
LeadKind = Literal["constant", "eq62", "brake"]
REACTION_UNKNOWN = None  # R not reported (e.g. no face)
STALE = "stale"  # the estimate is stale: the bridge's watchdog passes a reason and no condition


@dataclass(frozen=True)
class Expect:
    """``value`` of ``kind`` holds at some step in [after_s, by_s]. warning: the level is at least ``value``
    (pre_alert < alert < critical); mode: the controller's mode is ``value``; state: the driver state
    ``value`` holds (distracted, microsleep, sleep, unobserved, unresponsive)."""

    kind: Kind
    value: str
    by_s: float
    after_s: float = 0.0


@dataclass(frozen=True)
class Never:
    """``value`` of ``kind`` (as in :class:`Expect`) holds at no step in [from_s, until_s]."""

    kind: Kind
    value: str
    from_s: float = 0.0
    until_s: float = float("inf")


@dataclass(frozen=True)
class EtaAtLeast:
    """The machine authority at step time ``t_s`` is at least ``eta`` (the response raised it)."""

    t_s: float
    eta: float


@dataclass(frozen=True)
class DriveScenario:
    """``looks``: (start_s, look) in time order from 0; ``reaction``: (start_s, R in s, None = unknown, or
    :data:`STALE`); ``schema1``: no driver states are sent (R alone, as a schema-1 source)."""

    name: str
    description: str
    duration_s: float
    looks: tuple[tuple[float, Look], ...]
    reaction: tuple[tuple[float, float | str | None], ...]
    lead: LeadKind = "constant"
    lead_speed_mps: float = 20.0
    lead_brake_at_s: float = 0.0  # lead "brake": constant speed, then this deceleration to a stop
    lead_brake_mps2: float = 0.0
    schema1: bool = False
    expects: tuple[Expect, ...] = ()
    nevers: tuple[Never, ...] = ()
    etas: tuple[EtaAtLeast, ...] = ()
    end_mode: str | None = None
    end_stopped: bool = False
    check_decel_limit: bool = False


T = TOL_S
ALERT_R = 0.8  # a typical estimate for an alert driver (chosen; eta_c(0.8) = 0.23)

# unresponsive: eyes closed from 10 s, head still. microsleep 10.5 (long closure 0.5 s), sleep 13.0 (3 s),
# unresponsive 16.0 (6 s): critical and the MRM. Stop: 2 s jerk ramp to -2 m/s^2 (2 m/s lost), 18 m/s at
# 2 m/s^2 (9 s), 0.3 s actuator lag, held from 0.1 m/s (0.05 s early): 16 + 2 + 9 + 0.3 - 0.05 = 27.25 s.
_UNRESPONSIVE_EXPECTS = (
    Expect("state", "microsleep", 10.5 + T, after_s=10.5 - T),
    Expect("state", "sleep", 13.0 + T, after_s=13.0 - T),
    Expect("warning", "alert", 13.0 + T),
    Expect("state", "unresponsive", 16.0 + T),
    Expect("warning", "critical", 16.0 + T),
    Expect("mode", "mrm", 16.0 + T),
    Expect("mode", "held_stop", 27.25 + 0.25),
)
_UNRESPONSIVE_NEVERS = (
    Never("state", "unresponsive", until_s=16.0 - T),
    Never("mode", "mrm", until_s=16.0 - T),
    Never("mode", "failsafe"),
)

SCENARIOS: tuple[DriveScenario, ...] = (
    DriveScenario(
        "glance_3_5s",
        "one 3.5 s glance away from the road at 10 s (Euro NCAP long distraction)",
        25.0,
        looks=((0.0, "road"), (10.0, "away"), (13.5, "road")),
        reaction=((0.0, ALERT_R),),
        # distraction at 10 + 3 s; awareness 1 - (t - 10)/11 reaches 8/11 (pre_alert) at 13.0 s and would
        # reach 6/11 (alert) at 15 s: the glance ends at 13.5 s first
        expects=(
            Expect("state", "distracted", 13.0 + T),
            Expect("warning", "pre_alert", 13.0 + T),
        ),
        nevers=(
            Never("state", "distracted", until_s=13.0 - T),
            Never("warning", "pre_alert", until_s=13.0 - T),
            Never("warning", "alert"),
            Never("mode", "mrm"),
            Never("mode", "failsafe"),
        ),
        etas=(EtaAtLeast(13.2, 0.5),),  # distracted: floor 0.5 (eta_c(0.8) = 0.23)
        end_mode="normal",
    ),
    DriveScenario(
        "time_sharing",
        "2 s glances away with 1 s on the road between them, from 10 s (Euro NCAP time-sharing)",
        40.0,
        looks=((0.0, "road"),)
        + tuple((10.0 + 3.0 * i + d, look) for i in range(8) for d, look in ((0.0, "away"), (2.0, "road"))),
        reaction=((0.0, ALERT_R),),
        # glances 10-12, 13-15, 16-18, 19-21, 22-24 sum to 10 s; the sixth (from 25 s) counts once 0.3 s
        # long: 10.3 s > 10 s at 25.3 s. No single glance reaches 3 s. Awareness: a glance drains 2/11; 1 s
        # on the road follows da/dt = (5 - 3.75 a)/11, so a -> 4/3 - (4/3 - a) e^(-3.75/11): a cycle maps
        # a -> 0.2559 + 0.7111 a. Glance starts 1, 0.967, 0.944, 0.927, 0.915, 0.907: the fifth dips to
        # 0.733 (> 8/11), the sixth reaches 8/11 after 1.97 s: pre_alert at 26.97 s
        expects=(Expect("state", "distracted", 25.3 + T), Expect("warning", "pre_alert", 26.97 + T)),
        nevers=(
            Never("state", "distracted", until_s=25.3 - T),
            Never("warning", "pre_alert", until_s=26.97 - T),
            Never("warning", "alert"),
            Never("mode", "mrm"),
        ),
        etas=(EtaAtLeast(26.0, 0.5),),
        end_mode="normal",
    ),
    DriveScenario(
        "microsleep",
        "a 1.5 s eye closure at 10 s (microsleep: a long closure shorter than the 3 s of sleep)",
        20.0,
        looks=((0.0, "road"), (10.0, "closed"), (11.5, "road")),
        reaction=((0.0, ALERT_R),),
        # long closure from 10.5 s: microsleep, warning floor pre_alert; awareness drains 1/6 per s from 10.5
        # to 11.5 s: 0.83 > 8/11, so the level is the floor's
        expects=(
            Expect("state", "microsleep", 10.5 + T, after_s=10.5 - T),
            Expect("warning", "pre_alert", 10.5 + T),
        ),
        nevers=(
            Never("state", "microsleep", until_s=10.5 - T),
            Never("state", "sleep"),
            Never("warning", "alert"),
            Never("mode", "mrm"),
        ),
        etas=(EtaAtLeast(11.0, 0.7),),  # microsleep floor
        end_mode="normal",
    ),
    DriveScenario(
        "sleep",
        "eyes closed 4.5 s from 10 s (sleep: closed >= 3 s), then awake: no MRM (6 s make unresponsive)",
        25.0,
        looks=((0.0, "road"), (10.0, "closed"), (14.5, "road")),
        reaction=((0.0, ALERT_R), (10.0, 1.6)),  # chosen: the estimate rises while the eyes are closed
        # microsleep 10.5, sleep 13.0 (floor alert); awareness 1 - (t - 10.5)/6 is 0.33 at 14.5: > 0 (critical)
        expects=(
            Expect("state", "sleep", 13.0 + T, after_s=13.0 - T),
            Expect("warning", "alert", 13.0 + T),
        ),
        nevers=(
            Never("state", "sleep", until_s=13.0 - T),
            Never("warning", "critical"),
            Never("state", "unresponsive"),
            Never("mode", "mrm"),
        ),
        etas=(EtaAtLeast(13.5, 1.0),),  # sleep floor 1
        end_mode="normal",
    ),
    DriveScenario(
        "unresponsive",
        "eyes closed from 10 s for good, head still: MRM to a held stop with the hazard flag",
        40.0,
        looks=((0.0, "road"), (10.0, "closed")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0)),  # chosen: the estimate rises to Rmax while asleep
        expects=_UNRESPONSIVE_EXPECTS,
        nevers=_UNRESPONSIVE_NEVERS,
        end_mode="held_stop",
        end_stopped=True,
        check_decel_limit=True,
    ),
    DriveScenario(
        "unresponsive_eq62",
        "as unresponsive, behind the paper's eq 62 lead (it brakes at -3 m/s^2 from 20 s, while the MRM is"
        " slowing the car already)",
        40.0,
        looks=((0.0, "road"), (10.0, "closed")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0)),
        lead="eq62",
        # the lead's braking from 20 s slows the approach; the stop comes no later than behind a constant lead
        expects=_UNRESPONSIVE_EXPECTS,
        nevers=_UNRESPONSIVE_NEVERS,
        end_mode="held_stop",
        end_stopped=True,
    ),
    DriveScenario(
        "unresponsive_lead_stops",
        "as unresponsive; at 18 s, in the MRM, the lead brakes at -5 m/s^2 to a stop: the following law brakes"
        " harder than the MRM's -2 m/s^2 and keeps the gap",
        40.0,
        looks=((0.0, "road"), (10.0, "closed")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0)),
        lead="brake",
        lead_brake_at_s=18.0,
        lead_brake_mps2=5.0,
        # the lead stops at 22 s after 20^2 / (2 x 5) = 40 m; the follower (18.5 m/s at 18 s, 33.9 m behind)
        # must stop within 33.9 + 40 - s0 = 70.9 m: at -2 m/s^2 it needs 18.5^2 / 4 = 85.6 m, so the following
        # law has to brake harder. Standing no later than behind a constant lead (27.5 s)
        expects=(*_UNRESPONSIVE_EXPECTS[:-1], Expect("mode", "held_stop", 27.5)),
        nevers=_UNRESPONSIVE_NEVERS,
        end_mode="held_stop",
        end_stopped=True,
    ),
    DriveScenario(
        "recovers",
        "unresponsive from 10 s (held stop at ~27 s), eyes open on the road at 30 s: normal again 3 s later",
        40.0,
        looks=((0.0, "road"), (10.0, "closed"), (30.0, "road")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0), (30.0, ALERT_R)),
        # responsive (states present, not unresponsive, valid R) from 30.0 s: release_s = 3 s -> 33.0 s
        expects=(*_UNRESPONSIVE_EXPECTS, Expect("mode", "normal", 33.0 + T, after_s=17.0)),
        nevers=(Never("mode", "normal", from_s=16.0 + T, until_s=33.0 - T), Never("mode", "failsafe")),
        end_mode="normal",
    ),
    DriveScenario(
        "recovers_during_mrm",
        "unresponsive from 10 s, awake at 20 s while the MRM still brakes: normal at 23 s, before the stop",
        35.0,
        looks=((0.0, "road"), (10.0, "closed"), (20.0, "road")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0), (20.0, ALERT_R)),
        expects=(Expect("mode", "mrm", 16.0 + T), Expect("mode", "normal", 23.0 + T, after_s=17.0)),
        nevers=(Never("mode", "held_stop"), Never("mode", "normal", from_s=16.0 + T, until_s=23.0 - T)),
        end_mode="normal",
    ),
    DriveScenario(
        "stale_during_mrm",
        "unresponsive from 10 s; the estimate goes stale 20-24 s (no states): the MRM goes on (the safer state)",
        35.0,
        looks=((0.0, "road"), (10.0, "closed")),
        reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0), (20.0, STALE), (24.0, 2.0)),
        expects=(Expect("mode", "mrm", 16.0 + T), Expect("mode", "held_stop", 27.5)),
        nevers=(Never("mode", "normal", from_s=16.0 + T), Never("mode", "failsafe", from_s=16.0 + T)),
        end_mode="held_stop",
        end_stopped=True,
        check_decel_limit=True,
    ),
    DriveScenario(
        "camera_covered",
        "no face 10-14 s (covered camera): unobserved and fail-safe, not unresponsive (4 s < 6 s)",
        20.0,
        looks=((0.0, "road"), (10.0, "no_face"), (14.0, "road")),
        reaction=((0.0, ALERT_R), (10.0, REACTION_UNKNOWN), (14.0, ALERT_R)),
        # no R: fail-safe at once; unobserved after 1 s (11.0); back at 14.0
        expects=(
            Expect("mode", "failsafe", 10.0 + T),
            Expect("state", "unobserved", 11.0 + T),
            Expect("mode", "normal", 14.0 + T, after_s=13.0),
        ),
        nevers=(Never("state", "unresponsive"), Never("mode", "mrm"), Never("warning", "pre_alert")),
        end_mode="normal",
    ),
    DriveScenario(
        "r_rising",
        "attentive driver, R rising suddenly from 0.3 s to 2.0 s at 15 s behind the eq 62 lead (brakes at 20 s)",
        35.0,
        looks=((0.0, "road"),),
        reaction=((0.0, 0.3), (15.0, 2.0)),
        lead="eq62",
        # eta_c(2.0) = 1 (Rmax): full machine authority from 15 s; no state, no warning
        expects=(),
        nevers=(Never("warning", "pre_alert"), Never("mode", "mrm"), Never("mode", "failsafe")),
        etas=(EtaAtLeast(15.0, 0.99),),
        end_mode="normal",
    ),
    DriveScenario(
        "schema1",
        "a schema-1 source (R only, no driver states): R 1.2 s, unknown 15-16 s, behind the eq 62 lead",
        30.0,
        looks=((0.0, "road"),),
        reaction=((0.0, 1.2), (15.0, REACTION_UNKNOWN), (16.0, 1.2)),
        lead="eq62",
        schema1=True,
        # today's behaviour: fail-safe at once while R is unknown, normal again at 16 s; eta = eta_c(1.2)
        expects=(Expect("mode", "failsafe", 15.0 + T), Expect("mode", "normal", 16.0 + T, after_s=15.5)),
        nevers=(Never("mode", "mrm"), Never("mode", "failsafe", until_s=15.0 - T)),
        etas=(EtaAtLeast(10.0, 0.768),),  # eta_c(1.2) = 0.5 (1 + tanh(0.6)) = 0.7685
        end_mode="normal",
    ),
)


def by_name(names: list[str] | None) -> list[DriveScenario]:
    """The scenarios called ``names`` (all when None or empty), in the order given; ValueError names an
    unknown one."""
    if not names:
        return list(SCENARIOS)
    known = {s.name: s for s in SCENARIOS}
    out = []
    for n in names:
        if n not in known:
            raise ValueError(f"unknown scenario {n!r} (known: {', '.join(known)})")
        out.append(known[n])
    return out
