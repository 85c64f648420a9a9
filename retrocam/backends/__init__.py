"""Camera backends: the ``Camera`` interface, the registry, and the built-in fakes.

Vendor backends are imported only when chosen, so ``import retrocam`` never
needs a vendor SDK.
"""

from .base import Camera, CameraStats, DeviceInfo
from .capabilities import EmitterControl, EmitterMode, EmitterState
from .registry import backend_statuses, create_camera, load_backend, open_url, parse_camera_url

__all__ = [
    "Camera",
    "CameraStats",
    "DeviceInfo",
    "EmitterControl",
    "EmitterMode",
    "EmitterState",
    "backend_statuses",
    "create_camera",
    "load_backend",
    "open_url",
    "parse_camera_url",
]
