"""Control benchmark: scalar steps/s of each controller on the 100 s eq-62 run, live-loop steps/s, and a
vectorised sweep of 1,000 runs. Goals: >= 50,000 steps/s for A-FTSMC, 1,000-run sweep < 10 s (one core)."""

from __future__ import annotations

import os
import time

import numpy as np

from control.config import load_config
from control.controllers import CONTROLLERS
from control.lead import eq62_lead
from control.loop import SharedControlLoop
from control.scenarios import constant_scenario
from control.simulate import run
from control.vector import simulate_batch

STEPS_GOAL = 50_000.0
SWEEP_GOAL_S = 10.0


def _pin_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        cpu = sorted(os.sched_getaffinity(0))[0]
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned (no sched_setaffinity)"


def _best(fn: object, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    print(_pin_one_core())
    cfg = load_config()
    lead = eq62_lead()
    sc = constant_scenario(lead, 1.2)
    n = lead.n_steps
    print(f"scalar path, eq62 100 s at R = 1.2 s ({n} steps), best of 3:")
    rates: dict[str, float] = {}
    for name in (*CONTROLLERS, "a-ftsmc-no-ism"):
        el = _best(lambda name=name: run(sc, name, cfg), 3)
        rates[name] = n / el
        print(f"  {name:15s} {rates[name]:>10,.0f} steps/s  ({el * 1e3:6.1f} ms per run)")

    def live() -> None:
        loop = SharedControlLoop(lead, "a-ftsmc", cfg)
        for _ in range(n):
            loop.step(1.2)

    el = _best(live, 2)
    print(
        f"  live SharedControlLoop.step (a-ftsmc, ControlState per step): {n / el:,.0f} steps/s "
        f"({1e6 * el / n:.1f} us per step; 100 Hz needs 10,000 us)"
    )
    ok_steps = rates["a-ftsmc"] >= STEPS_GOAL
    print(
        f"  A-FTSMC goal >= {STEPS_GOAL:,.0f} steps/s: {'met' if ok_steps else 'MISSED'} "
        f"(ratio {rates['a-ftsmc'] / STEPS_GOAL:.2f})"
    )

    r_grid = np.linspace(0.0, 3.0, 1000)[:, None]
    print("vectorised batch, 1,000 runs of eq62 100 s (R in [0, 3] s):")
    ok_sweep = True
    for name in ("a-ftsmc", "driver", "pid"):
        t0 = time.perf_counter()
        res = simulate_batch(name, lead, r_grid, [cfg])
        el = time.perf_counter() - t0
        ok_sweep &= el < SWEEP_GOAL_S or name != "a-ftsmc"
        print(
            f"  {name:8s} {el:6.2f} s  ({1000 * n / el:,.0f} run-steps/s; {int(res.collision.sum())} collide)"
        )
    print(f"  A-FTSMC 1,000-run goal < {SWEEP_GOAL_S:.0f} s: {'met' if ok_sweep else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
