"""Finding a D4xx device, opening a recording, and noticing when a device comes and goes.

One ``rs.context`` lives as long as the camera does: librealsense delivers
devices-changed events only to a live context. ``DeviceWatch`` records
whether the camera's serial was removed (the read loop then raises
``DeviceLostError`` at once instead of waiting for frames that will not come)
and logs when it is back; the daemon reopens the camera on its own schedule.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import pyrealsense2 as rs

from ...errors import CameraError, DeviceNotFoundError, RecordingError

log = logging.getLogger(__name__)

#: How long ``hardware_reset`` may take before the device is back on the bus.
RESET_TIMEOUT_S = 10.0


def info(device: Any, key: Any, default: str = "") -> str:
    """A ``camera_info`` field, or ``default`` when the device does not report it."""
    return str(device.get_info(key)) if device.supports(key) else default


def is_d400(device: Any) -> bool:
    """True for a D4xx camera (by product line, else by name)."""
    line = info(device, rs.camera_info.product_line)
    return line == "D400" or " D4" in info(device, rs.camera_info.name)


def describe(device: Any) -> str:
    """``Intel RealSense D435 (serial 123, USB 3.2)``."""
    name = info(device, rs.camera_info.name, "RealSense device")
    serial = info(device, rs.camera_info.serial_number, "?")
    usb = info(device, rs.camera_info.usb_type_descriptor)
    return f"{name} (serial {serial}{', USB ' + usb if usb else ''})"


def find_device(ctx: Any, serial: str) -> Any:
    """The D4xx device with ``serial``, or the first one when ``serial`` is empty.

    Raises:
        DeviceNotFoundError: no such device; the message lists what is connected.
    """
    try:
        devices = list(ctx.query_devices())
    except RuntimeError as exc:
        msg = f"librealsense could not list devices: {exc}"
        raise CameraError(msg) from None
    d400 = [d for d in devices if is_d400(d)]
    for dev in d400:
        if not serial or info(dev, rs.camera_info.serial_number) == serial:
            return dev
    present = ", ".join(describe(d) for d in devices) or "none"
    wanted = f"with serial {serial}" if serial else "D4xx"
    msg = (
        f"no RealSense {wanted} found; connected RealSense devices: {present} "
        "(check the cable and the udev rules: retrocam doctor)"
    )
    raise DeviceNotFoundError(msg)


def load_recording(ctx: Any, path: Path, real_time: bool) -> Any:
    """A playback device for an SDK recording (``.bag`` ROS 1 or ``.db3`` ROS 2).

    Raises:
        RecordingError: the file is missing or the SDK cannot read it.
    """
    if not path.is_file():
        msg = f"{path}: no such recording"
        raise RecordingError(msg)
    try:
        device = ctx.load_device(str(path))
        playback = device.as_playback()
        playback.set_real_time(real_time)
    except RuntimeError as exc:
        msg = f"{path}: librealsense cannot play this file: {exc}"
        raise RecordingError(msg) from None
    return device


class DeviceWatch:
    """Tracks, from devices-changed events, whether one device is connected."""

    def __init__(self, ctx: Any) -> None:
        self._device: Any = None
        self.serial = ""
        self._present = threading.Event()
        self._removed = threading.Event()
        ctx.set_devices_changed_callback(self.on_devices_changed)

    def watch(self, device: Any) -> None:
        """Follow ``device`` (the object the camera opened)."""
        self._device = device
        self.serial = info(device, rs.camera_info.serial_number)
        self._removed.clear()
        self._present.set()

    @property
    def removed(self) -> bool:
        """True once the device was unplugged, until it is seen again."""
        return self._removed.is_set()

    def on_devices_changed(self, event: Any) -> None:
        """The SDK's callback; ``event`` is an ``rs.event_information``."""
        if self._device is None:
            return
        try:
            if self._present.is_set() and event.was_removed(self._device):
                log.warning("RealSense %s was disconnected", self.serial)
                self._present.clear()
                self._removed.set()
            for dev in event.get_new_devices():
                if info(dev, rs.camera_info.serial_number) == self.serial:
                    log.info("RealSense %s is connected again", self.serial)
                    self._present.set()
        except RuntimeError:
            log.debug("devices-changed event could not be read", exc_info=True)


def hardware_reset(ctx: Any, serial: str) -> Any:
    """Reset the device with ``serial`` and return it once it is back on the bus.

    Raises:
        DeviceNotFoundError: it did not come back within ``RESET_TIMEOUT_S``.
    """
    device = find_device(ctx, serial)
    serial = info(device, rs.camera_info.serial_number)
    log.info("resetting %s", describe(device))
    device.hardware_reset()
    # The device drops off the bus and re-enumerates; poll for it (events may be missed
    # by a context created after the reset began).
    time.sleep(1.0)
    deadline = time.monotonic() + RESET_TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            return find_device(ctx, serial)
        except DeviceNotFoundError:
            time.sleep(0.25)
    msg = f"RealSense {serial} did not come back within {RESET_TIMEOUT_S:g} s of a hardware reset"
    raise DeviceNotFoundError(msg)
