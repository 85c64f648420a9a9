"""Reading OpenNI2 video streams on their own threads.

``StreamReader`` runs one thread per stream that blocks in ``read_frame`` and
hands each frame, converted to numpy, to a shared queue. The camera's ``read``
only ever waits on that queue with a timeout, so a driver that stops delivering
(an unplugged Kinect, a stalled USB transfer) can never hang the caller.

A stream is anything shaped like ``openni2.VideoStream``: ``start()``,
``stop()``, ``read_frame()`` returning a frame with ``timestamp`` (us),
``frameIndex``, ``width``, ``height`` and ``get_buffer_as_uint8()`` /
``get_buffer_as_uint16()``. The tests' IR stand-in implements exactly this.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

Stream = Literal["color", "ir"]


@dataclass(frozen=True)
class RawFrame:
    """One frame as it left the driver, converted to numpy."""

    stream: Stream
    image: NDArray[Any]
    device_us: int
    index: int
    host_ns: int


def convert(stream: Stream, frame: Any, flip: bool, grey: bool = False) -> NDArray[Any]:
    """The frame's pixels: BGR ``uint8`` (H, W, 3) for colour (RGB888), or its grey
    ``uint8`` (H, W) with ``grey``; ``uint16`` (H, W) for IR."""
    h, w = int(frame.height), int(frame.width)
    # Every path makes one array of its own, as the driver reuses its buffer. The flip is
    # OpenCV's: numpy's copy of a reversed view of a 1920x1080 BGR image took 18 ms here,
    # cv2.flip 0.26 ms. OpenCV writes into arrays made here: one it allocates takes the
    # interpreter lock back once more (retrocam/small_arrays.py).
    if stream == "color":
        rgb = np.frombuffer(memoryview(frame.get_buffer_as_uint8()), dtype=np.uint8).reshape(
            h, w, 3
        )
        image = np.empty((h, w) if grey else (h, w, 3), np.uint8)
        cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY if grey else cv2.COLOR_RGB2BGR, dst=image)
        return _flipped(image) if flip else image
    raw = np.frombuffer(memoryview(frame.get_buffer_as_uint16()), dtype=np.uint16).reshape(h, w)
    return _flipped(raw) if flip else raw.copy()


def _flipped(image: NDArray[Any]) -> NDArray[Any]:
    """``image`` mirrored left to right, into a new array."""
    if image.size == 0:  # OpenCV refuses an empty image
        return image.copy()
    out = np.empty_like(image)
    cv2.flip(image, 1, dst=out)
    return out


class FrameMerger:
    """Per-stream queues, taken from in device-timestamp order.

    Taking the older head of the two queues keeps the streams aligned even when
    one is read faster than the other (a recording played as fast as possible),
    where a single shared queue would let the faster stream run ahead of every
    partner. A live stream's queue drops its oldest frame when full; a
    recording's blocks its reader instead, so nothing is lost.
    """

    def __init__(self, streams: tuple[Stream, ...], size: int = 4, lossless: bool = False) -> None:
        self._queues: dict[Stream, deque[RawFrame]] = {s: deque() for s in streams}
        self._size = size
        self._lossless = lossless
        self._done: set[Stream] = set()
        self._errors: list[BaseException] = []
        self._cond = threading.Condition()
        self.dropped = 0

    def put(self, raw: RawFrame, running: threading.Event) -> None:
        """Queue a frame (a reader thread calls this)."""
        with self._cond:
            q = self._queues[raw.stream]
            while self._lossless and len(q) >= self._size and running.is_set():
                self._cond.wait(0.1)
            if len(q) >= self._size:
                q.popleft()
                self.dropped += 1
            q.append(raw)
            self._cond.notify_all()

    def fail(self, exc: BaseException) -> None:
        """A reader failed; ``take`` raises it."""
        with self._cond:
            self._errors.append(exc)
            self._cond.notify_all()

    def finish(self, stream: Stream) -> None:
        """``stream`` will deliver nothing more (end of a recording)."""
        with self._cond:
            self._done.add(stream)
            self._cond.notify_all()

    def _ready(self) -> RawFrame | None:
        heads = {s: q[0] for s, q in self._queues.items() if q}
        waiting = [s for s, q in self._queues.items() if not q and s not in self._done]
        if not heads:
            return None
        full = any(len(q) >= self._size for q in self._queues.values())
        if waiting and not full:
            return None
        stream = min(heads, key=lambda s: heads[s].device_us)
        raw = self._queues[stream].popleft()
        self._cond.notify_all()
        return raw

    def take(self, timeout: float) -> RawFrame | None:
        """The next frame in timestamp order, None after ``timeout`` seconds.

        Raises:
            BaseException: what a reader failed with.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._errors:
                    raise self._errors.pop(0)
                raw = self._ready()
                if raw is not None:
                    return raw
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)


class StreamReader:
    """Reads one stream into ``out`` on a thread until ``stop``."""

    def __init__(
        self,
        stream_name: Stream,
        stream: Any,
        out: FrameMerger,
        flip: bool = False,
        limit: int | None = None,
        wait_ready: Callable[[Any, float], bool] | None = None,
        clock: Callable[[], int] = time.time_ns,
        grey: bool = False,
    ) -> None:
        self.name = stream_name
        self.clock = clock
        self.grey = grey  # colour delivered as grey (``color_format``)
        self.wait_ready = wait_ready
        self.stream = stream
        self.flip = flip
        self.limit = limit
        self.frames = 0
        self._out = out
        self._running = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def exhausted(self) -> bool:
        """True once ``limit`` frames were read (the end of a recording)."""
        return self.limit is not None and self.frames >= self.limit

    def start(self) -> None:
        """Start the stream and the reading thread."""
        self.stream.start()
        self._running.set()
        self._thread = threading.Thread(target=self._run, name=f"openni2-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the stream (which wakes a blocked ``read_frame``) and the thread."""
        self._running.clear()
        try:
            self.stream.stop()
        except Exception:  # the driver may already be gone; stopping must not fail
            log.debug("%s stream: stop failed", self.name, exc_info=True)
        if self._thread is not None:
            self._thread.join(1.0)
            if self._thread.is_alive():
                log.warning("%s stream: the driver did not return from read_frame", self.name)
                return
            self._thread = None

    @property
    def stuck(self) -> bool:
        """True when the thread is still inside the driver after ``stop``."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        self._loop()
        if self.exhausted:
            self._out.finish(self.name)

    def _loop(self) -> None:
        while self._running.is_set() and not self.exhausted:
            try:
                # Wait in short slices so that stop() is seen: closing a stream while a
                # thread sits in OpenNI2's read_frame crashes the process.
                if self.wait_ready is not None and not self.wait_ready(self.stream, 0.1):
                    continue
                frame = self.stream.read_frame()
                # Arrival is when the driver handed the frame over, before the conversion
                # (a 1920x1080 colour frame takes milliseconds, more when the GIL is busy).
                arrived_ns = self.clock()
                raw = RawFrame(
                    self.name,
                    convert(self.name, frame, self.flip, self.grey),
                    int(frame.timestamp),
                    int(frame.frameIndex),
                    arrived_ns,
                )
            except Exception as exc:  # driver errors end this reader and are reported by read
                if self._running.is_set():
                    self._out.fail(exc)
                return
            self.frames += 1
            self._out.put(raw, self._running)
