"""The values that flow from a camera to the detector: ``Frame`` and ``FramePair``.

Units: integer nanoseconds for time, metres, OpenCV optical frames (x right,
y down, z forward). Colour images are BGR ``uint8`` (H, W, 3); IR images are
``uint8`` (D435 Y8) or ``uint16`` (Kinect V2 GRAY16), shape (H, W).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .camera_model import CameraModel
from .geometry import Transform
from .small_arrays import norm

Stream = Literal["color", "ir"]

#: Keys with a fixed meaning in ``Frame.metadata`` (all optional).
METADATA_KEYS: Mapping[str, str] = MappingProxyType(
    {
        "exposure_us": "actual exposure time in microseconds",
        "gain": "sensor gain in the device's units",
        "emitter_on": "True when the IR projector lit this frame, False when it did not",
        "emitter_source": "how emitter_on was decided: 'metadata', 'image', or 'model'",
        "laser_power_mw": "IR projector power in milliwatts",
        "emitter_mode": "the projector mode at capture: 'off', 'on' or 'interleaved'",
        "sequence_id": "RealSense on/off sequence id (0 or 1) in interleaved mode",
        "timestamp_domain": "what the device clock counts from, as the SDK names it",
        "frame_number": "the device's frame counter",
        "decoded_grey": "True on a colour frame that holds 8-bit grey (a replay's colour "
        "decoded to grey, a RealSense's YUYV luma)",
    }
)


@dataclass(frozen=True, eq=False)
class Frame:
    """One image from one stream of a camera.

    Attributes:
        image: BGR uint8 (H, W, 3) for colour; uint8 or uint16 (H, W) for IR. A colour
            frame whose metadata says ``decoded_grey`` holds its uint8 grey (H, W)
            instead (the replay backend's ``color_decode: grey`` and the realsense
            backend's ``color_format: grey``, or ``auto`` in a daemon whose outputs take
            no colour images).
        stamp_ns: device timestamp in nanoseconds (the capture time the camera reports).
        host_stamp_ns: host wall-clock time in nanoseconds when the frame was received.
        seq: the stream's frame sequence number.
        model: this stream's camera model (intrinsics, distortion); its size equals the image's.
        frame_id: name of this stream's optical frame (as in ROS ``header.frame_id``).
        metadata: per-frame facts; see ``METADATA_KEYS``.
        decode_ms: milliseconds spent decoding the image from its message (replay);
            0 where a device delivered the pixels. Reported in ``StageTimes.decode_ms``.
    """

    image: NDArray[Any]
    stamp_ns: int
    host_stamp_ns: int
    seq: int
    model: CameraModel
    frame_id: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)
    decode_ms: float = 0.0

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray):
            msg = f"Frame.image must be a numpy array, got {type(img).__name__}"
            raise TypeError(msg)
        if img.ndim == 3:
            if img.shape[2] != 3 or img.dtype != np.uint8:
                msg = f"a colour image must be uint8 (H, W, 3), got {img.dtype} {img.shape}"
                raise ValueError(msg)
        elif img.ndim == 2:
            if img.dtype not in (np.uint8, np.uint16):
                msg = f"an IR image must be uint8 or uint16, got {img.dtype}"
                raise ValueError(msg)
        else:
            msg = f"image must have 2 or 3 dimensions, got shape {img.shape}"
            raise ValueError(msg)
        if (img.shape[1], img.shape[0]) != self.model.size:
            msg = (
                f"image is {img.shape[1]}x{img.shape[0]} but its camera model is "
                f"{self.model.width}x{self.model.height}"
            )
            raise ValueError(msg)
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))
        object.__setattr__(self, "host_stamp_ns", int(self.host_stamp_ns))
        object.__setattr__(self, "seq", int(self.seq))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    @property
    def is_color(self) -> bool:
        """True for a BGR colour image."""
        return self.image.ndim == 3


@dataclass(frozen=True, eq=False)
class MarkerTruth:
    """Where a marker really was, when the source knows (simulation, motion capture).

    Attributes:
        id: marker id in the dictionary.
        T_color_marker: marker pose in the colour optical frame.
        size_m: side length of the marker's black square in metres.
    """

    id: int
    T_color_marker: Transform
    size_m: float

    @property
    def distance_m(self) -> float:
        """Distance from the colour camera's optical centre to the marker centre."""
        return norm(self.T_color_marker.t)


@dataclass(frozen=True, eq=False)
class FramePair:
    """A colour frame and an IR frame of one camera taken at (nearly) the same time.

    Attributes:
        color: the colour frame.
        ir: the IR frame.
        T_color_ir: maps points in the IR optical frame into the colour optical frame.
        camera_name: the configured camera name (``front``, ...).
        seq: pair sequence number, counted by the camera since it was opened.
        truth: ground-truth marker poses when the source knows them, else empty.
        host_stamp: the colour frame's capture time on the host clock (ns since the
            UNIX epoch), mapped from its device stamp by ``Camera.read``
            (``host_time.py``) or set by the backend; None until then.
        stamp_source: how ``host_stamp`` was derived: ``global_time``,
            ``system_time``, ``mapped``, ``recorded`` or ``synthetic`` (see
            ``host_time.py``); "" until mapped (the contract then says ``arrival``).
    """

    color: Frame
    ir: Frame
    T_color_ir: Transform
    camera_name: str = "camera"
    seq: int = 0
    truth: tuple[MarkerTruth, ...] = ()
    host_stamp: int | None = None
    stamp_source: str = ""

    def __post_init__(self) -> None:
        color = self.color
        grey = color.metadata.get("decoded_grey") is True and color.image.dtype == np.uint8
        if not (color.is_color or grey):
            msg = "FramePair.color must hold a colour (H, W, 3) image"
            raise ValueError(msg)
        if self.ir.is_color:
            msg = "FramePair.ir must hold a single-channel IR image"
            raise ValueError(msg)

    @property
    def skew_ns(self) -> int:
        """``color.stamp_ns - ir.stamp_ns``: how far apart the two exposures were."""
        return self.color.stamp_ns - self.ir.stamp_ns

    @property
    def stamp_ns(self) -> int:
        """The pair's timestamp: the colour frame's device timestamp."""
        return self.color.stamp_ns

    @property
    def host_stamp_ns(self) -> int:
        """The pair's capture time on the host clock; the colour frame's arrival until mapped."""
        return self.color.host_stamp_ns if self.host_stamp is None else int(self.host_stamp)

    @property
    def emitter_on(self) -> bool | None:
        """Whether the IR projector lit the IR frame; None when unknown."""
        value = self.ir.metadata.get("emitter_on")
        return None if value is None else bool(value)
