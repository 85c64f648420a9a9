"""Small, thread-safe running statistics for counters and status."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np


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
        """The ``q``-th percentile (0-100) of the window, or None without samples."""
        with self._lock:
            if not self._samples:
                return None
            return float(np.percentile(np.fromiter(self._samples, float), q))
