"""A test backend whose device is lost after a number of pairs (registered by tests)."""

from __future__ import annotations

from dataclasses import dataclass

from retrocam.backends.synthetic import SyntheticCamera, SyntheticOptions
from retrocam.errors import DeviceLostError
from retrocam.frames import FramePair


@dataclass(frozen=True)
class FlakyOptions(SyntheticOptions):
    lose_after: int = 3


class FlakyCamera(SyntheticCamera):
    """A synthetic camera that raises ``DeviceLostError`` after ``lose_after`` pairs."""

    Options = FlakyOptions
    options: FlakyOptions

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        if self.stats.pairs >= self.options.lose_after:
            raise DeviceLostError(f"{self.name}: USB device disconnected")
        return super()._read_pair(timeout)
