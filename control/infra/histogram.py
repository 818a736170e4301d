"""Quantiles of a long stream of non-negative values (latencies) in bounded memory.

:class:`LogHistogram` counts values in logarithmic bins: ``[0, floor_s)`` is one bin, above it bin edges grow by
the factor ``1 + rel`` (1 % by default), so a quantile is known to within ``max(floor_s, rel * value)`` whatever
the scale (1 µs to hours: about 2 600 bins at most, stored sparsely). Count, minimum, maximum and sum are exact.

The quantile ``q`` is the smallest sample x with at least ``q * n`` samples <= x (numpy's
``quantile(..., method="inverted_cdf")``); the histogram reports the upper edge of the bin that holds it,
clipped to the exact minimum and maximum, so the reported value never lies below the true one by more
than the resolution and never above it by more than one bin width.
"""

from __future__ import annotations

import math


class LogHistogram:
    """Streaming histogram of values >= 0 (negative values count as 0; NaN is ignored and counted)."""

    def __init__(self, rel: float = 0.01, floor_s: float = 1e-6) -> None:
        if not (0.0 < rel < 1.0 and floor_s > 0.0):
            raise ValueError(f"need 0 < rel < 1 and floor_s > 0, got rel={rel!r}, floor_s={floor_s!r}")
        self.rel = rel
        self.floor_s = floor_s
        self._log_base = math.log1p(rel)
        self._bins: dict[int, int] = {}
        self.count = 0
        self.nan_count = 0
        self.total = 0.0
        self.min: float | None = None
        self.max: float | None = None

    def _bin(self, x: float) -> int:
        if x < self.floor_s:
            return -1
        return int(math.log(x / self.floor_s) / self._log_base)

    def _upper(self, b: int) -> float:
        if b < 0:
            return self.floor_s
        return self.floor_s * math.exp((b + 1) * self._log_base)

    def add(self, x: float) -> None:
        if math.isnan(x):
            self.nan_count += 1
            return
        x = max(x, 0.0)
        b = self._bin(x)
        self._bins[b] = self._bins.get(b, 0) + 1
        self.count += 1
        self.total += x
        self.min = x if self.min is None else min(self.min, x)
        self.max = x if self.max is None else max(self.max, x)

    def quantile(self, q: float) -> float | None:
        """The ``q`` quantile (0 <= q <= 1) to within the resolution; None when empty."""
        if self.count == 0 or self.min is None or self.max is None:
            return None
        rank = max(math.ceil(q * self.count), 1)  # the rank-th smallest sample (1-based)
        seen = 0
        for b in sorted(self._bins):
            seen += self._bins[b]
            if seen >= rank:
                return min(max(self._upper(b), self.min), self.max)
        return self.max

    def resolution(self, value: float) -> float:
        """How far a reported quantile near ``value`` may be from the sample: one bin width there."""
        return max(self.floor_s, self.rel * value * (1.0 + self.rel))

    @property
    def bins_used(self) -> int:
        return len(self._bins)
