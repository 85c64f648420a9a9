"""A human-readable output: one line per frame pair."""

from __future__ import annotations

import sys
from dataclasses import dataclass

from ..contract import SOURCE_NAMES
from ..result import PairResult
from .base import Output


@dataclass(frozen=True)
class TextOptions:
    """Options of the ``text`` output (none yet)."""


class TextOutput(Output):
    """Prints ``camera seq stamp: id sources distance ...`` lines to stdout."""

    name = "text"
    takes_color = False

    def __init__(self, options: TextOptions | None = None) -> None:
        self._broken = False

    def write(self, result: PairResult) -> None:
        if self._broken:
            return
        pair = result.pair
        parts = []
        for m in result.markers:
            src = "+".join(SOURCE_NAMES[s] for s in m.sources)
            agree = f" agree {m.agreement_deg:.1f}deg" if m.agreement_deg is not None else ""
            parts.append(f"#{m.id} {src} {m.distance_m:.3f} m{agree}")
        emitter = (
            ""
            if pair.emitter_on is None
            else (" emitter on" if pair.emitter_on else " emitter off")
        )
        line = f"{pair.camera_name} seq {pair.seq:>5} t {pair.stamp_ns / 1e9:.3f}{emitter}: " + (
            ", ".join(parts) if parts else "no markers"
        )
        try:
            sys.stdout.write(line + "\n")
        except BrokenPipeError:
            self._broken = True

    def flush(self) -> None:
        if self._broken:
            return
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            self._broken = True

    def close(self) -> None:
        self.flush()
