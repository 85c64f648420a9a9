"""Pace a recorded or generated stream like a live camera."""

from __future__ import annotations

import time


class Pacer:
    """Releases items at their recorded times, scaled by ``speed``.

    ``speed`` 1.0 plays in real time, 2.0 twice as fast, 0 as fast as possible.
    The first item is released at once and later ones relative to it; a
    consumer that falls behind is never made to wait (no catch-up bursts are
    scheduled either: lateness simply carries over).
    """

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self._origin: tuple[float, int] | None = None

    def reset(self) -> None:
        """Start timing afresh from the next item."""
        self._origin = None

    def wait(self, stamp_ns: int, timeout: float | None) -> bool:
        """Sleep until the item stamped ``stamp_ns`` is due.

        Returns False when it is not due within ``timeout`` seconds (after
        sleeping that long), True once it is due.
        """
        if self.speed <= 0:
            return True
        now = time.monotonic()
        if self._origin is None:
            self._origin = (now, stamp_ns)
            return True
        wall0, stamp0 = self._origin
        due = wall0 + (stamp_ns - stamp0) / 1e9 / self.speed
        delay = due - now
        if delay <= 0:
            return True
        if timeout is not None and delay > timeout:
            time.sleep(max(0.0, timeout))
            return False
        time.sleep(delay)
        return True
