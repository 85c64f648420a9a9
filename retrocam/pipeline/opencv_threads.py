"""OpenCV's thread count, which is process-wide, shared by the pipelines of one process.

``pipeline.opencv_threads`` sets it when a pipeline starts. The first pipeline
to start remembers the count the program had; while pipelines run, the one
started last has its setting in force (one that stops gives the setting back
to the others); when the last one stops, the program's own count comes back.
A program that runs a pipeline, or two side by side, so keeps its setting.
"""

from __future__ import annotations

import threading

import cv2


class _Claims:
    """The running pipelines' settings, in the order they started, and the program's own."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.running: dict[object, int] = {}
        self.before: int | None = None


_claims = _Claims()


def claim(token: object, threads: int) -> None:
    """Set OpenCV's thread count to ``threads`` for the pipeline ``token``."""
    c = _claims
    with c.lock:
        if not c.running:
            c.before = cv2.getNumThreads()
        c.running.pop(token, None)
        c.running[token] = threads
        cv2.setNumThreads(threads)


def release(token: object) -> None:
    """The pipeline ``token`` has stopped: the latest other setting, or the program's own."""
    c = _claims
    with c.lock:
        if c.running.pop(token, None) is None:
            return
        if c.running:
            cv2.setNumThreads(next(reversed(c.running.values())))
        elif c.before is not None:
            cv2.setNumThreads(c.before)
            c.before = None
