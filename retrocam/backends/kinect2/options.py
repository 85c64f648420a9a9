"""Options of the ``kinect2`` backend (no OpenNI2 import, so configurations check anywhere)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ...schema import check, in_range, non_negative, positive
from ..base import ColorChoice
from ..modes import StreamMode, mode_or_auto
from ..options import TransformOptions

Mirroring = Literal["auto", "yes", "no"]
PairClock = Literal["device", "host"]

DEFAULT_COLOR_MODE = StreamMode(1920, 1080, 30)
DEFAULT_IR_MODE = StreamMode(512, 424, 30)


@dataclass(frozen=True)
class Kinect2Options:
    """Options of the ``kinect2`` backend (see the README's Kinect V2 section)."""

    uri: str = field(
        default="", metadata={"doc": "OpenNI2 device URI (freenect2://0); empty: the first Kinect"}
    )
    serial: str = field(default="", metadata={"doc": "pick the Kinect with this serial"})
    file: Path | None = field(default=None, metadata={"doc": "play an OpenNI2 .oni recording"})
    openni2_path: Path | None = field(
        default=None, metadata={"doc": "directory holding libOpenNI2.so and OpenNI2/Drivers"}
    )
    color: str = field(default="auto", metadata={**check(mode_or_auto), "doc": "WxH@FPS"})
    ir: str = field(default="auto", metadata={**check(mode_or_auto), "doc": "WxH@FPS"})
    color_format: ColorChoice = field(
        default="auto",
        metadata={
            "doc": "grey: colour (RGB888) converted straight to grey, all detection needs; "
            "outputs then get no colours; bgr: in colour; auto: grey unless an output takes "
            "colour images (record, foxglove, a plug-in's)"
        },
    )
    calibration: Path | None = field(
        default=None,
        metadata={"doc": "iai_kinect2 calibration directory (calib_*.yaml, or one per serial)"},
    )
    color_calibration: Path | None = field(
        default=None, metadata={"doc": "colour camera YAML (OpenCV or ROS)"}
    )
    ir_calibration: Path | None = field(default=None, metadata={"doc": "IR camera YAML"})
    T_color_ir: TransformOptions | None = field(
        default=None, metadata={"doc": "IR->colour override"}
    )
    mirrored: Mirroring = field(
        default="auto",
        metadata={"doc": "whether the driver delivers mirrored images; auto asks the driver"},
    )
    pair_clock: PairClock = field(
        default="device", metadata={"doc": "pair by the driver's timestamps or by arrival time"}
    )
    pair_tolerance_ms: float = field(
        default=16.7, metadata={**check(positive), "doc": "half a frame period at 30 fps"}
    )
    latency_ms: float = field(
        default=0.0,
        metadata={
            **check(in_range(0, 1000)),
            "doc": "constant exposure-to-arrival delay subtracted from mapped host stamps",
        },
    )
    speed: float = field(
        default=1.0,
        metadata={**check(non_negative), "doc": ".oni playback: 1 real time, 0 fastest"},
    )
    loop: bool = field(default=False, metadata={"doc": ".oni playback: start again at the end"})
    lost_after_s: float = field(
        default=2.0, metadata={**check(positive), "doc": "no frames this long: the device is lost"}
    )

    def mode(self, stream: Literal["color", "ir"]) -> StreamMode:
        """The requested mode of ``stream`` (``auto`` is the Kinect's native mode)."""
        text = self.color if stream == "color" else self.ir
        if text == "auto":
            return DEFAULT_COLOR_MODE if stream == "color" else DEFAULT_IR_MODE
        return StreamMode.parse(text, what=stream)
