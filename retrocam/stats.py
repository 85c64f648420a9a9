"""Small statistics: thread-safe running percentiles, and chi-square quantiles for gates."""

from __future__ import annotations

import math
import threading
from collections import deque
from functools import lru_cache


class Percentiles:
    """Percentiles over the most recent ``window`` samples."""

    def __init__(self, window: int = 1024) -> None:
        self._samples: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()
        self.count = 0

    def add(self, value: float) -> None:
        """Record one sample."""
        with self._lock:
            self._samples.append(float(value))
            self.count += 1

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0-100) of the window, or None without samples.

        numpy's default ("linear") definition, worked out here: ``np.percentile``
        imports ``numpy.ma`` on its first call, 12-20 ms of CPU at the end of
        every short run for a few numbers (tests/test_stats.py holds the two equal).
        """
        if not 0 <= q <= 100:
            msg = f"a percentile is between 0 and 100, not {q}"
            raise ValueError(msg)
        with self._lock:
            ordered = sorted(self._samples)
        if not ordered:
            return None
        position = (len(ordered) - 1) * q / 100.0
        below = math.floor(position)
        above = min(below + 1, len(ordered) - 1)
        low, high = ordered[below], ordered[above]
        return low + (high - low) * (position - below)


@lru_cache(maxsize=32)
def chi2_quantile(probability: float, dof: int = 6) -> float:
    """The ``probability`` quantile of the chi-square distribution of even ``dof``.

    For even degrees of freedom the distribution function has a closed form,
    ``1 - exp(-x/2) * sum_{k < dof/2} (x/2)^k / k!``; the quantile is found by
    bisection to 1e-9.
    """
    if dof <= 0 or dof % 2:
        msg = f"dof must be a positive even number, got {dof}"
        raise ValueError(msg)
    if not 0.0 < probability < 1.0:
        msg = f"probability must lie strictly between 0 and 1, got {probability}"
        raise ValueError(msg)

    def cdf(x: float) -> float:
        h = x / 2.0
        term, total = 1.0, 1.0
        for k in range(1, dof // 2):
            term *= h / k
            total += term
        return 1.0 - math.exp(-h) * total

    lo, hi = 0.0, float(dof)
    while cdf(hi) < probability:
        hi *= 2.0
    while hi - lo > 1e-9 * max(1.0, hi):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if cdf(mid) < probability else (lo, mid)
    return (lo + hi) / 2.0
