"""retrocam: retroreflective ArUco markers in the RGB and IR images of depth cameras.

The core values are importable from here; everything else lives in the
submodules named for what they hold (``retrocam.detect``, ``retrocam.fuse``,
``retrocam.backends``, ``retrocam.recording``, ...). Importing retrocam needs
only numpy, OpenCV, PyYAML, pyusb and rosbags.
"""

from __future__ import annotations

import os

__version__ = "0.1.0"

#: The largest image OpenCV will decode for retrocam, in pixels: ten times a 4K frame.
#: A damaged or hostile file that claims 20000x20000 pixels is refused with a readable
#: error instead of taking gigabytes. OpenCV reads this once, when it is first
#: imported, so it is set here, before any retrocam module imports cv2; a value the
#: user set in the environment wins.
MAX_IMAGE_PIXELS = 80_000_000
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_IMAGE_PIXELS))

from .camera_model import CameraModel  # noqa: E402 - after the pixel limit above
from .errors import (  # noqa: E402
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
from .frames import Frame, FramePair, MarkerTruth  # noqa: E402
from .geometry import Transform  # noqa: E402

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
