"""The Camera template method: state, timeouts, counters, sequence numbers, options."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from retrocam.backends.base import Camera
from retrocam.camera_model import CameraModel
from retrocam.errors import CameraError, ConfigError, DeviceLostError, FrameTimeoutError
from retrocam.frames import Frame, FramePair
from retrocam.geometry import Transform

CAM = CameraModel.pinhole(32, 24, 30.0)


@dataclass(frozen=True)
class ScriptOptions:
    script: str = "ppp"  # p: a pair, t: timeout, l: device lost


class ScriptedCamera(Camera):
    """Follows a script of hook results: the narrowest stand-in for a device."""

    Options = ScriptOptions
    options: ScriptOptions

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.opened = 0
        self.closed = 0
        self.step = 0

    def _open(self) -> None:
        self.opened += 1
        self.step = 0

    def _close(self) -> None:
        self.closed += 1

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        action = self.options.script[self.step % len(self.options.script)]
        self.step += 1
        if action == "t":
            return None
        if action == "l":
            raise DeviceLostError("cable pulled")
        color = Frame(np.zeros((24, 32, 3), np.uint8), 1000 + self.step, 0, self.step, CAM)
        ir = Frame(np.zeros((24, 32), np.uint8), 990 + self.step, 0, self.step, CAM)
        return FramePair(color, ir, Transform())


def test_open_and_close_are_idempotent() -> None:
    cam = ScriptedCamera("front")
    assert not cam.is_open
    cam.open()
    cam.open()
    assert cam.opened == 1
    assert cam in Camera.open_cameras()
    cam.close()
    cam.close()
    assert cam.closed == 1
    assert cam not in Camera.open_cameras()


def test_read_numbers_pairs_and_names_the_camera() -> None:
    with ScriptedCamera("front") as cam:
        pairs = [cam.read() for _ in range(3)]
    assert [p.seq for p in pairs] == [0, 1, 2]
    assert {p.camera_name for p in pairs} == {"front"}
    assert cam.stats.pairs == 3
    assert cam.stats.last_skew_ns == 10
    assert cam.stats.max_abs_skew_ns == 10


def test_timeouts_are_raised_and_counted() -> None:
    with ScriptedCamera("front", script="tp") as cam:
        with pytest.raises(FrameTimeoutError, match="no frame pair within 0.5 s"):
            cam.read(0.5)
        assert cam.read(0.5).seq == 0
    assert cam.stats.timeouts == 1


def test_device_errors_propagate_and_are_counted() -> None:
    with ScriptedCamera("front", script="pl") as cam:
        cam.read()
        with pytest.raises(DeviceLostError, match="cable pulled"):
            cam.read()
    assert cam.stats.errors == 1


def test_reading_a_closed_camera_is_an_error() -> None:
    with pytest.raises(CameraError, match="not open"):
        ScriptedCamera("front").read()


def test_reopening_restarts_counters() -> None:
    cam = ScriptedCamera("front")
    with cam:
        cam.read()
    with cam:
        assert cam.read().seq == 0
        assert cam.stats.pairs == 1


def test_unknown_options_are_rejected() -> None:
    with pytest.raises(ConfigError, match="front.scrpt: unknown key; did you mean 'script'"):
        ScriptedCamera("front", scrpt="p")


def test_no_capabilities_unless_offered() -> None:
    from retrocam.backends.capabilities import EmitterControl

    assert ScriptedCamera().capability(EmitterControl) is None
