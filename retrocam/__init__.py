"""retrocam: retroreflective ArUco markers in the RGB and IR images of depth cameras.

The core values are importable from here; everything else lives in the
submodules named for what they hold (``retrocam.detect``, ``retrocam.fuse``,
``retrocam.backends``, ``retrocam.recording``, ...). Importing retrocam needs
only numpy, OpenCV, PyYAML, pyusb and rosbags.

``import retrocam`` itself imports only the error types: the values that need
numpy and OpenCV (``CameraModel``, ``Frame``, ``FramePair``, ``MarkerTruth``,
``Transform``) are imported on first use, so ``retrocam --version`` or a tool
that only needs an error class does not pay OpenCV's start-up.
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

from typing import TYPE_CHECKING, Any  # noqa: E402 - after the pixel limit above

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

if TYPE_CHECKING:
    from .camera_model import CameraModel
    from .frames import Frame, FramePair, MarkerTruth
    from .geometry import Transform

#: The values imported on first use, by the module that holds them.
_LAZY = {
    "CameraModel": "camera_model",
    "Frame": "frames",
    "FramePair": "frames",
    "MarkerTruth": "frames",
    "Transform": "geometry",
}


def __getattr__(name: str) -> Any:
    """``retrocam.CameraModel`` and the other lazy values: imported here, then cached."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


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
