"""Run metrics exactly as control-spec.md section 4 and 2c define them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control.lead import LeadProfile

E1_BAND_M = 0.5
ACC_BAND_MPS2 = 0.1
OSC_THRESHOLD_MPS2 = 0.2
SETTLE_DELAY_S = 5.0
EXCLUDE_AFTER_STEP_S = 3.0
_TOL = 1e-9

JSON_KEYS = (
    "scenario",
    "controller",
    "reaction_time_s",
    "collision",
    "collision_time_s",
    "min_gap_m",
    "max_abs_e1_m",
    "settled_abs_e1_m",
    "max_abs_accel_error_mps2",
    "accel_error_excl_3s_mps2",
    "rms_jerk_mps3",
    "stabilisation_time_e1_s",
    "stabilisation_time_accel_s",
    "final_adaptive_gains",
)


@dataclass(frozen=True)
class RunMetrics:
    scenario: str
    controller: str
    reaction_time_s: float | None
    collision: bool
    collision_time_s: float | None
    min_gap_m: float
    max_abs_e1_m: float
    settled_abs_e1_m: float | None
    max_abs_accel_error_mps2: float
    accel_error_excl_3s_mps2: float
    rms_jerk_mps3: float
    stabilisation_time_e1_s: list[float | None]
    stabilisation_time_accel_s: list[float | None]
    final_adaptive_gains: list[float] | None
    oscillations: int  # max sign reversals of a (|a| > 0.2, hysteresis) in a post-manoeuvre window
    mean_ts_e1_s: float  # never settled counts as the window length
    mean_ts_accel_s: float
    label: str = ""

    def to_json(self) -> dict[str, Any]:
        return {key: getattr(self, key) for key in JSON_KEYS}


def post_windows(lead: LeadProfile) -> list[tuple[float, float]]:
    """[end_i, start_{i+1}) after each manoeuvre; the last one ends at the end of the profile."""
    man = lead.manoeuvres()
    out = []
    for i, (_, end) in enumerate(man):
        nxt = man[i + 1][0] if i + 1 < len(man) else lead.duration_s
        out.append((end, nxt))
    return out


def _in(t: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.bool_]:
    out: NDArray[np.bool_] = (t >= lo - _TOL) & (t < hi - _TOL)
    return out


def settle_time(
    t: NDArray[np.float64], err: NDArray[np.float64], lo: float, hi: float, band: float, stopped_early: bool
) -> float | None:
    """Time after ``lo`` until |err| <= band holds for the rest of [lo, hi); None: never/stopped."""
    if stopped_early:
        return None
    idx = np.flatnonzero(_in(t, lo, hi))
    if idx.size == 0:
        return None
    bad = np.flatnonzero(np.abs(err[idx]) > band)
    if bad.size == 0:
        return 0.0
    last = bad[-1]
    if last == idx.size - 1:
        return None
    return float(t[idx[last + 1]] - lo)


def count_reversals(a: NDArray[np.float64], threshold: float = OSC_THRESHOLD_MPS2) -> int:
    """Sign changes of the latched sign of ``a`` (latched only where |a| > threshold)."""
    latched = 0
    count = 0
    for x in a.tolist():
        if x > threshold:
            sign = 1
        elif x < -threshold:
            sign = -1
        else:
            continue
        if latched != 0 and sign != latched:
            count += 1
        latched = sign
    return count


def compute(
    t: NDArray[np.float64],
    gap: NDArray[np.float64],
    e1: NDArray[np.float64],
    a: NDArray[np.float64],
    a_lead: NDArray[np.float64],
    lead: LeadProfile,
    *,
    scenario: str,
    controller: str,
    reaction_time_s: float | None,
    collision: bool,
    final_gains: tuple[float, ...] | None,
    label: str = "",
) -> RunMetrics:
    """Metrics of one run from its per-step arrays (stopped at the collision, if any)."""
    dt = lead.dt_s
    t_end = float(t[-1])
    windows = post_windows(lead)
    acc_err = a - a_lead
    settled: float | None = None
    if not collision:
        parts = [np.abs(e1[_in(t, end + SETTLE_DELAY_S, nxt)]) for end, nxt in windows]
        vals = [float(p.max()) for p in parts if p.size]
        settled = max(vals) if vals else None
    excl = np.zeros(t.shape, dtype=bool)
    for ts in lead.accel_steps():
        excl |= _in(t, ts, ts + EXCLUDE_AFTER_STEP_S)
    kept = np.abs(acc_err[~excl])
    ts_e1: list[float | None] = []
    ts_acc: list[float | None] = []
    osc = 0
    sum_e1 = sum_acc = 0.0
    for end, nxt in windows:
        stopped = collision and t_end < nxt - _TOL
        te = settle_time(t, e1, end, nxt, E1_BAND_M, stopped)
        ta = settle_time(t, acc_err, end, nxt, ACC_BAND_MPS2, stopped)
        ts_e1.append(te)
        ts_acc.append(ta)
        sum_e1 += (nxt - end) if te is None else te
        sum_acc += (nxt - end) if ta is None else ta
        osc = max(osc, count_reversals(a[_in(t, end, nxt)]))
    jerk = np.diff(a) / dt
    nw = max(len(windows), 1)
    return RunMetrics(
        scenario=scenario,
        controller=controller,
        reaction_time_s=reaction_time_s,
        collision=collision,
        collision_time_s=t_end if collision else None,
        min_gap_m=float(gap.min()),
        max_abs_e1_m=float(np.abs(e1).max()),
        settled_abs_e1_m=settled,
        max_abs_accel_error_mps2=float(np.abs(acc_err).max()),
        accel_error_excl_3s_mps2=float(kept.max()) if kept.size else 0.0,
        rms_jerk_mps3=float(math.sqrt(float(np.mean(jerk * jerk)))) if jerk.size else 0.0,
        stabilisation_time_e1_s=ts_e1,
        stabilisation_time_accel_s=ts_acc,
        final_adaptive_gains=None if final_gains is None else [float(x) for x in final_gains],
        oscillations=osc,
        mean_ts_e1_s=sum_e1 / nw,
        mean_ts_accel_s=sum_acc / nw,
        label=label,
    )
