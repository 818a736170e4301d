"""Bounded-memory statistics of the live loop: the streaming section-4 metrics equal the array computation,
the live loop keeps no step history, and the log histogram's quantiles are numpy's within the stated
resolution."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from control.config import load_config
from control.infra.histogram import LogHistogram
from control.loop import SharedControlLoop
from control.metrics import MetricsAccumulator, compute
from control.scenarios import build_scenarios
from control.simulate import run

CFG = load_config()


@pytest.mark.parametrize(
    ("controller", "r"),
    [("a-ftsmc", "0.2"), ("pid", "2.0"), ("driver", "2.0"), ("driver", "1.2"), ("a-ftsmc", "sudden")],
)
def test_streaming_metrics_equal_array_metrics(controller: str, r: str) -> None:
    sc = build_scenarios("sudden", CFG)[0] if r == "sudden" else build_scenarios("eq62", CFG, [float(r)])[0]
    tr = run(sc, controller, CFG)
    cols = [tr[n] for n in ("sim_time_s", "gap_m", "e1_m", "a_mps2", "a_lead_mps2")]
    ref = compute(
        *cols,
        sc.lead,
        scenario="s",
        controller=controller,
        reaction_time_s=None,
        collision=tr.collision,
        final_gains=None,
    )
    acc = MetricsAccumulator(sc.lead)
    for row in zip(*(c.tolist() for c in cols), strict=True):
        acc.add(*row)
    got = acc.result(
        scenario="s", controller=controller, reaction_time_s=None, collision=tr.collision, final_gains=None
    )
    assert got.rms_jerk_mps3 == pytest.approx(ref.rms_jerk_mps3, rel=1e-12)
    assert ref.rms_jerk_mps3 > 0.0
    for name in (
        "collision_time_s",
        "min_gap_m",
        "max_abs_e1_m",
        "settled_abs_e1_m",
        "max_abs_accel_error_mps2",
        "accel_error_excl_3s_mps2",
        "stabilisation_time_e1_s",
        "stabilisation_time_accel_s",
        "oscillations",
        "mean_ts_e1_s",
        "mean_ts_accel_s",
    ):
        assert getattr(got, name) == getattr(ref, name), name
    if controller == "driver" and r == "2.0":
        assert got.collision_time_s is not None  # the collision case is covered
    if controller == "driver" and r == "1.2":
        assert got.oscillations >= 2


def test_live_loop_metrics_equal_offline_and_keep_no_history() -> None:
    (sc,) = build_scenarios("eq62", CFG, [1.2])
    ref_tr = run(sc, "a-ftsmc", CFG)
    loop = SharedControlLoop(sc.lead, "a-ftsmc", CFG)
    for _ in range(sc.lead.n_steps):
        loop.step(1.2)
    m = loop.metrics()
    assert m.min_gap_m == float(ref_tr["gap_m"].min()) and m.max_abs_e1_m == float(np.abs(ref_tr["e1_m"]).max())
    # no step history: 20 000 more steps (past the profile's end: the lead keeps its speed) allocate ~nothing
    tracemalloc.start()
    for _ in range(2_000):
        loop.step(1.2)
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(20_000):
        loop.step(1.2)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 20_000, grown  # < 1 byte per step (a list of steps would take > 50 bytes each)


@pytest.mark.parametrize("dist", ["lognormal", "mixed"])
def test_histogram_quantiles_within_resolution_of_numpy(dist: str) -> None:
    rng = np.random.default_rng(7)
    if dist == "lognormal":
        x = rng.lognormal(mean=math.log(2e-4), sigma=1.5, size=50_000)
    else:  # many exact zeros (on-time steps), sub-µs values and a heavy tail, as step-start lateness looks
        x = np.concatenate([np.zeros(30_000), rng.uniform(0, 1e-6, 5_000), rng.exponential(3e-4, 15_000), [0.25, 1.7]])
        rng.shuffle(x)
    h = LogHistogram(rel=0.01, floor_s=1e-6)
    for v in x.tolist():
        h.add(v)
    assert h.count == x.size and h.max == float(x.max()) and h.min == float(x.min())
    assert h.bins_used < 2000
    for q in (0.0, 0.01, 0.5, 0.9, 0.99, 0.999, 1.0):
        ref = float(np.quantile(x, q, method="inverted_cdf"))
        got = h.quantile(q)
        assert got is not None
        assert ref <= got <= ref + max(1e-6, 0.01 * ref) + 1e-18, (q, got, ref)


def test_histogram_empty_and_nan() -> None:
    h = LogHistogram()
    assert h.quantile(0.5) is None
    h.add(math.nan)
    assert h.count == 0 and h.nan_count == 1
    h.add(-1.0)  # counts as 0
    assert h.quantile(0.99) == 0.0
