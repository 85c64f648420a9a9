"""The ``realsense`` backend: Intel RealSense D4xx cameras and their SDK recordings.

Needs the optional ``pyrealsense2`` SDK (``pip install 'retrocam[realsense]'``).
The package and its ``options`` import without it, so a configuration is
checked anywhere; ``RealSenseCamera`` (``camera``) imports the SDK on first
use, and without it raises ``ImportError``, which the registry turns into an
install hint.

Modules: ``options`` (what a configuration may say), ``profiles`` (stream
modes), ``calibration`` (intrinsics and extrinsics), ``emitter`` (the IR
projector), ``device`` (finding, resetting and watching devices), ``camera``
(the ``Camera`` itself).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .options import RealSenseOptions, StreamMode

if TYPE_CHECKING:
    from .camera import RealSenseCamera


def __getattr__(name: str) -> Any:
    # The camera imports the SDK: only on first use, so that ``.options`` (what a
    # configuration check needs) imports without it.
    if name == "RealSenseCamera":
        from .camera import RealSenseCamera

        return RealSenseCamera
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)


__all__ = ["RealSenseCamera", "RealSenseOptions", "StreamMode"]
