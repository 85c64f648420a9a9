"""Each output on its own thread, behind a bounded queue with a stated policy.

The pipeline hands every result to every output's ``OutputWorker.put``; the
worker's thread calls ``Output.write``. What a full queue does:

- ``drop_oldest``: ``put`` never waits. The oldest queued result is discarded
  and counted in ``dropped``, so a stalled viewer or network link costs its
  own results and nothing else.
- ``block``: ``put`` waits for room, so nothing is lost. It waits only for
  results of *recordings* (a camera whose lane blocks, see
  ``pipeline/lanes.py``): a replay then slows to the pace of its slowest
  output, as a lossless copy must. A live camera cannot wait for anyone, so
  its results are never waited for: when a ``block`` queue is full they are
  dropped oldest-first and counted, and a recording's result is never
  dropped to make room for them (then the live result itself is). Waiting
  would only move the loss into the camera's lane and take every other
  output's results with it.

Drops are counted per camera.

Robot-frame results (``RobotResult``, for outputs that ``takes_robot``) share
the queue and its policy with the pair results: ``put_robot`` queues one as
``put`` does, dropping oldest first when the queue is full, and the output's
thread calls ``write_robot``. Their drops are counted under the key ``robot``
of ``dropped_by_camera`` (no camera has that name: camera names are checked).

An output whose ``write`` raises is logged once and counted in ``failed``;
the next result is tried again (a full disk may get room); a final flush or
close that raises counts as a failure too, since buffered data was lost.
Status snapshots (for outputs that ``takes_status``) wait in a slot of their
own and never pile up: a new snapshot replaces one not yet written.

``close`` drains the queue, flushes and closes the output on its own thread,
within a deadline. An output still busy at the deadline (a write stuck on a
pipe nobody reads) is abandoned: its thread is a daemon thread, and what it
had not written is logged and counted in ``abandoned``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from ..result import PairResult
from ..robot.result import RobotResult
from .base import Output, QueuePolicy

#: The ``dropped_by_camera`` key of dropped robot-frame results.
ROBOT_KEY = "robot"

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputStats:
    """Counters of one output since the daemon started.

    Attributes:
        written: results the output took (pair and robot-frame results).
        dropped: results discarded because its queue was full.
        dropped_by_camera: ``dropped`` per camera.
        failed: writes that raised, plus a final flush or close that raised.
        queued: results waiting now.
        high_water: the most results that ever waited at once.
        abandoned: results still queued (or being written) when the output was
            abandoned at shutdown.
    """

    written: int = 0
    dropped: int = 0
    dropped_by_camera: dict[str, int] = field(default_factory=dict)
    failed: int = 0
    queued: int = 0
    high_water: int = 0
    abandoned: int = 0


class OutputWorker:
    """Runs one output on its own thread; see the module docstring."""

    def __init__(self, output: Output, policy: QueuePolicy = "block", size: int = 64) -> None:
        if size < 1:
            msg = "an output queue holds at least one result"
            raise ValueError(msg)
        self.output = output
        self.name = output.name
        self.policy = policy
        self.size = size
        # Each queued result with whether it came from a recording (and may not be dropped
        # by a ``block`` queue); a status snapshot waits in a slot of its own.
        self._results: deque[tuple[PairResult | RobotResult, bool]] = deque()
        self._status: dict[str, Any] | None = None
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False
        self._thread = threading.Thread(
            target=self._run, name=f"retrocam-out-{self.name}", daemon=True
        )
        self._written = self._failed = self._high = self._abandoned = 0
        self._dropped: dict[str, int] = {}
        self._last_error = ""

    # -- producer side --------------------------------------------------------------------------

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def put(
        self,
        result: PairResult | RobotResult,
        lossless: bool = False,
        stop: threading.Event | None = None,
    ) -> bool:
        """Queue ``result``; False when it was not queued (closing, dropped, or a wait ended by ``stop``).

        ``lossless`` says the result comes from a recording: only then does a
        ``block`` queue wait for room, and a ``block`` queue never discards such
        a result to make room for another: a live camera's result that finds it
        full of a recording's results is itself the one dropped.
        """
        with self._cond:
            if self._closing:
                return False
            if len(self._results) >= self.size:
                if self.policy == "block" and lossless:
                    while len(self._results) >= self.size:
                        if self._closing or (stop is not None and stop.is_set()):
                            return False
                        self._cond.wait(0.05)
                elif not self._evict(keep_lossless=self.policy == "block"):
                    self._count_drop(result)
                    return False
            self._results.append((result, lossless))
            self._high = max(self._high, len(self._results))
            self._cond.notify_all()
            return True

    def put_robot(
        self, result: RobotResult, lossless: bool = False, stop: threading.Event | None = None
    ) -> bool:
        """Queue a robot-frame result like ``put`` (same queue, same policy); False when not queued.

        Outputs that do not want robot results (``Output.robot_wanted``) are
        skipped (False). ``lossless`` says every contributing camera is a recording.
        """
        if not self.output.robot_wanted():
            return False
        return self.put(result, lossless, stop)

    def put_status(self, snapshot: dict[str, Any]) -> None:
        """Queue a status snapshot, replacing one not yet written."""
        if not self.output.takes_status:
            return
        with self._cond:
            if not self._closing:
                self._status = snapshot
                self._cond.notify_all()

    def _evict(self, keep_lossless: bool) -> bool:
        """Drop the oldest result that may be dropped; False when there is none."""
        for i, (queued, lossless) in enumerate(self._results):
            if not (keep_lossless and lossless):
                del self._results[i]
                self._count_drop(queued)
                return True
        return False

    def _count_drop(self, result: PairResult | RobotResult) -> None:
        camera = result.pair.camera_name if isinstance(result, PairResult) else ROBOT_KEY
        self._dropped[camera] = self._dropped.get(camera, 0) + 1

    # -- the output's thread --------------------------------------------------------------------

    def _next(self) -> tuple[PairResult | RobotResult | None, dict[str, Any] | None] | None:
        with self._cond:
            while not self._results and self._status is None and not self._closing:
                self._cond.wait()
            if self._status is not None:
                status, self._status = self._status, None
                self._busy = True
                return None, status
            if not self._results:
                return None  # closing, and everything is written
            result, _ = self._results.popleft()
            self._busy = True
            self._cond.notify_all()
            return result, None

    def _run(self) -> None:
        while (item := self._next()) is not None:
            result, status = item
            try:
                if isinstance(result, RobotResult):
                    self.output.write_robot(result)
                    self._written += 1
                elif result is not None:
                    self.output.write(result)
                    self._written += 1
                elif status is not None:
                    self.output.write_status(status)
            except Exception as exc:
                self._fail(exc, counted=result is not None)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
        for step in (self.output.flush, self.output.close):
            try:
                step()
            except Exception as exc:
                # Data buffered for the destination is lost: that fails the output.
                self._fail(exc, counted=True)

    def _fail(self, exc: Exception, counted: bool) -> None:
        if counted:
            self._failed += 1
        first = not self._last_error
        self._last_error = str(exc)
        if first:
            log.error("output %s failed: %s (further failures are only counted)", self.name, exc)

    # -- lifecycle ------------------------------------------------------------------------------

    def idle(self) -> bool:
        """True when nothing is queued and no write is under way."""
        with self._cond:
            return not self._results and self._status is None and not self._busy

    def begin_close(self) -> None:
        """Take no more results; the thread drains what is queued, then flushes and closes."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()

    def wait_closed(self, timeout: float | None) -> bool:
        """Wait up to ``timeout`` s for the thread to drain and close; True when it has."""
        if self._thread.ident is None:
            self._run()  # never started: drain and close here
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def abandon(self) -> None:
        """Give up on an output that did not close in time; count and log what it lost."""
        with self._cond:
            self._abandoned = len(self._results) + (1 if self._busy else 0)
            self._results.clear()
            self._status = None
        log.error(
            "output %s did not finish in time; abandoned with %d results not written",
            self.name,
            self._abandoned,
        )

    def close(self, timeout: float | None = None) -> bool:
        """Drain, flush and close within ``timeout`` s; False when the output was abandoned."""
        self.begin_close()
        if self.wait_closed(timeout):
            return True
        self.abandon()
        return False

    def stats(self) -> OutputStats:
        """The counters now."""
        with self._cond:
            return OutputStats(
                written=self._written,
                dropped=sum(self._dropped.values()),
                dropped_by_camera=dict(self._dropped),
                failed=self._failed,
                queued=len(self._results),
                high_water=self._high,
                abandoned=self._abandoned,
            )

    @property
    def last_error(self) -> str:
        """The most recent failure's message, empty when none."""
        return self._last_error


def close_all(workers: list[OutputWorker], timeout: float | None) -> bool:
    """Close every worker within ``timeout`` s in total (None: wait as long as it takes).

    They are all told first, so they drain side by side. Returns True when
    every one closed; those that did not are abandoned.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    for w in workers:
        w.begin_close()
    ok = True
    for w in workers:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        if not w.wait_closed(left):
            w.abandon()
            ok = False
    return ok
