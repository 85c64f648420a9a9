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
import queue
import threading
import time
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


def convert(stream: Stream, frame: Any, flip: bool) -> NDArray[Any]:
    """The frame's pixels: BGR ``uint8`` (H, W, 3) for colour (RGB888), ``uint16`` (H, W) for IR."""
    h, w = int(frame.height), int(frame.width)
    if stream == "color":
        rgb = np.frombuffer(memoryview(frame.get_buffer_as_uint8()), dtype=np.uint8).reshape(
            h, w, 3
        )
        image = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    else:
        image = np.frombuffer(memoryview(frame.get_buffer_as_uint16()), dtype=np.uint16)
        image = image.reshape(h, w).copy()
    return np.ascontiguousarray(image[:, ::-1]) if flip else image


class StreamReader:
    """Reads one stream into ``out`` on a thread until ``stop``."""

    def __init__(
        self,
        stream_name: Stream,
        stream: Any,
        out: queue.Queue[RawFrame | BaseException],
        flip: bool = False,
        limit: int | None = None,
    ) -> None:
        self.name = stream_name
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
            self._thread = None

    def _run(self) -> None:
        while self._running.is_set() and not self.exhausted:
            try:
                frame = self.stream.read_frame()
                raw = RawFrame(
                    self.name,
                    convert(self.name, frame, self.flip),
                    int(frame.timestamp),
                    int(frame.frameIndex),
                    time.time_ns(),
                )
            except Exception as exc:  # driver errors end this reader and are reported by read
                if self._running.is_set():
                    self._out.put(exc)
                return
            self.frames += 1
            self._out.put(raw)
