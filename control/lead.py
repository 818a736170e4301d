"""Lead-vehicle profiles: the paper's eq 62 (D16) and profiles sampled from data, on the simulation grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.errors import ControlError

# eq 62: nominal lead acceleration (m/s^2) on half-open step-time intervals [start, end) (s)
EQ62_SEGMENTS: tuple[tuple[float, float, float], ...] = (
    (20.0, 26.0, -3.0),
    (36.0, 42.0, 2.5),
    (60.0, 66.0, -3.0),
    (76.0, 92.0, 2.5),
)
EQ62_V0_MPS = 20.0
EQ62_V_RANGE_MPS = (2.0, 20.0)
_ACC_EPS = 1e-6  # |a_lead| below this counts as "no manoeuvre", m/s^2


@dataclass(frozen=True)
class LeadProfile:
    """Lead speed and effective acceleration on the step grid t_k = k dt, k = 0 .. n-1.

    ``v_mps`` has n + 1 entries (also the speed after the last step);
    ``a_mps2[k] = (v[k+1] - v[k]) / dt`` is the
    effective acceleration (after any speed clip), used by the plant, chiE and the metrics.
    """

    name: str
    dt_s: float
    v_mps: NDArray[np.float64]
    a_mps2: NDArray[np.float64]

    @property
    def n_steps(self) -> int:
        return int(self.a_mps2.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.n_steps - 1) * self.dt_s

    def times(self) -> NDArray[np.float64]:
        return np.arange(self.n_steps, dtype=np.float64) * self.dt_s

    def manoeuvres(self) -> list[tuple[float, float]]:
        """Maximal intervals [start, end) of step times with nonzero effective lead acceleration."""
        moving = np.abs(self.a_mps2) > _ACC_EPS
        edges = np.flatnonzero(np.diff(np.concatenate(([0], moving.astype(np.int8), [0]))))
        return [
            (float(b * self.dt_s), float(e * self.dt_s)) for b, e in zip(edges[::2], edges[1::2], strict=True)
        ]

    def accel_steps(self) -> list[float]:
        """Step times at which the effective lead acceleration changes value."""
        jumps = np.flatnonzero(np.abs(np.diff(self.a_mps2)) > _ACC_EPS) + 1
        return [float(k * self.dt_s) for k in jumps]


def from_speeds(name: str, dt_s: float, v_mps: NDArray[np.float64]) -> LeadProfile:
    v = np.asarray(v_mps, dtype=np.float64)
    return LeadProfile(name=name, dt_s=dt_s, v_mps=v, a_mps2=np.diff(v) / dt_s)


def eq62_lead(
    dt_s: float = 0.01,
    duration_s: float = 100.0,
    segments: tuple[tuple[float, float, float], ...] = EQ62_SEGMENTS,
) -> LeadProfile:
    """The paper's eq 62 profile: piecewise-constant acceleration, speed clipped to [2, 20] m/s (D16)."""
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n, dtype=np.float64) * dt_s
    a_nom = np.zeros(n)
    for start, end, acc in segments:
        a_nom[(t >= start - 1e-9) & (t < end - 1e-9)] = acc
    v = np.empty(n + 1)
    v[0] = EQ62_V0_MPS
    lo, hi = EQ62_V_RANGE_MPS
    for k in range(n):
        v[k + 1] = min(max(v[k] + dt_s * a_nom[k], lo), hi)
    return from_speeds("eq62", dt_s, v)


def constant_lead(speed_mps: float, dt_s: float, duration_s: float) -> LeadProfile:
    n = int(round(duration_s / dt_s)) + 1
    return from_speeds("constant", dt_s, np.full(n + 1, float(speed_mps)))


def resample_lead(
    name: str, t_s: NDArray[np.float64], v_mps: NDArray[np.float64], dt_s: float
) -> LeadProfile:
    """Linear interpolation of a sampled lead speed onto the step grid from the first sample time."""
    if t_s.shape[0] < 2:
        raise ControlError(f"lead profile {name}: needs at least two rows")
    t0 = float(t_s[0])
    span = float(t_s[-1]) - t0
    n = int(np.floor(span / dt_s + 1e-9)) + 1
    if n < 2:
        raise ControlError(f"lead profile {name}: spans {span} s, shorter than two steps")
    grid = t0 + np.arange(n + 1, dtype=np.float64) * dt_s
    v = np.interp(grid, t_s, v_mps)
    return from_speeds(name, dt_s, v)
