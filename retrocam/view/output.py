"""``ViewOutput``: the pipeline's results turned into a contact sheet and a video.

An ordinary ``Output``, so ``retrocam view`` runs a recording through the
daemon exactly as ``retrocam replay`` does (detection, fusion, the stage
chain) and this output only draws what comes out. It runs on the output's own
thread. A failure of its own (the video cannot be written, a pair that cannot
be drawn) is kept, further results are ignored, the partial video is removed,
and ``raise_failure`` raises it on the caller's thread, so the command ends
with that one line instead of a log of failed writes. ``failed_at`` says after
how many pairs, for the sheet's header.

``done`` is set once ``close`` has finished. The daemon gives its outputs a
short budget when it is stopped by a signal, and abandons one that takes
longer, but its thread still finishes the write under way and closes it:
``retrocam view`` waits for ``done`` before it writes the sheet, so the sheet
is not rendered while rows are still being added, and the video is finished
(and named) before the command says so.
"""

from __future__ import annotations

import threading

from ..errors import RetrocamError
from ..outputs.base import Output
from ..result import PairResult
from .sheet import ContactSheet
from .video import VideoOut


class ViewOutput(Output):
    """Feeds every result to a ``ContactSheet`` and, when given, a ``VideoOut``."""

    name = "view"

    def __init__(self, sheet: ContactSheet, video: VideoOut | None = None) -> None:
        self.sheet = sheet
        self.video = video
        self.pairs = 0
        self.failure: RetrocamError | None = None
        self.failed_at: int | None = None
        self.done = threading.Event()

    def write(self, result: PairResult) -> None:
        if self.failure is not None:
            return
        index = self.pairs
        self.pairs += 1
        try:
            self.sheet.add(result)
            if self.video is not None:
                self.video.add(result, index)
        except RetrocamError as exc:
            self._fail(exc, index)
        except Exception as exc:  # a bug in the drawing: one line, not a log per pair
            self._fail(RetrocamError(f"pair {index} could not be drawn: {exc!r}"), index)

    def _fail(self, exc: RetrocamError, index: int) -> None:
        self.failure, self.failed_at = exc, index
        if self.video is not None:
            self.video.discard()

    def close(self) -> None:
        try:
            if self.video is not None and self.failure is None:
                try:
                    self.video.close()
                except RetrocamError as exc:
                    self.failure = exc
        finally:
            self.done.set()

    def raise_failure(self) -> None:
        """Raise what went wrong on the output's thread, if anything did."""
        if self.failure is not None:
            raise self.failure
