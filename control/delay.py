"""Ring buffer of past (v, vL, s) for the driver's reaction delay (D15)."""

from __future__ import annotations

import math


def delay_steps(r_s: float, dt_s: float, available: int) -> int:
    """delay_idx = round(R/dt) (Python's round, half to even), clamped to [0, available]."""
    d = round(r_s / dt_s)
    if d < 0:
        return 0
    return available if d > available else d


class DelayBuffer:
    """Fixed-capacity history of (v, vL, s); index 0 is the newest sample.

    ``push`` stores the state of the current step; ``get(d)`` returns the state pushed ``d`` pushes ago
    (``d`` is clamped to the history: before t = 0 the history is the initial state).
    """

    __slots__ = ("_cap", "_count", "_head", "_s", "_v", "_vl")

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self._cap = capacity
        self._v = [0.0] * capacity
        self._vl = [0.0] * capacity
        self._s = [0.0] * capacity
        self._head = -1
        self._count = 0

    @classmethod
    def for_delay(cls, max_delay_s: float, dt_s: float) -> DelayBuffer:
        return cls(int(math.ceil(max_delay_s / dt_s)) + 2)

    @property
    def capacity(self) -> int:
        return self._cap

    @property
    def available(self) -> int:
        """Largest valid ``d`` for :meth:`get`."""
        return self._count - 1

    def push(self, v_mps: float, v_lead_mps: float, gap_m: float) -> None:
        h = self._head + 1
        if h == self._cap:
            h = 0
        self._head = h
        self._v[h] = v_mps
        self._vl[h] = v_lead_mps
        self._s[h] = gap_m
        if self._count < self._cap:
            self._count += 1

    def get(self, d: int) -> tuple[float, float, float]:
        if self._count == 0:
            raise IndexError("empty delay buffer")
        if d > self._count - 1:
            d = self._count - 1
        if d < 0:
            d = 0
        i = self._head - d
        if i < 0:
            i += self._cap
        return self._v[i], self._vl[i], self._s[i]
