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
  dropped oldest-first and counted, exactly as with ``drop_oldest``. Waiting
  would only move the loss into the camera's lane and take every other
  output's results with it.

An output whose ``write`` raises is logged once and counted in ``failed``;
the next result is tried again (a full disk may get room). Status snapshots
(for outputs that ``takes_status``) share the queue but never pile up: a new
snapshot replaces one still queued.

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
from dataclasses import dataclass
from typing import Any

from ..result import PairResult
from .base import Output, QueuePolicy

log = logging.getLogger(__name__)

_STATUS = "status"
_RESULT = "result"


@dataclass(frozen=True)
class OutputStats:
    """Counters of one output since the daemon started.

    Attributes:
        written: results the output took.
        dropped: results discarded because its queue was full.
        failed: results whose ``write`` raised.
        queued: results waiting now.
        high_water: the most results that ever waited at once.
        abandoned: results still queued when the output was abandoned at shutdown.
    """

    written: int = 0
    dropped: int = 0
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
        self._items: deque[tuple[str, Any]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False
        self._thread = threading.Thread(
            target=self._run, name=f"retrocam-out-{self.name}", daemon=True
        )
        self._written = self._dropped = self._failed = self._high = self._abandoned = 0
        self._last_error = ""

    # -- producer side --------------------------------------------------------------------------

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def put(
        self, result: PairResult, lossless: bool = False, stop: threading.Event | None = None
    ) -> bool:
        """Queue ``result``; False when it was not queued (closing, or a wait ended by ``stop``).

        ``lossless`` says the result comes from a recording: only then does a
        ``block`` queue wait for room.
        """
        with self._cond:
            if self._closing:
                return False
            if self.policy == "block" and lossless:
                while self._results_queued() >= self.size:
                    if self._closing or (stop is not None and stop.is_set()):
                        return False
                    self._cond.wait(0.05)
            elif self._results_queued() >= self.size:
                self._drop_oldest_result()
            self._items.append((_RESULT, result))
            self._high = max(self._high, self._results_queued())
            self._cond.notify_all()
            return True

    def put_status(self, snapshot: dict[str, Any]) -> None:
        """Queue a status snapshot, replacing one not yet written."""
        if not self.output.takes_status:
            return
        with self._cond:
            if self._closing:
                return
            for i, (kind, _) in enumerate(self._items):
                if kind == _STATUS:
                    self._items[i] = (_STATUS, snapshot)
                    return
            self._items.append((_STATUS, snapshot))
            self._cond.notify_all()

    def _results_queued(self) -> int:
        return sum(1 for kind, _ in self._items if kind == _RESULT)

    def _drop_oldest_result(self) -> None:
        for i, (kind, _) in enumerate(self._items):
            if kind == _RESULT:
                del self._items[i]
                self._dropped += 1
                return

    # -- the output's thread --------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closing:
                    self._cond.wait()
                if not self._items:
                    break
                kind, item = self._items.popleft()
                self._busy = True
                self._cond.notify_all()
            try:
                if kind == _RESULT:
                    self.output.write(item)
                    self._written += 1
                else:
                    self.output.write_status(item)
            except Exception as exc:
                self._fail(exc, counted=kind == _RESULT)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
        for step in (self.output.flush, self.output.close):
            try:
                step()
            except Exception as exc:
                self._fail(exc, counted=False)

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
            return not self._items and not self._busy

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
            self._abandoned = self._results_queued() + (1 if self._busy else 0)
            self._items.clear()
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
            queued = self._results_queued()
        return OutputStats(
            self._written, self._dropped, self._failed, queued, self._high, self._abandoned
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
