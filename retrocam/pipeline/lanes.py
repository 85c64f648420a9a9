"""Bounded per-camera queues between acquisition threads and detection workers.

Each camera has a lane with a size limit and a policy for when it is full:

- ``drop_oldest`` (live cameras): ``put`` never waits. The oldest queued pair
  is discarded and counted in ``dropped``, so detection always works on recent
  frames and acquisition never stalls behind it.
- ``block`` (recordings): ``put`` waits until a worker takes a pair, so a
  replay loses nothing; it gives up only when the stop event is set.

Workers ``get`` from all lanes at once and are handed the lane whose head is
oldest, so one busy camera cannot starve another. Each taken item gets a
per-lane ordinal, which lets results be emitted in order however many workers
ran them.

A *serial* lane hands out its next item only once the one before it is
``detected``: the pipeline makes a recording's lane serial under the search
in regions of interest, whose predictions for a pair come from the pairs
before it, so that a replay gives the same results every time (with two
pairs detected at once, which pair's markers the next one is searched
around would depend on which finished first).

An item stays *in flight* from ``get`` until ``done``: the pipeline calls
``done`` only once the result has been delivered to the outputs, not when
detection finishes. A lane hands out at most ``max_in_flight`` items at once,
so a camera whose delivery is held up (a blocking output that is full) stops
taking workers away from the other cameras; its own lane fills instead, and
then drops (live) or makes its reader wait (recording) by its policy.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

Policy = Literal["drop_oldest", "block"]
T = TypeVar("T")


@dataclass
class LaneStats:
    """Counters of one lane."""

    put: int = 0
    dropped: int = 0
    taken: int = 0
    high_water: int = 0


@dataclass
class _Lane(Generic[T]):
    maxsize: int
    policy: Policy
    max_in_flight: int
    items: deque[tuple[float, T]] = field(default_factory=deque)
    closed: bool = False
    in_flight: int = 0
    serial: bool = False
    detecting: int = 0
    next_ordinal: int = 0
    stats: LaneStats = field(default_factory=LaneStats)


class LaneQueues(Generic[T]):
    """A set of bounded lanes sharing one lock; see the module docstring."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._lanes: dict[str, _Lane[T]] = {}

    def add_lane(
        self,
        name: str,
        maxsize: int,
        policy: Policy,
        max_in_flight: int | None = None,
        serial: bool = False,
    ) -> None:
        """Create lane ``name``; ``max_in_flight`` (default: no limit) caps items taken, not done;
        ``serial`` hands out one item at a time, the next once the last is ``detected``."""
        if maxsize < 1 or (max_in_flight is not None and max_in_flight < 1):
            msg = "a lane holds at least one item and lets at least one be in flight"
            raise ValueError(msg)
        with self._cond:
            self._lanes[name] = _Lane(maxsize, policy, max_in_flight or 1 << 30, serial=serial)

    def stats(self, name: str) -> LaneStats:
        """A copy of the counters of lane ``name``."""
        with self._cond:
            s = self._lanes[name].stats
            return LaneStats(s.put, s.dropped, s.taken, s.high_water)

    def put(self, name: str, item: T, stop: threading.Event | None = None) -> bool:
        """Queue ``item``; returns False only when a blocking put was stopped or the lane is closed."""
        with self._cond:
            lane = self._lanes[name]
            if lane.closed:
                return False
            if lane.policy == "block":
                while len(lane.items) >= lane.maxsize:
                    if stop is not None and stop.is_set():
                        return False
                    self._cond.wait(0.05)
                    if lane.closed:
                        return False
            elif len(lane.items) >= lane.maxsize:
                lane.items.popleft()
                lane.stats.dropped += 1
            lane.items.append((time.monotonic(), item))
            lane.stats.put += 1
            lane.stats.high_water = max(lane.stats.high_water, len(lane.items))
            self._cond.notify_all()
            return True

    def close(self, name: str) -> None:
        """No more items will be put into lane ``name``; queued ones are still handed out."""
        with self._cond:
            self._lanes[name].closed = True
            self._cond.notify_all()

    def finished(self) -> bool:
        """True when every lane is closed, empty, and every taken item is ``done``."""
        with self._cond:
            return all(
                lane.closed and not lane.items and lane.in_flight == 0
                for lane in self._lanes.values()
            )

    def detected(self, name: str) -> None:
        """A worker has finished detecting an item of lane ``name`` (a serial lane may hand
        out its next one); ``done`` follows once the result is delivered."""
        with self._cond:
            self._lanes[name].detecting -= 1
            self._cond.notify_all()

    def done(self, name: str) -> None:
        """A worker has finished with an item it took from lane ``name``."""
        with self._cond:
            self._lanes[name].in_flight -= 1
            self._cond.notify_all()

    def get(self, timeout: float) -> tuple[str, int, T, float] | None:
        """The oldest waiting item of any lane as ``(lane, ordinal, item, queued_s)``, or None on timeout.

        The caller must call ``detected(lane)`` when it has detected the item and
        ``done(lane)`` when it has finished with it.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                ready = [
                    (lane.items[0][0], name)
                    for name, lane in self._lanes.items()
                    if lane.items
                    and lane.in_flight < lane.max_in_flight
                    and not (lane.serial and lane.detecting)
                ]
                if ready:
                    _, name = min(ready)
                    lane = self._lanes[name]
                    queued_at, item = lane.items.popleft()
                    ordinal = lane.next_ordinal
                    lane.next_ordinal += 1
                    lane.stats.taken += 1
                    lane.in_flight += 1
                    lane.detecting += 1
                    self._cond.notify_all()
                    return name, ordinal, item, time.monotonic() - queued_at
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
