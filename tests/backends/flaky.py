"""A test backend whose device is lost after a number of pairs and comes back (registered by tests).

``lose_after`` pairs after each open it raises ``DeviceLostError``; then the
next ``fail_opens`` opens raise ``DeviceNotFoundError`` (the device is still
off the bus) before one succeeds again. The open counter is shared by every
instance with the same camera name, as a real device outlives the object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from retrocam.backends.synthetic import SyntheticCamera, SyntheticOptions
from retrocam.errors import DeviceLostError, DeviceNotFoundError
from retrocam.frames import FramePair


@dataclass(frozen=True)
class FlakyOptions(SyntheticOptions):
    lose_after: int = 3
    fail_opens: int = 0


class FlakyCamera(SyntheticCamera):
    """See the module docstring."""

    Options = FlakyOptions
    options: FlakyOptions
    opens: ClassVar[dict[str, int]] = {}
    failed_opens: ClassVar[dict[str, int]] = {}

    def _open(self) -> None:
        lost_before = FlakyCamera.opens.get(self.name, 0) > 0
        failed = FlakyCamera.failed_opens.get(self.name, 0)
        if lost_before and failed < self.options.fail_opens:
            FlakyCamera.failed_opens[self.name] = failed + 1
            raise DeviceNotFoundError(f"{self.name}: no such device (still unplugged)")
        FlakyCamera.failed_opens[self.name] = 0
        FlakyCamera.opens[self.name] = FlakyCamera.opens.get(self.name, 0) + 1
        super()._open()

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        if self.stats.pairs >= self.options.lose_after:
            raise DeviceLostError(f"{self.name}: USB device disconnected")
        return super()._read_pair(timeout)
