"""Pair colour and IR frames of streams that are not hardware-synchronised.

Frames of each stream arrive in timestamp order. ``FramePairer.push`` takes
one frame and returns a pair as soon as the other stream has a frame within
``tolerance_ns`` (default: half a frame period). Pairing is greedy: the new
frame takes the nearest waiting frame of the other stream. With a tolerance of
at most half a frame period each frame has at most one candidate, so greedy
is also optimal.

A waiting frame is dropped, and counted as unpaired, once it can no longer
find a partner: when the other stream has already moved more than the
tolerance past it, or when more than ``max_pending`` frames wait. ``push``
never blocks, so a reader thread can call it directly.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from ..frames import Frame, Stream

_STREAM_PAIRS: tuple[tuple[Stream, Stream], ...] = (("color", "ir"), ("ir", "color"))


@dataclass
class PairingStats:
    """Counters of a ``FramePairer``."""

    pairs: int = 0
    unpaired_color: int = 0
    unpaired_ir: int = 0
    max_abs_skew_ns: int = 0


class FramePairer:
    """Matches colour and IR frames by timestamp; see the module docstring."""

    def __init__(self, tolerance_ns: int, max_pending: int = 8) -> None:
        if tolerance_ns < 0 or max_pending < 1:
            msg = "tolerance_ns must be >= 0 and max_pending >= 1"
            raise ValueError(msg)
        self.tolerance_ns = int(tolerance_ns)
        self.max_pending = max_pending
        self.stats = PairingStats()
        self._pending: dict[Stream, deque[tuple[int, Frame]]] = {"color": deque(), "ir": deque()}
        self._newest: dict[Stream, int | None] = {"color": None, "ir": None}

    @staticmethod
    def half_period_ns(fps: float) -> int:
        """Half the frame period at ``fps``: the default tolerance."""
        return round(0.5e9 / fps)

    def pending(self, stream: Stream) -> int:
        """Frames of ``stream`` waiting for a partner."""
        return len(self._pending[stream])

    def _drop(self, stream: Stream, count: int = 1) -> None:
        for _ in range(count):
            self._pending[stream].popleft()
        if stream == "color":
            self.stats.unpaired_color += count
        else:
            self.stats.unpaired_ir += count

    def push(
        self, stream: Stream, frame: Frame, key_ns: int | None = None
    ) -> tuple[Frame, Frame] | None:
        """Offer one frame; returns ``(color, ir)`` when it completes a pair.

        Args:
            stream: ``color`` or ``ir``.
            frame: the frame.
            key_ns: the time to match on; the frame's ``stamp_ns`` by default.
        """
        key = frame.stamp_ns if key_ns is None else int(key_ns)
        other: Stream = "ir" if stream == "color" else "color"
        newest = self._newest[stream]
        if newest is not None and key < newest:
            # Out of order: it can only pair with frames the other stream already moved past.
            self._drop_frame_count(stream)
            return None
        self._newest[stream] = key
        waiting = self._pending[other]
        best = None
        for i, (k, _f) in enumerate(waiting):
            d = abs(k - key)
            if d <= self.tolerance_ns and (best is None or d < best[0]):
                best = (d, i)
        result = None
        if best is not None:
            _, i = best
            if i:
                self._drop(other, i)  # older frames of the other stream lost their chance
            _, partner = waiting.popleft()
            color, ir = (frame, partner) if stream == "color" else (partner, frame)
            self.stats.pairs += 1
            self.stats.max_abs_skew_ns = max(
                self.stats.max_abs_skew_ns, abs(color.stamp_ns - ir.stamp_ns)
            )
            result = (color, ir)
        else:
            self._pending[stream].append((key, frame))
            if len(self._pending[stream]) > self.max_pending:
                self._drop(stream)
        self._expire()
        return result

    def _drop_frame_count(self, stream: Stream) -> None:
        if stream == "color":
            self.stats.unpaired_color += 1
        else:
            self.stats.unpaired_ir += 1

    def _expire(self) -> None:
        for stream, other in _STREAM_PAIRS:
            newest_other = self._newest[other]
            if newest_other is None:
                continue
            n = 0
            for k, _ in self._pending[stream]:
                if k + self.tolerance_ns >= newest_other:
                    break
                n += 1
            if n:
                self._drop(stream, n)

    def reset(self) -> None:
        """Forget waiting frames (after a reconnect); counters are kept."""
        for q in self._pending.values():
            q.clear()
        self._newest = {"color": None, "ir": None}
