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


class _WindowState:
    """Running state of one post-manoeuvre window [lo, hi) for :class:`MetricsAccumulator`."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        self.n = 0
        self.settle = [_SettleState(), _SettleState()]  # e1, accel error
        self.latched = 0
        self.reversals = 0
        self.settled_max: float | None = None  # max |e1| on [lo + SETTLE_DELAY_S, hi)


class _SettleState:
    def __init__(self) -> None:
        self.any_bad = False
        self.last_bad = False  # the newest sample was outside the band
        self.t_after_bad: float | None = None  # first sample after the newest bad one

    def add(self, t: float, bad: bool) -> None:
        if bad:
            self.any_bad, self.last_bad, self.t_after_bad = True, True, None
        elif self.last_bad:
            self.last_bad, self.t_after_bad = False, t

    def result(self, lo: float, n: int, stopped: bool) -> float | None:
        if stopped or n == 0:
            return None
        if not self.any_bad:
            return 0.0
        if self.last_bad or self.t_after_bad is None:
            return None
        return self.t_after_bad - lo


class MetricsAccumulator:
    """The metrics of :func:`compute`, fed one step at a time in O(1) memory (for the live loop, whose runs
    have no end known in advance). Equal to :func:`compute` on the same steps: the extremes, windows and
    settling times exactly, the RMS jerk up to the rounding of a running sum (tests compare both)."""

    def __init__(self, lead: LeadProfile) -> None:
        self.lead = lead
        self._windows = [_WindowState(lo, hi) for lo, hi in post_windows(lead)]
        self._excl = [(ts, ts + EXCLUDE_AFTER_STEP_S) for ts in lead.accel_steps()]
        self.n = 0
        self.t_end = math.nan
        self.min_gap = math.inf
        self.max_e1 = 0.0
        self.max_acc = 0.0
        self.max_kept: float | None = None
        self._prev_a: float | None = None
        self._jerk_sq = 0.0
        self._jerk_c = 0.0  # Neumaier compensation of the running sum
        self._jerk_n = 0

    @staticmethod
    def _inside(t: float, lo: float, hi: float) -> bool:
        return t >= lo - _TOL and t < hi - _TOL

    def add(self, t: float, gap: float, e1: float, a: float, a_lead: float) -> None:
        acc_err = a - a_lead
        self.n += 1
        self.t_end = t
        self.min_gap = min(self.min_gap, gap)
        self.max_e1 = max(self.max_e1, abs(e1))
        self.max_acc = max(self.max_acc, abs(acc_err))
        if not any(self._inside(t, lo, hi) for lo, hi in self._excl):
            self.max_kept = abs(acc_err) if self.max_kept is None else max(self.max_kept, abs(acc_err))
        if self._prev_a is not None:
            j = (a - self._prev_a) / self.lead.dt_s
            x = j * j
            s = self._jerk_sq + x
            if abs(self._jerk_sq) >= abs(x):
                self._jerk_c += (self._jerk_sq - s) + x
            else:
                self._jerk_c += (x - s) + self._jerk_sq
            self._jerk_sq = s
            self._jerk_n += 1
        self._prev_a = a
        for w in self._windows:
            if not self._inside(t, w.lo, w.hi):
                continue
            w.n += 1
            w.settle[0].add(t, abs(e1) > E1_BAND_M)
            w.settle[1].add(t, abs(acc_err) > ACC_BAND_MPS2)
            sign = 1 if a > OSC_THRESHOLD_MPS2 else (-1 if a < -OSC_THRESHOLD_MPS2 else 0)
            if sign:
                if w.latched != 0 and sign != w.latched:
                    w.reversals += 1
                w.latched = sign
            if self._inside(t, w.lo + SETTLE_DELAY_S, w.hi):
                w.settled_max = abs(e1) if w.settled_max is None else max(w.settled_max, abs(e1))

    def result(
        self,
        *,
        scenario: str,
        controller: str,
        reaction_time_s: float | None,
        collision: bool,
        final_gains: tuple[float, ...] | None,
        label: str = "",
    ) -> RunMetrics:
        if self.n == 0:
            raise ValueError("no steps")
        settled: float | None = None
        if not collision:
            vals = [w.settled_max for w in self._windows if w.settled_max is not None]
            settled = max(vals) if vals else None
        ts_e1: list[float | None] = []
        ts_acc: list[float | None] = []
        sum_e1 = sum_acc = 0.0
        for w in self._windows:
            stopped = collision and self.t_end < w.hi - _TOL
            te = w.settle[0].result(w.lo, w.n, stopped)
            ta = w.settle[1].result(w.lo, w.n, stopped)
            ts_e1.append(te)
            ts_acc.append(ta)
            sum_e1 += (w.hi - w.lo) if te is None else te
            sum_acc += (w.hi - w.lo) if ta is None else ta
        nw = max(len(self._windows), 1)
        jerk_sq = self._jerk_sq + self._jerk_c
        return RunMetrics(
            scenario=scenario,
            controller=controller,
            reaction_time_s=reaction_time_s,
            collision=collision,
            collision_time_s=self.t_end if collision else None,
            min_gap_m=self.min_gap,
            max_abs_e1_m=self.max_e1,
            settled_abs_e1_m=settled,
            max_abs_accel_error_mps2=self.max_acc,
            accel_error_excl_3s_mps2=0.0 if self.max_kept is None else self.max_kept,
            rms_jerk_mps3=math.sqrt(jerk_sq / self._jerk_n) if self._jerk_n else 0.0,
            stabilisation_time_e1_s=ts_e1,
            stabilisation_time_accel_s=ts_acc,
            final_adaptive_gains=None if final_gains is None else [float(x) for x in final_gains],
            oscillations=max((w.reversals for w in self._windows), default=0),
            mean_ts_e1_s=sum_e1 / nw,
            mean_ts_accel_s=sum_acc / nw,
            label=label,
        )
