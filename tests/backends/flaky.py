"""Test backends whose device is lost after a number of pairs and comes back (registered by tests).

``lose_after`` pairs after each open it raises ``DeviceLostError``; then the
next ``fail_opens`` opens raise ``DeviceNotFoundError`` (the device is still
off the bus) before one succeeds again. The open counter is shared by every
instance with the same camera name, as a real device outlives the object.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import ClassVar

from retrocam.backends.capabilities import EmitterControl, EmitterMode, EmitterState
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


@dataclass(frozen=True)
class GuardedOptions(FlakyOptions):
    open_delay_s: float = 0.0
    read_stall_s: float = 0.0


class _GuardedEmitter(EmitterControl):
    """The synthetic projector, recording every call a real device could not take."""

    def __init__(self, camera: GuardedCamera, inner: EmitterControl) -> None:
        self.camera = camera
        self.inner = inner

    def _check(self, what: str) -> None:
        me = threading.current_thread().name
        if not self.camera.is_open:
            GuardedCamera.violations.append(f"{what} on a closed device (thread {me})")
        if me != f"retrocam-{self.camera.name}":
            GuardedCamera.violations.append(f"{what} from thread {me}, not the camera's")

    def get_emitter(self) -> EmitterState:
        self._check("get_emitter")
        return self.inner.get_emitter()

    def set_emitter(self, mode: EmitterMode, laser_power_mw: float | None = None) -> EmitterState:
        self._check("set_emitter")
        return self.inner.set_emitter(mode, laser_power_mw)


class GuardedCamera(FlakyCamera):
    """A flaky camera whose projector complains (in ``violations``) about any call a real
    device would fail: one on a closed device, or one from another thread than the
    camera's own. With ``open_delay_s`` every open takes that long, like a slow USB
    enumeration; with ``read_stall_s`` every read does."""

    Options = GuardedOptions
    options: GuardedOptions
    violations: ClassVar[list[str]] = []

    def _open(self) -> None:
        time.sleep(self.options.open_delay_s)
        super()._open()

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        # ``read_stall_s``: every read takes that long whatever the timeout, as a
        # driver stuck in a USB transfer does; the camera's thread answers nothing meanwhile.
        time.sleep(self.options.read_stall_s)
        return super()._read_pair(timeout)

    def _capabilities(self) -> tuple[object, ...]:
        return tuple(
            _GuardedEmitter(self, c) if isinstance(c, EmitterControl) else c
            for c in super()._capabilities()
        )
