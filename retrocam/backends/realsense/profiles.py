"""Choosing the colour and infrared stream profiles a D4xx device offers.

A requested mode that the device cannot stream is an error that lists the
modes it can. ``auto`` takes the first mode of a preference list that the
device offers; on a USB 2 link the list holds the small modes USB 2 carries,
and the choice is logged as a warning, because a D435 on USB 2 is almost
always a cable or port problem someone wants to know about.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

import pyrealsense2 as rs

from ...errors import UnsupportedError
from .options import AUTO_MODES_USB2, AUTO_MODES_USB3, RealSenseOptions, StreamMode

log = logging.getLogger(__name__)

StreamName = Literal["color", "ir"]

#: Pixel formats retrocam takes, best first for colour in colour (it is converted to BGR
#: on arrival). YUYV is a D4xx colour sensor's own format: librealsense makes BGR8 and
#: RGB8 from it on the host.
FORMATS: dict[StreamName, tuple[Any, ...]] = {
    "color": (rs.format.bgr8, rs.format.rgb8, rs.format.yuyv),
    "ir": (rs.format.y8,),
}
#: ... and for colour taken as grey (``color_format``): YUYV's luma plane is grey as it is.
GREY_COLOR_FORMATS = (rs.format.yuyv, rs.format.bgr8, rs.format.rgb8)
_TYPES: dict[StreamName, Any] = {"color": rs.stream.color, "ir": rs.stream.infrared}
#: The infrared stream retrocam reads: index 1, the left imager, which shares the depth origin.
IR_INDEX = 1


@dataclass(frozen=True)
class ChosenProfiles:
    """The two profiles to open, and the sensors they belong to."""

    color: Any
    ir: Any
    color_sensor: Any
    ir_sensor: Any


def _mode(profile: Any) -> StreamMode:
    vp = profile.as_video_stream_profile()
    return StreamMode(vp.width(), vp.height(), profile.fps())


def _candidates(
    sensors: Iterable[Any], stream: StreamName, grey: bool = False
) -> list[tuple[Any, Any]]:
    """(sensor, profile) for every profile of ``stream`` in a format retrocam reads, the
    preferred first (``grey``: colour for detection alone, YUYV first)."""
    formats = GREY_COLOR_FORMATS if grey and stream == "color" else FORMATS[stream]
    out = []
    for sensor in sensors:
        for profile in sensor.get_stream_profiles():
            if profile.stream_type() != _TYPES[stream] or profile.format() not in FORMATS[stream]:
                continue
            if stream == "ir" and profile.stream_index() not in (IR_INDEX, 0):
                continue
            out.append((sensor, profile))
    # Prefer the left imager and the first format.
    out.sort(
        key=lambda sp: (
            sp[1].stream_index() != IR_INDEX if stream == "ir" else False,
            formats.index(sp[1].format()),
        )
    )
    return out


def available_modes(sensors: Iterable[Any], stream: StreamName) -> list[StreamMode]:
    """Every mode of ``stream`` the device offers in a usable format, largest first."""
    return sorted({_mode(p) for _, p in _candidates(sensors, stream)}, reverse=True)


def is_usb2(device: Any) -> bool:
    """True when the device reports a USB 2 link (``usb_type_descriptor`` 2.x)."""
    if not device.supports(rs.camera_info.usb_type_descriptor):
        return False
    return device.get_info(rs.camera_info.usb_type_descriptor).startswith("2")


def choose(device: Any, options: RealSenseOptions, grey: bool = False) -> ChosenProfiles:
    """The colour and IR profiles to open (``grey``: colour is wanted as grey alone).

    Raises:
        UnsupportedError: a requested mode is not offered (the message lists the modes that are),
            or the device has no colour or no Y8 infrared stream.
    """
    sensors = list(device.query_sensors())
    usb2 = is_usb2(device)
    chosen: dict[StreamName, tuple[Any, Any]] = {}
    for stream in ("color", "ir"):
        candidates = _candidates(sensors, stream, grey)
        label = "colour" if stream == "color" else "infrared (Y8, index 1)"
        if not candidates:
            msg = f"the device has no {label} stream"
            raise UnsupportedError(msg)
        offered = {_mode(p): (s, p) for s, p in reversed(candidates)}
        wanted = options.mode(stream)
        if wanted is not None:
            if wanted not in offered:
                modes = ", ".join(map(str, available_modes(sensors, stream)))
                link = " on this USB 2 link" if usb2 else ""
                msg = f"{label} mode {wanted} is not available{link}; the device offers: {modes}"
                raise UnsupportedError(msg)
            chosen[stream] = offered[wanted]
            continue
        preferences = (AUTO_MODES_USB2 if usb2 else AUTO_MODES_USB3)[stream]
        pick = next(
            (StreamMode.parse(m) for m in preferences if StreamMode.parse(m) in offered), None
        )
        if pick is None:
            pick = max(offered)
        chosen[stream] = offered[pick]
    if usb2:
        log.warning(
            "the camera is on a USB 2 link: only reduced modes are available (using colour %s, "
            "infrared %s); plug it into a USB 3 port with a USB 3 cable for 848x480 infrared and "
            "1280x720 colour",
            _mode(chosen["color"][1]),
            _mode(chosen["ir"][1]),
        )
    (cs, cp), (irs, irp) = chosen["color"], chosen["ir"]
    if _mode(cp).fps != _mode(irp).fps:
        log.warning(
            "colour runs at %d fps and infrared at %d fps: pairs come at the lower rate",
            _mode(cp).fps,
            _mode(irp).fps,
        )
    return ChosenProfiles(cp, irp, cs, irs)
