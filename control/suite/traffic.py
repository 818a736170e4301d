"""The SUMO traffic scenarios of ``hmvfas scenarios run --plant sumo`` (worlds: :mod:`control.sumo.traffic`).

Each is a :class:`~control.suite.catalogue.DriveScenario` (what the driver does, the R reported, the modes and
warnings expected) run on a SUMO world among SUMO-driven traffic, with the suite's checks (no collision of the
ego, gap >= s0, the expectations) plus its own:

* ``ring_waves``: the stop-and-go waves reach the ego: over the second half the lead's speed spans at least
  :data:`WAVE_RANGE_MPS` and drops to :data:`WAVE_STOP_MPS` or below (stop and go); no collision anywhere.
* ``onramp_cut_in``: a ramp vehicle becomes the ego's leader (cuts in), and the gap error |e1| is back within
  :data:`RECOVER_E1_M` within :data:`RECOVER_S` of the cut-in, without a collision.
* ``mrm_in_traffic``: an unresponsive driver's minimum-risk manoeuvre to a held stop with SUMO traffic behind:
  no rear-end collision (SUMO's collision list is reported whatever happens).

Thresholds are chosen (not measured from the runs): a stop-and-go wave takes a car from walking pace
(<= 1 m/s) to several m/s (a span >= 3 m/s); a cut-in is absorbed when |e1| <= 1 m (a third of s0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.params import ControlConfig
from control.suite.catalogue import _UNRESPONSIVE_EXPECTS, _UNRESPONSIVE_NEVERS, ALERT_R, DriveScenario, Never
from control.suite.runner import Check, ScenarioResult, evaluate
from control.sumo.traffic import open_world

WAVE_RANGE_MPS = 3.0
WAVE_STOP_MPS = 1.0
RECOVER_E1_M = 1.0
RECOVER_S = 10.0


@dataclass(frozen=True)
class TrafficScenario:
    drive: DriveScenario
    world: str  # control.sumo.traffic.WORLDS
    waves: bool = False
    cut_in: bool = False

    @property
    def name(self) -> str:
        return self.drive.name


TRAFFIC_SCENARIOS: tuple[TrafficScenario, ...] = (
    TrafficScenario(
        DriveScenario(
            "ring_waves",
            "Sugiyama's ring: 22 vehicles on 230 m (SUMO Krauss, sigma 0.5); the ego among them, R 0.8 s, 1.6 s"
            " from 60 s: stop-and-go waves reach the ego, no collision",
            120.0,
            looks=((0.0, "road"),),
            reaction=((0.0, ALERT_R), (60.0, 1.6)),
            nevers=(Never("mode", "mrm"), Never("mode", "failsafe")),
            end_mode="normal",
        ),
        "ring",
        waves=True,
    ),
    TrafficScenario(
        DriveScenario(
            "onramp_cut_in",
            "a one-lane highway at 25 m/s with an on-ramp: a ramp vehicle cuts in ahead of the ego at ~50 s;"
            " the gap is restored",
            90.0,
            looks=((0.0, "road"),),
            reaction=((0.0, ALERT_R),),
            nevers=(Never("mode", "mrm"), Never("mode", "failsafe")),
            end_mode="normal",
        ),
        "onramp",
        cut_in=True,
    ),
    TrafficScenario(
        DriveScenario(
            "mrm_in_traffic",
            "eyes closed from 10 s for good: the MRM stops the ego behind a SUMO lead at 20 m/s, six SUMO"
            " vehicles behind it (Krauss, sigma 0.5): no rear-end collision",
            45.0,
            looks=((0.0, "road"), (10.0, "closed")),
            reaction=((0.0, ALERT_R), (10.0, 1.6), (13.0, 2.0)),
            expects=_UNRESPONSIVE_EXPECTS,
            nevers=_UNRESPONSIVE_NEVERS,
            end_mode="held_stop",
            end_stopped=True,
            check_decel_limit=True,
        ),
        "queue",
    ),
)


def traffic_by_name(names: list[str] | None) -> list[TrafficScenario]:
    if not names:
        return list(TRAFFIC_SCENARIOS)
    known = {s.name: s for s in TRAFFIC_SCENARIOS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown traffic scenario {unknown[0]!r} (known: {', '.join(known)})")
    return [known[n] for n in names]


def evaluate_traffic(ts: TrafficScenario, cfg: ControlConfig, controller: str = "a-ftsmc") -> ScenarioResult:
    """Run ``ts`` in its SUMO world and check it; the result's ``extra`` holds the lead's speed range, SUMO's
    collisions and the ego's lead changes."""

    plant = open_world(ts.world, cfg)
    try:
        res = evaluate(ts.drive, cfg, controller, plant)
    finally:
        plant.close()
    tl = res.timeline
    checks = res.checks
    collisions = [
        {"t_s": round(c.t_s, 3), "collider": c.collider, "victim": c.victim, "type": c.kind} for c in plant.collisions
    ]
    checks.append(
        Check(
            "no collision in SUMO traffic",
            not collisions,
            "none" if not collisions else f"{len(collisions)}: first {collisions[0]}",
        )
    )
    half = tl.t_s >= tl.t_s[-1] / 2.0
    vl = tl.lead_speed_mps[half] if half.any() else tl.lead_speed_mps
    lo, hi = float(vl.min()), float(vl.max())
    extra: dict[str, object] = {
        "world": ts.world,
        "lead_speed_range_mps": [lo, hi],
        "sumo_collisions": collisions,
        "lead_changes": [{"t_s": round(t, 3), "from": a, "to": b} for t, a, b in plant.lead_changes],
    }
    if ts.waves:
        ok = hi - lo >= WAVE_RANGE_MPS and lo <= WAVE_STOP_MPS
        checks.append(
            Check(
                f"stop-and-go ahead: lead speed spans >= {WAVE_RANGE_MPS:g} m/s down to <= {WAVE_STOP_MPS:g} m/s",
                ok,
                f"lead {lo:.2f}-{hi:.2f} m/s over the second half",
            )
        )
    if ts.cut_in:
        cuts = [(t, b) for t, _, b in plant.lead_changes if b.startswith("ramp")]
        checks.append(Check("a ramp vehicle cuts in ahead", bool(cuts), f"at {cuts[0][0]:.2f} s" if cuts else "none"))
        if cuts:
            t_cut = cuts[0][0]
            e1 = tl.gap_m - (cfg.idm.s0_m + cfg.idm.time_gap_s * tl.speed_mps)
            after = np.flatnonzero((tl.t_s >= t_cut + 0.5) & (np.abs(e1) <= RECOVER_E1_M))
            t_ok = float(tl.t_s[after[0]]) if after.size else None
            checks.append(
                Check(
                    f"|e1| <= {RECOVER_E1_M:g} m within {RECOVER_S:g} s of the cut-in",
                    t_ok is not None and t_ok - t_cut <= RECOVER_S,
                    "never" if t_ok is None else f"after {t_ok - t_cut:.2f} s",
                )
            )
            extra["cut_in_s"] = t_cut
            extra["gap_after_cut_in_m"] = float(tl.gap_m[tl.t_s >= t_cut].min())
    res.extra.update(extra)
    return res
