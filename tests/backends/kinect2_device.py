"""Stand-ins for Kinect V2 OpenNI2 streams: the one boundary tests replace.

OpenNI2's Dummy device has colour and depth streams but no IR, and there is no
Kinect in CI, so ``FakeOniStream`` is shaped exactly like the part of
``openni2.VideoStream`` the backend uses (``start``, ``stop``, ``read_frame``,
video modes, mirroring, frame count) and serves rendered Kinect V2 frames of
retrocam's synthetic scene: GRAY16 IR 512x424 and RGB888 colour 1920x1080, at
30 fps with the driver's synthetic timestamps (frame index x 33369 us).
Everything above it is the real backend.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from openni import _openni2 as c_api

from retrocam.backends.synthetic import SyntheticCamera
from retrocam.frames import FramePair
from tests.backends.scene_cycle import scene_of

DRIVER_PERIOD_US = 33369
FORMATS = {
    "color": c_api.OniPixelFormat.ONI_PIXEL_FORMAT_RGB888,
    "ir": c_api.OniPixelFormat.ONI_PIXEL_FORMAT_GRAY16,
}

_RENDERS: dict[int, FramePair] = {}


def kinect_pair(n: int, cycle: int = 4, back_and_forth: bool = False) -> FramePair:
    """Rendered synthetic Kinect V2 pair of frame ``n``, the ``scene_of`` it among ``cycle``
    renders (cached: a render takes about 0.4 s)."""
    key = scene_of(n, cycle, back_and_forth)
    if key not in _RENDERS:
        with SyntheticCamera("k", preset="kinect2", speed=0) as cam:
            _RENDERS[key] = cam.render(key)
    return _RENDERS[key]


@dataclass
class _VideoMode:
    pixelFormat: Any
    resolutionX: int
    resolutionY: int
    fps: int


@dataclass
class _SensorInfo:
    videoModes: list[_VideoMode]


class _Frame:
    def __init__(self, image: np.ndarray, index: int, timestamp_us: int) -> None:
        self._image = np.ascontiguousarray(image)
        self.height, self.width = image.shape[:2]
        self.frameIndex = index
        self.timestamp = timestamp_us

    def get_buffer_as_uint8(self) -> memoryview:
        return memoryview(self._image.reshape(-1).view(np.uint8))

    def get_buffer_as_uint16(self) -> memoryview:
        return memoryview(self._image.reshape(-1).view(np.uint16))


class FakeOniStream:
    """See the module docstring.

    Args:
        stream: ``color`` or ``ir``.
        offset_us: added to every timestamp (the other stream's skew).
        drop: frame indices the driver never delivers.
        mirrored: the driver mirrors images; ``mirror_fixed`` makes that impossible to turn off.
        stall_after / fail_after: stop delivering (block) / raise after this many frames.
        frames: how many frames exist (a recording); None for endless.
        pace: deliver at 30 fps (False: as fast as read).
        cycle / back_and_forth: the renders frames cycle through, and how (``scene_of``).
    """

    def __init__(
        self,
        stream: str,
        *,
        offset_us: int = 0,
        drop: Iterable[int] = (),
        mirrored: bool = False,
        mirror_fixed: bool = False,
        stall_after: int | None = None,
        fail_after: int | None = None,
        frames: int | None = None,
        pace: bool = True,
        cycle: int = 4,
        back_and_forth: bool = False,
    ) -> None:
        self.stream = stream
        self.cycle = cycle
        self.back_and_forth = back_and_forth
        self.offset_us = offset_us
        self.drop = set(drop)
        self.mirrored = mirrored
        self.mirror_fixed = mirror_fixed
        self.stall_after = stall_after
        self.fail_after = fail_after
        self.frames = frames
        self.pace = pace
        size = (1920, 1080) if stream == "color" else (512, 424)
        self.mode = _VideoMode(FORMATS[stream], size[0], size[1], 30)
        self.index = 0
        self.delivered = 0
        self._running = threading.Event()
        self._t0 = 0.0

    def get_sensor_info(self) -> _SensorInfo:
        return _SensorInfo([self.mode])

    def get_video_mode(self) -> _VideoMode:
        return self.mode

    def set_video_mode(self, mode: _VideoMode) -> None:
        self.mode = mode

    def get_mirroring_enabled(self) -> bool:
        return self.mirrored

    def set_mirroring_enabled(self, enabled: bool) -> None:
        if self.mirror_fixed:
            raise RuntimeError("Stream setProperty(7) failed")
        self.mirrored = enabled

    def get_number_of_frames(self) -> int:
        if self.frames is None:
            raise RuntimeError("not a recording")
        return self.frames

    def start(self) -> None:
        self._running.set()
        self._t0 = time.monotonic()

    def stop(self) -> None:
        self._running.clear()

    def image(self, n: int) -> np.ndarray:
        pair = kinect_pair(n, self.cycle, self.back_and_forth)
        img = (
            cv2.cvtColor(pair.color.image, cv2.COLOR_BGR2RGB)
            if self.stream == "color"
            else pair.ir.image
        )
        return img[:, ::-1] if self.mirrored else img

    def read_frame(self) -> _Frame:
        while True:
            if not self._running.is_set():
                raise RuntimeError("stream stopped")
            if self.fail_after is not None and self.delivered >= self.fail_after:
                raise RuntimeError("USB transfer failed")
            if self.stall_after is not None and self.delivered >= self.stall_after:
                time.sleep(0.02)  # a driver that stopped delivering
                continue
            if self.frames is not None and self.index >= self.frames:
                time.sleep(0.02)
                continue
            n = self.index
            self.index += 1
            if self.pace:
                due = self._t0 + n / 30.0
                time.sleep(max(0.0, due - time.monotonic()))
            if n in self.drop:
                continue
            self.delivered += 1
            return _Frame(self.image(n), n, n * DRIVER_PERIOD_US + self.offset_us)


def write_iai_calibration(directory: Path, pair: FramePair) -> Path:
    """iai_kinect2's calib_color.yaml, calib_ir.yaml and calib_pose.yaml for ``pair``'s cameras."""
    directory.mkdir(parents=True, exist_ok=True)
    for name, model in (("calib_color.yaml", pair.color.model), ("calib_ir.yaml", pair.ir.model)):
        fs = cv2.FileStorage(str(directory / name), cv2.FILE_STORAGE_WRITE)
        fs.write("cameraMatrix", model.K)
        fs.write("distortionCoefficients", np.asarray(model.D).reshape(1, -1))
        fs.write("rotation", np.eye(3))
        fs.write("projection", np.hstack([model.K, np.zeros((3, 1))]))
        fs.release()
    fs = cv2.FileStorage(str(directory / "calib_pose.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("rotation", np.asarray(pair.T_color_ir.R))
    fs.write("translation", np.asarray(pair.T_color_ir.t).reshape(3, 1))
    fs.write("essential", np.eye(3))
    fs.write("fundamental", np.eye(3))
    fs.release()
    return directory
