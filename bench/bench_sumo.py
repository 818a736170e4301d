"""SUMO plant benchmark: ``simulate --plant sumo`` of eq 62 (100 s at 100 Hz, A-FTSMC, R = 1.2 s) against the
built-in plant, interleaved, one core. Goal: the SUMO run at least 20x faster than real time (the whole run:
netconvert, SUMO's start and close included). Also the SUMO peers and a traffic world (ring, 22 vehicles)."""

from __future__ import annotations

import os
import time

from control.config import load_config
from control.lead import eq62_lead
from control.scenarios import constant_scenario
from control.simulate import run
from control.sumo.api import missing

GOAL_REALTIME_X = 20.0


def main() -> int:
    problem = missing()
    if problem is not None:
        print(f"skipped: {problem}")
        return 0
    from control.sumo.runs import run_sumo, world_scenarios

    if hasattr(os, "sched_setaffinity"):
        cpu = sorted(os.sched_getaffinity(0))[0]
        os.sched_setaffinity(0, {cpu})
        print(f"pinned to CPU {cpu}")
    cfg = load_config()
    lead = eq62_lead()
    sc = constant_scenario(lead, 1.2)
    sim_s = (lead.n_steps - 1) * lead.dt_s
    times: dict[str, list[float]] = {"builtin": [], "sumo": [], "sumo-idm": []}
    for _ in range(3):  # interleaved: the machine's load hits both alike
        for name in times:
            t0 = time.perf_counter()
            if name == "builtin":
                run(sc, "a-ftsmc", cfg)
            elif name == "sumo":
                run_sumo(sc, "a-ftsmc", cfg, None)
            else:
                run_sumo(sc, "sumo-idm", cfg, None)
            times[name].append(time.perf_counter() - t0)
    print(f"eq62, {sim_s:g} s at {1 / cfg.sim.dt_s:g} Hz, a-ftsmc R = 1.2 s, best of 3 (whole run):")
    best = {k: min(v) for k, v in times.items()}
    for name, el in best.items():
        print(f"  {name:10s} {el * 1e3:8.1f} ms  = {sim_s / el:7.1f}x real time")
    print(f"  sumo / builtin time: {best['sumo'] / best['builtin']:.2f}x")
    ring = world_scenarios("ring", cfg, [1.2])[0]
    t0 = time.perf_counter()
    run_sumo(ring, "a-ftsmc", cfg, "ring")
    el = time.perf_counter() - t0
    ring_s = (ring.lead.n_steps - 1) * ring.lead.dt_s
    print(f"  ring (22 vehicles, {ring_s:g} s): {el * 1e3:.0f} ms = {ring_s / el:.1f}x real time")
    ok = sim_s / best["sumo"] >= GOAL_REALTIME_X
    print(f"goal >= {GOAL_REALTIME_X:g}x real time: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
