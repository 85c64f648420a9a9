"""Options of the ``realsense`` backend and the stream-mode strings they use.

Nothing here imports pyrealsense2, so a configuration naming this backend can
be checked on a machine without the SDK.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ...schema import check, in_range, non_negative, positive
from ..base import ColorChoice
from ..capabilities import EmitterMode
from ..modes import StreamMode, mode_or_auto


def _laser_power(value: float) -> str | None:
    if value % 30:
        return "must be a multiple of 30 mW (the D4xx steps its projector power by 30)"
    return None


#: Modes tried in order when a stream's mode is ``auto`` (the first the device offers wins).
AUTO_MODES_USB3 = {
    "color": ("1280x720@30", "1920x1080@30", "848x480@30", "640x480@30"),
    "ir": ("848x480@30", "1280x720@30", "640x480@30"),
}
#: On USB 2 the D4xx offers far fewer modes; these fit its bandwidth with both streams on.
AUTO_MODES_USB2 = {
    "color": ("640x480@30", "640x480@15", "424x240@30"),
    "ir": ("640x480@30", "640x480@15", "480x270@30", "424x240@30"),
}


@dataclass(frozen=True)
class RealSenseOptions:
    """Options of the ``realsense`` backend (see the README's RealSense section)."""

    serial: str = field(default="", metadata={"doc": "device serial; empty: the first D4xx found"})
    file: Path | None = field(
        default=None, metadata={"doc": "play an SDK recording (.bag or .db3) instead of a device"}
    )
    color: str = field(
        default="auto",
        metadata={**check(mode_or_auto), "doc": "WxH@FPS, or auto (1280x720@30 on USB 3)"},
    )
    ir: str = field(
        default="auto",
        metadata={**check(mode_or_auto), "doc": "WxH@FPS, or auto (848x480@30 on USB 3)"},
    )
    color_format: ColorChoice = field(
        default="auto",
        metadata={
            "doc": "grey: colour opened in the camera's own YUYV, whose luma is the colour "
            "image (all detection needs; no conversion to BGR by librealsense on the host, "
            "nor to grey after); outputs then get no colours; bgr: in colour; auto: grey "
            "unless an output takes colour images (record, foxglove, a plug-in's). A device "
            "or recording without YUYV is opened in BGR"
        },
    )
    emitter: EmitterMode = field(
        default="off", metadata={"doc": "IR projector at open: off, on or interleaved"}
    )
    laser_power_mw: float = field(
        default=150.0,
        metadata={
            **check(lambda v: in_range(0, 360)(v) or _laser_power(v)),
            "doc": "projector power, 0-360 in steps of 30",
        },
    )
    emitter_image_check: bool = field(
        default=True,
        metadata={"doc": "cross-check per-frame emitter metadata with the dot-pattern statistic"},
    )
    auto_exposure_priority: bool = field(
        default=False,
        metadata={"doc": "colour may lower its frame rate to expose longer (breaks pairing)"},
    )
    initial_reset: bool = field(default=False, metadata={"doc": "hardware_reset before opening"})
    speed: float = field(
        default=1.0,
        metadata={
            **check(non_negative),
            "doc": "file playback: 1 real time, 0 as fast as possible",
        },
    )
    loop: bool = field(default=False, metadata={"doc": "file playback: start again at the end"})
    lost_after_s: float = field(
        default=2.0,
        metadata={**check(positive), "doc": "no frames this long from a live device: it is lost"},
    )
    record_to: Path | None = field(
        default=None, metadata={"doc": "also write an SDK recording (.db3) while streaming"}
    )
    latency_ms: float = field(
        default=0.0,
        metadata={
            **check(in_range(0, 1000)),
            "doc": "constant exposure-to-arrival delay subtracted from mapped host stamps",
        },
    )

    def mode(self, stream: Literal["color", "ir"]) -> StreamMode | None:
        """The requested mode of ``stream``; None for ``auto``."""
        text = self.color if stream == "color" else self.ir
        return None if text == "auto" else StreamMode.parse(text, what=stream)
