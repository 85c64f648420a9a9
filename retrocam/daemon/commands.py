"""Requests from other threads, carried out on a camera's own acquisition thread.

A transport thread (a Zenoh query) must never drive a device that the camera's
thread may be closing or reopening at that moment. So it posts the work
instead: ``CommandQueue.call`` queues a function and waits for its result
with a timeout; the camera thread runs what is queued between two reads
(``run_pending``). Commands are accepted only while the camera streams. When
it stops streaming (lost, reconnecting, ended, stopped) the queue is refused
with the reason, and every command still waiting gets that reason as its
error instead of a call on a closed device.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, TypeVar

from ..control import ControlError

T = TypeVar("T")


class CommandQueue:
    """Work posted to one camera's thread; see the module docstring.

    At most ``max_waiting`` commands wait at once; more are refused at once as
    busy, so a flood of requests for one camera holds no transport thread for
    long.
    """

    def __init__(self, camera: str, max_waiting: int = 4) -> None:
        self.max_waiting = max_waiting
        self.camera = camera
        self._lock = threading.Lock()
        self._items: deque[tuple[Callable[[], Any], Future[Any]]] = deque()
        self._refusal: str | None = "is opening"

    def accept(self) -> None:
        """Accept commands from now on (the camera streams)."""
        with self._lock:
            self._refusal = None

    def refuse(self, why: str) -> None:
        """Refuse commands from now on, and fail those still waiting, with ``why``."""
        with self._lock:
            self._refusal = why
            pending = list(self._items)
            self._items.clear()
        for _, fut in pending:
            if fut.set_running_or_notify_cancel():
                fut.set_exception(ControlError(f"camera {self.camera!r} {why}"))

    def call(self, fn: Callable[[], T], timeout_s: float) -> T:
        """Run ``fn`` on the camera's thread and return its result.

        Raises:
            ControlError: the camera is not streaming, or did not answer in ``timeout_s``.
            Exception: whatever ``fn`` raised, on the camera's thread.
        """
        fut: Future[T] = Future()
        with self._lock:
            if self._refusal is not None:
                msg = f"camera {self.camera!r} {self._refusal}"
                raise ControlError(msg)
            if len(self._items) >= self.max_waiting:
                msg = f"camera {self.camera!r} is busy ({len(self._items)} requests waiting)"
                raise ControlError(msg)
            self._items.append((fn, fut))
        try:
            return fut.result(timeout_s)
        except FutureTimeout:
            fut.cancel()
            msg = f"camera {self.camera!r} did not answer within {timeout_s:.1f} s"
            raise ControlError(msg) from None

    def run_pending(self) -> int:
        """Run the commands waiting now (called by the camera's thread); returns how many ran."""
        ran = 0
        while True:
            with self._lock:
                if not self._items:
                    return ran
                fn, fut = self._items.popleft()
            if not fut.set_running_or_notify_cancel():
                continue  # the caller gave up waiting
            try:
                fut.set_result(fn())
            except Exception as exc:
                fut.set_exception(exc)
            ran += 1
