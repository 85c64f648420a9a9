"""retrocam: retroreflective ArUco markers in the RGB and IR images of depth cameras.

The core values are importable from here; everything else lives in the
submodules named for what they hold (``retrocam.detect``, ``retrocam.fuse``,
``retrocam.backends``, ``retrocam.recording``, ...). Importing retrocam needs
only numpy, OpenCV, PyYAML, pyusb and rosbags.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .camera_model import CameraModel
from .errors import (
    BackendUnavailableError,
    CameraError,
    ConfigError,
    DeviceLostError,
    DeviceNotFoundError,
    EndOfStreamError,
    FrameTimeoutError,
    RecordingError,
    RetrocamError,
    UnsupportedError,
)
from .frames import Frame, FramePair, MarkerTruth
from .geometry import Transform

__all__ = [
    "BackendUnavailableError",
    "CameraError",
    "CameraModel",
    "ConfigError",
    "DeviceLostError",
    "DeviceNotFoundError",
    "EndOfStreamError",
    "Frame",
    "FramePair",
    "FrameTimeoutError",
    "MarkerTruth",
    "RecordingError",
    "RetrocamError",
    "Transform",
    "UnsupportedError",
    "__version__",
]
